"""Gains from the arm (torch_nnosc.control.arm_gains): the inertias against MuJoCo's own M(q) and
J(q), the embedded arms inside the reference (their presets unchanged), a light arm scaled."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from arm_files import BENT_HOME, six_joint_urdf, write_sidecar

from torch_nnosc.control.arm_gains import REFERENCE, arm_inertia, arm_scaling
from torch_nnosc.model.robot import load_robot, model_spec
from torch_nnosc.workflow.config import load_config


def _mujoco_inertia_at_home(robot, dt=1e-3):
    """Mx = (J (M + D dt)⁻¹ Jᵀ)⁻¹ at home from mj_fullM, dof_damping and mj_jacSite (the plant's model)."""
    m = model_spec(robot.path, robot.ee_site if robot.path.suffix == ".urdf" else None).compile()
    d = mujoco.MjData(m)
    d.qpos[:] = robot.keyframe("home")
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)  # mujoco 4: (model, data, out)
    M += np.diag(m.dof_damping * dt)
    J = np.zeros((6, m.nv))
    mujoco.mj_jacSite(m, d, J[:3], J[3:], m.site(robot.ee_site).id)
    Mx = np.linalg.inv(J @ np.linalg.solve(M, J.T))
    return np.linalg.eigvalsh(Mx[:3, :3]).min(), np.linalg.eigvalsh(Mx[3:, 3:]).min(), np.diag(M)


@pytest.mark.parametrize("name", ["puma560", "ur5e", "panda", "fr3"])
def test_the_embedded_arms_are_the_reference_and_keep_their_presets(name):
    robot = load_robot(name)
    inertia = arm_inertia(robot)
    assert inertia.translation >= REFERENCE.translation and inertia.rotation >= REFERENCE.rotation
    assert inertia.joint.min() >= REFERENCE.joint[0]
    assert not arm_scaling(robot, inertia=inertia).changes
    t, r, diag = _mujoco_inertia_at_home(robot)  # the home pose is one of the poses taken
    assert inertia.translation <= t * (1 + 1e-9) and inertia.rotation <= r * (1 + 1e-9)
    assert np.all(inertia.joint <= diag * (1 + 1e-9))


@pytest.fixture
def light_arm(tmp_path):
    """A six-joint URDF without rotor inertia (the wrist weighs ~1e-3 kg m²)."""
    arm = six_joint_urdf(tmp_path / "arm.urdf")
    write_sidecar(arm, f"home: {BENT_HOME}\n")
    return arm


def test_a_light_arm_is_scaled_by_its_inertia_against_mujocos(light_arm):
    robot = load_robot(light_arm)
    inertia = arm_inertia(robot)
    t, r, diag = _mujoco_inertia_at_home(robot)
    assert inertia.rotation <= r * (1 + 1e-9) and inertia.rotation > 0.5 * r  # near home, not far below
    scaling = arm_scaling(robot, inertia=inertia)
    assert scaling.changes and scaling.rows[3] == pytest.approx(inertia.rotation / REFERENCE.rotation)
    assert scaling.rows[0] == pytest.approx(min(1.0, inertia.translation / REFERENCE.translation))


def test_a_preset_for_a_users_arm_is_fitted_but_a_users_own_file_and_set_are_kept(light_arm, tmp_path):
    robot = load_robot(light_arm)
    rows = arm_scaling(robot).rows
    cfg = load_config("nn_observer", robot=str(light_arm))
    np.testing.assert_allclose(cfg.networks.g.F_rows, np.array([1, 1, 1, 0.1, 0.1, 0.1]) * rows)
    np.testing.assert_allclose(cfg.networks.M.F_rows, np.array([1, 1, 1, 0.1, 0.1, 0.1]) * rows)
    given = load_config("nn_observer", ["networks.g.F_rows=[1, 1, 1, 1, 1, 1]"], robot=str(light_arm))
    assert given.networks.g.F_rows == [1, 1, 1, 1, 1, 1]  # --set after the rule: the user's value
    own = tmp_path / "mine.yaml"
    own.write_text(f"robot:\n  model: {light_arm}\nnetworks:\n  g:\n    F_rows: [1, 1, 1, 0.5, 0.5, 0.5]\n")
    assert load_config(str(own)).networks.g.F_rows == [1, 1, 1, 0.5, 0.5, 0.5]


def test_a_redundant_light_arms_posture_gains_follow_its_joint_inertia():
    xarm = Path(__file__).resolve().parents[3] / "shared" / "robots" / "xarm7_nohand.xml"
    if not xarm.is_file():
        pytest.skip("../shared/robots is not here")
    robot = load_robot(xarm)
    joints = arm_scaling(robot).joints
    assert joints[:4].tolist() == [1.0] * 4 and joints[6] < 0.05  # the 1e-4 kg m² last joint (+ D dt)
    for kind in ("nn_observer", "lagrangian"):
        cfg = load_config(kind, robot=str(xarm))
        np.testing.assert_allclose(cfg.controller.null_space.Kp, 20.0 * joints)
        np.testing.assert_allclose(cfg.controller.null_space.Kv, 4.0 * joints)
