"""load_controller's named result and batch_size; TaskTarget.hold; what .train()/.eval() mean."""

import pytest
import torch

from torch_nnosc.control.controllers import NNObserverController
from torch_nnosc.errors import CheckpointError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import LoadedController, load_controller, save_checkpoint
from torch_nnosc.workflow.config import load_config

FAST = ["controller.compile=false", "logging.tensorboard=false"]


def _adapted(batch: int, home_q, steps: int = 20):
    """A controller of ``batch`` robots whose weights moved over ``steps`` calls at rest."""
    cfg = load_config("nn_observer", [*FAST, f"run.batch_size={batch}"])
    controller = build_controller(cfg)
    target = _hold(home_q)
    for k in range(steps):
        controller((home_q + 1e-4 * k).expand(batch, -1), target)
    return cfg, controller


def _hold(q):
    p, R = Kinematics().forward_kinematics(q)
    return TaskTarget.hold(p[0], R[0])


def test_the_result_is_named_and_still_unpacks(tmp_path, home_q):
    cfg, controller = _adapted(1, home_q)
    path = save_checkpoint(tmp_path / "a.pt", controller, cfg, 0, 1)
    loaded = load_controller(path)
    assert isinstance(loaded, LoadedController) and isinstance(loaded.controller, NNObserverController)
    assert loaded.config == cfg and loaded.checkpoint["batch_size"] == 1
    c, ckpt, config = loaded
    assert c is loaded.controller and ckpt is loaded.checkpoint and config is loaded.config


def test_a_one_robot_checkpoint_loads_for_a_batch_with_its_weights_in_every_robot(tmp_path, home_q):
    cfg, controller = _adapted(1, home_q)
    path = save_checkpoint(tmp_path / "one.pt", controller, cfg, 0, 1)
    batch = load_controller(path, batch_size=4).controller
    assert batch.batch_size == 4
    single = load_controller(path).controller
    W1, W4 = single.networks.nets["g"].W, batch.networks.nets["g"].W
    assert W4.shape[0] == 4 and float(W1.abs().sum()) > 0
    for row in range(4):
        assert torch.equal(W4[row], W1[0])
    target = _hold(home_q)
    tau4, tau1 = batch(home_q.expand(4, -1), target), single(home_q, target)
    for row in range(4):  # the same weights, the same fresh observer: the same torques
        torch.testing.assert_close(tau4[row], tau1[0], rtol=0, atol=0)


def test_a_batch_checkpoint_loads_only_at_its_batch_size(tmp_path, home_q):
    cfg, controller = _adapted(2, home_q)
    path = save_checkpoint(tmp_path / "two.pt", controller, cfg, 0, 1)
    assert load_controller(path).controller.batch_size == 2
    with pytest.raises(CheckpointError, match="holds the weights of 2 robots; it loads as batch_size=2, not 3"):
        load_controller(path, batch_size=3)


def test_hold_is_a_resting_target_of_one_pose(home_q):
    p, R = Kinematics().forward_kinematics(home_q)
    target = TaskTarget.hold(p[0], R[0])
    assert target.p.shape == (1, 3) and target.R.shape == (1, 3, 3)
    assert target.xd_dot.shape == (1, 6) and not target.xd_dot.any() and not target.xd_ddot.any()
    batch = TaskTarget.hold(p.expand(3, 3), R.expand(3, 3, 3))
    assert batch.p.shape == (3, 3) and batch.xd_ddot.shape == (3, 6)


def test_eval_does_not_stop_adaptation_and_adapt_false_does(home_q):
    """.train()/.eval() leave the online laws alone; controller.adapt freezes them."""
    target = _hold(home_q)
    controller = NNObserverController()
    controller.eval()
    W0 = controller.networks.nets["g"].W.clone()
    for k in range(5):
        controller(home_q + 1e-4 * k, target)
    assert controller.adapt and not torch.equal(controller.networks.nets["g"].W, W0)
    controller.adapt = False
    W1 = controller.networks.nets["g"].W.clone()
    for k in range(5):
        controller(home_q + 1e-4 * k, target)
    assert torch.equal(controller.networks.nets["g"].W, W1)


@pytest.mark.parametrize(
    ("name", "robot"), [("nn_filtered", "panda"), ("lagrangian", "puma560"), ("nn_observer", "ur5e")]
)
def test_every_controller_loads_from_one_robot_for_a_batch(tmp_path, name, robot):
    """Filter stages keep their batch axis in the middle ((order, B, n)): expanded there too."""
    from torch_nnosc.model.robot import load_robot

    cfg = load_config(name, FAST, robot=robot)
    controller = build_controller(cfg)
    q = torch.tensor(load_robot(robot).keyframe("home"), dtype=torch.float64).unsqueeze(0)
    p, R = Kinematics(load_robot(robot)).forward_kinematics(q)
    target = TaskTarget.hold(p, R)
    for k in range(10):
        controller(q + 1e-4 * k, target)
    path = save_checkpoint(tmp_path / "one.pt", controller, cfg, 0, 1)
    single, batch = load_controller(path).controller, load_controller(path, batch_size=3).controller
    tau1, tau3 = single(q, target), batch(q.expand(3, -1), target)
    for row in range(3):
        torch.testing.assert_close(tau3[row], tau1[0], rtol=0, atol=0)
