"""Robots that add gravity themselves (a Franka): the model fact, the plant that mimics it, and the
Lagrangian baseline that then leaves g out, against MuJoCo's own gravity torque (qfrc_bias at rest)."""

import mujoco
import numpy as np
import pytest
import torch

from torch_nnosc.control.controllers import LagrangianController
from torch_nnosc.errors import ModelFileError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot, robot_path
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.sim.plant import Plant

FACT = '<numeric name="gravity_compensated" data="1"/>'


@pytest.fixture(scope="module")
def fr3_plain(tmp_path_factory):
    """The fr3 model without the fact: the same arm, whose robot does not add gravity."""
    text = robot_path("fr3").read_text()
    assert FACT in text
    path = tmp_path_factory.mktemp("fr3") / "fr3_plain.xml"
    path.write_text(text.replace(FACT, ""))
    return path


def _gravity_torque(model: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    """MuJoCo's g(q): the bias force at zero velocity."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    return data.qfrc_bias.copy()


def test_the_fact_is_read_from_the_model():
    assert load_robot("fr3").gravity_compensated is True
    assert load_robot("panda").gravity_compensated is False
    assert load_robot("fr3").fact_sources["gravity_compensated"] == "model"


@pytest.mark.parametrize("data", ["2", "1 1", "0.5"])
def test_a_bad_fact_is_a_model_error(tmp_path, data):
    path = tmp_path / "fr3_bad.xml"
    path.write_text(robot_path("fr3").read_text().replace(FACT, f'<numeric name="gravity_compensated" data="{data}"/>'))
    with pytest.raises(ModelFileError, match="gravity_compensated.*0 or 1"):
        load_robot(path)


def test_a_compensating_plant_applies_mujocos_own_gravity_torque_and_holds_at_zero_torque():
    """MuJoCo's gravcomp force equals its gravity bias at rest (every body compensated), and the arm
    stays put under zero torque (no friction: nothing else holds it); the same arm uncompensated sags."""
    q0 = load_robot("panda").keyframe("home")
    held = Plant(1, "panda", gravity_compensated=True, friction=False, quantize=False)
    data = mujoco.MjData(held.model)
    data.qpos[:] = q0
    mujoco.mj_forward(held.model, data)
    np.testing.assert_allclose(data.qfrc_gravcomp, data.qfrc_bias, rtol=0, atol=1e-9)
    assert np.abs(data.qfrc_bias).max() > 10.0  # there is gravity to hold
    drifts = {}
    for compensated in (True, False):
        plant = Plant(1, "panda", gravity_compensated=compensated, friction=False, quantize=False)
        plant.reset(q0)
        for _ in range(500):
            q = plant.step(torch.zeros(1, 7, dtype=torch.float64))
        drifts[compensated] = float((q[0].numpy() - q0).__abs__().max())
    assert drifts[True] < 1e-9 and drifts[False] > 0.05, drifts


def test_the_lagrangian_baseline_leaves_out_exactly_mujocos_gravity_torque(fr3_plain):
    """The same arm, the same inputs: the controller of the arm whose robot adds gravity commands
    g(q) less, g(q) from MuJoCo's qfrc_bias at rest (the first call: the filtered velocity is 0)."""
    q = load_robot("fr3").keyframe("home") + np.array([0.1, -0.2, 0.1, 0.3, -0.1, 0.2, 0.1])
    qt = torch.as_tensor(q).unsqueeze(0)
    torques = {}
    for model in ("fr3", fr3_plain):
        robot = load_robot(model)
        p, R = Kinematics(robot).forward_kinematics(qt)
        target = TaskTarget.hold(p[0] + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64), R[0])
        torques[str(model)] = LagrangianController(robot)(qt, target)[0].numpy()
    plain = load_robot(fr3_plain)
    g = _gravity_torque(mujoco.MjModel.from_xml_path(str(plain.path)), q)
    np.testing.assert_allclose(torques[str(fr3_plain)] - torques["fr3"], g, rtol=0, atol=1e-8)
    assert np.abs(g).max() > 5.0
