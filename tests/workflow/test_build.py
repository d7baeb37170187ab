"""build_controller / build_plant / build_trajectory: a config becomes the objects it describes."""

import math

import numpy as np
import pytest
import torch

from torch_nnosc.control.controllers import LagrangianController, NNFilteredController, NNObserverController
from torch_nnosc.errors import ConfigError, ModelFileError, TrajectoryError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.sim.plant import Plant
from torch_nnosc.workflow.build import build_controller, build_plant, build_robot, build_trajectory, torch_dtype
from torch_nnosc.workflow.config import load_config

FAST = ["controller.compile=false"]
CLASSES = {"nn_observer": NNObserverController, "nn_filtered": NNFilteredController, "lagrangian": LagrangianController}


@pytest.mark.parametrize("robot, n", [("puma560", 6), ("ur5e", 6), ("panda", 7)])
@pytest.mark.parametrize("name", list(CLASSES))
def test_build_controller_gives_the_configured_class_and_robot(name, robot, n):
    cfg = load_config(name, FAST, robot=robot)
    c = build_controller(cfg)
    assert type(c) is CLASSES[name] and name == c.CONTROLLER_TYPE
    assert c.robot.name == robot and c.n_dof == n and c.batch_size == cfg.run.batch_size == 1
    assert c.dt == cfg.plant.control_period and c.min_singular_value == cfg.controller.min_singular_value
    assert c.dtype == torch.float64 and not c.compile
    if name != "lagrangian":
        assert c.adapt == cfg.controller.adapt and c.networks.n_hidden == cfg.networks.hidden


def test_the_controller_takes_the_configs_gains():
    """Every gain buffer holds the config's value (F with its row scaling, the filter's α from its cut-off)."""
    cfg = load_config(
        "nn_observer",
        [
            *FAST,
            "controller.lambda_1=[21, 22, 23, 4, 5, 6]",
            "controller.l_D=250",
            "networks.g.F=1234",
            "networks.kappa=0.002",
            "networks.hidden=7",
        ],
    )
    c = build_controller(cfg)
    assert c.lambda_1.tolist() == [[21.0, 22.0, 23.0, 4.0, 5.0, 6.0]]
    assert c.observer.l_D.tolist() == [[250.0] * 6] and c.observer.lambda_2.tolist() == [[60.0] * 6]
    F_g = c.gains["g"].F.flatten()
    assert F_g.tolist() == [1234.0 * r for r in cfg.networks.g.F_rows]
    assert float(c.gains["g"].kappa) == 0.002 and float(c.gains["M"].kappa) == cfg.networks.M.kappa
    assert c.networks.nets["M"].W.shape == (1, 7, 6, 6)
    f = build_controller(load_config("nn_filtered", [*FAST, "controller.filter_cutoff_hz=50"]))
    assert float(f.velocity_filter.alpha) == pytest.approx(1 - math.exp(-2 * math.pi * 50 * 1e-3), rel=1e-12)
    lag = build_controller(load_config("lagrangian", [*FAST, "controller.Kp=400", "controller.Kv=[1, 2, 3, 4, 5, 6]"]))
    assert lag.Kp.tolist() == [[400.0] * 6] and lag.Kv.tolist() == [[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]


def test_batch_size_comes_from_the_config_or_the_argument():
    cfg = load_config("nn_observer", [*FAST, "run.batch_size=3", "run.dtype=float32"])
    assert build_controller(cfg).batch_size == 3
    c = build_controller(cfg, batch_size=2)
    assert c.batch_size == 2 and c.lambda_1.shape == (2, 6) and c.dtype == torch.float32 == torch_dtype("float32")
    assert cfg.run.batch_size == 3  # the caller's config is not changed
    per_robot = load_config("nn_observer", [*FAST, "run.batch_size=3", "controller.l_D={per_robot: [300, 250, 200]}"])
    assert build_controller(per_robot).observer.l_D[:, 0].tolist() == [300.0, 250.0, 200.0]
    with pytest.raises(ConfigError, match=r"controller\.l_D: per_robot has 3 values, run\.batch_size is 2"):
        build_controller(per_robot, batch_size=2)


def test_build_plant_takes_the_plant_section():
    cfg = load_config(
        "nn_observer",
        [
            "plant.payload_mass=2",
            "plant.payload_at=0.5",
            "plant.quantize=false",
            "run.batch_size=2",
            "plant.noise_std=0.001",
            "plant.timestep=0.00025",
        ],
        robot="ur5e",
    )
    p = build_plant(cfg)
    assert isinstance(p, Plant) and p.batch_size == 2 and p.robot.name == "ur5e"
    assert p.payload_mass == 2.0 and p.payload_at == 0.5 and not p.quantize
    assert p.control_period == 1e-3 and p.model.opt.timestep == 0.00025 and p.substeps == 4
    assert np.all(p.noise_std == 0.001)
    assert build_plant(cfg, batch_size=5).batch_size == 5
    with pytest.raises(ConfigError, match="multiple of the physics timestep"):
        build_plant(load_config("nn_observer", ["plant.timestep=0.0003"]))


def test_build_robot_and_a_model_file(tmp_path):
    assert build_robot(load_config("nn_observer", robot="panda")).n_dof == 7
    with pytest.raises(ModelFileError, match=r"robot model not found: .*missing\.xml"):
        build_robot(load_config("nn_observer", robot=str(tmp_path / "missing.xml")))


@pytest.mark.parametrize("robot", ["puma560", "ur5e", "panda"])
def test_the_trajectory_starts_at_home_plus_the_offset_and_its_start_pose_is_reachable(robot):
    """The path starts at FK(home) + center_offset with the home orientation, is a circle of the
    configured radius about its centre, and its first joint configuration puts MuJoCo's tool site
    (the plant's ground truth) on the start pose."""
    offset = [0.01, -0.02, 0.03]
    cfg = load_config("nn_observer", [f"trajectory.center_offset={offset}", "trajectory.size=0.05"], robot=robot)
    traj, path = build_trajectory(cfg)
    kin = Kinematics(build_robot(cfg))
    p_home, R_home = kin.forward_kinematics(kin.robot.keyframe("home"))
    start = traj.sample(torch.zeros(1, dtype=torch.float64))
    torch.testing.assert_close(start.p[0], p_home[0] + torch.tensor(offset, dtype=torch.float64), rtol=0, atol=1e-12)
    torch.testing.assert_close(start.R[0], R_home[0], rtol=0, atol=1e-12)
    assert float(start.xd_dot.abs().max()) == 0.0  # from rest
    t = torch.linspace(cfg.trajectory.ramp, cfg.trajectory.ramp + cfg.trajectory.period, 50, dtype=torch.float64)
    pts = traj.sample(t).p
    centre = pts.mean(dim=0)
    torch.testing.assert_close(
        (pts - centre).norm(dim=-1), torch.full((50,), 0.05, dtype=torch.float64), rtol=0, atol=2e-3
    )
    plant = build_plant(cfg)
    plant.reset(path.q[0])
    p_true, R_true = plant.ee_pose_ground_truth()
    assert float((p_true[0] - start.p[0]).norm()) < 1e-6
    assert float((R_true[0] - start.R[0]).abs().max()) < 1e-5


def test_a_bad_trajectory_is_refused_at_build_time():
    with pytest.raises(TrajectoryError, match="leaves the workspace at t = "):
        build_trajectory(load_config("nn_observer", ["trajectory.size=0.9"]))
