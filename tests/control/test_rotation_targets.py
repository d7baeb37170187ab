"""A target's R must be a rotation (RᵀR = I, det R = +1, within ROTATION_TOLERANCE) wherever a user
gives one: TaskTarget.hold, a trajectory's start pose, and every controller step (checked in the
step itself, so a refused step changes no state)."""

import math

import pytest
import torch
from conftest import rotation

from torch_nnosc._checks import ROTATION_TOLERANCE, check_rotation, rotation_defect
from torch_nnosc.control.controllers import LagrangianController, NNFilteredController, NNObserverController
from torch_nnosc.control.trajectory import Circle, FigureEight, PointToPoint, Sweep, make_trajectory
from torch_nnosc.errors import ConfigError, NonFiniteError, ShapeError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget

CONTROLLERS = {
    "nn_observer": NNObserverController,
    "nn_filtered": NNFilteredController,
    "lagrangian": LagrangianController,
}
D = torch.float64
NOT_ROTATIONS = {
    "zeros": torch.zeros(3, 3, dtype=D),
    "five-times-identity": 5.0 * torch.eye(3, dtype=D),
    "reflection": torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=D)),
    "swapped-axes": torch.eye(3, dtype=D)[[1, 0, 2]],  # orthonormal, det -1
    "scaled-rotation": 1.01 * rotation([0.0, 0.0, 1.0], 0.3).to(D),
    "tiny": 1e-3 * torch.eye(3, dtype=D),
}


def test_the_defect_is_zero_for_rotations_and_large_for_the_rest():
    gen = torch.Generator().manual_seed(0)
    Q, _ = torch.linalg.qr(torch.randn(50, 3, 3, dtype=D, generator=gen))
    Q = Q * torch.linalg.det(Q).sign()[:, None, None]  # det +1
    assert float(rotation_defect(Q).max()) < 1e-12
    for name, R in NOT_ROTATIONS.items():
        assert float(rotation_defect(R)) > 10 * ROTATION_TOLERANCE, name
    assert math.isnan(float(rotation_defect(torch.full((3, 3), math.nan, dtype=D))))
    rounded = torch.round(rotation([1.0, 2.0, 3.0], 0.7).to(D) * 1e4) / 1e4  # four decimals, as typed by hand
    assert float(rotation_defect(rounded)) < ROTATION_TOLERANCE
    check_rotation(rounded, "R")
    check_rotation(rounded.float(), "R")


@pytest.mark.parametrize("name", list(NOT_ROTATIONS))
def test_hold_and_the_trajectories_refuse_a_matrix_that_is_not_a_rotation(name):
    R = NOT_ROTATIONS[name]
    with pytest.raises(ShapeError, match="TaskTarget.hold: R is not a rotation matrix"):
        TaskTarget.hold(torch.zeros(3, dtype=D), R)
    with pytest.raises(ShapeError, match=r"R is not a rotation matrix \(matrix 1 of 2\)"):
        TaskTarget.hold(torch.zeros(2, 3, dtype=D), torch.stack([torch.eye(3, dtype=D), R]))
    for make in (
        lambda: Circle(torch.zeros(3), R),
        lambda: FigureEight(torch.zeros(3), R),
        lambda: PointToPoint(torch.zeros(3), R),
        lambda: Sweep(torch.zeros(3), R),
        lambda: make_trajectory("circle", torch.zeros(3), R),
    ):
        with pytest.raises(ConfigError, match="trajectory start pose: R is not a rotation matrix"):
            make()


@pytest.mark.parametrize(
    "R, error, needle",
    [
        (torch.full((3, 3), math.nan, dtype=D), ShapeError, "holds NaN or Inf"),
        (torch.eye(4, dtype=D), ShapeError, "got p (1, 3) and R (1, 4, 4)"),
        (torch.eye(3, dtype=torch.int64), ShapeError, "floating point"),
        (torch.eye(3, dtype=torch.complex128), ShapeError, "floating point"),
    ],
)
def test_hold_refuses_a_non_finite_or_misshapen_rotation(R, error, needle):
    with pytest.raises(error) as info:
        TaskTarget.hold(torch.zeros(3, dtype=D), R)
    assert needle in str(info.value), str(info.value)


@pytest.mark.parametrize(
    "R, needle",
    [
        (torch.full((3, 3), math.inf), "holds NaN or Inf"),
        (torch.eye(4), "R must be 9 numbers, got shape (4, 4)"),
        ("up", "R must be 9 numbers, got str"),
        (torch.eye(3, dtype=torch.complex64), "must be real numbers"),
        (torch.eye(3, device="meta"), "must be real numbers"),
    ],
)
def test_a_trajectory_refuses_a_non_finite_or_misshapen_start_rotation(R, needle):
    with pytest.raises(ConfigError) as info:
        Circle(torch.zeros(3), R)
    assert needle in str(info.value), str(info.value)


def test_a_trajectory_refuses_a_misshapen_start_point_and_keeps_the_lenient_shapes():
    with pytest.raises(ConfigError, match=r"start pose: p must be 3 numbers, got shape \(4,\)"):
        Circle(torch.zeros(4), torch.eye(3))
    with pytest.raises(ConfigError, match="displacement must be 3 numbers"):
        PointToPoint(torch.zeros(3), torch.eye(3), displacement=(0.1, 0.0))
    c = Circle(torch.zeros(1, 3), torch.eye(3).reshape(1, 3, 3).int())  # as before: any 3 and 9 numbers
    assert c.start_p.shape == (3,) and c.start_R.shape == (3, 3) and c.start_R.dtype == D


@pytest.mark.parametrize("kind", list(CONTROLLERS))
@pytest.mark.parametrize("name", ["zeros", "reflection", "scaled-rotation"])
def test_a_step_with_a_target_that_is_not_a_rotation_raises_and_changes_no_state(kind, name, home_q):
    controller = CONTROLLERS[kind]()
    p, R = Kinematics().forward_kinematics(home_q)
    good = TaskTarget.hold(p, R)
    controller(home_q, good)
    before = {k: v.clone() for k, v in controller.state_dict().items()}
    bad = good._replace(R=NOT_ROTATIONS[name].reshape(1, 3, 3).contiguous())
    for call in (lambda: controller(home_q, bad), lambda: controller.step_tensor(home_q.reshape(1, 6), bad)):
        with pytest.raises(ShapeError, match=r"target\.R is not a rotation matrix in batch rows \[0\]") as info:
            call()
        assert info.value.rows == [0]
    after = controller.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before), "state changed"
    controller(home_q, good)  # and it still runs


def test_a_batch_names_the_rows_whose_rotation_is_bad_and_a_hold_run_holds_them(home_q):
    controller = NNObserverController(batch_size=3)
    q = home_q.expand(3, 6).contiguous()
    p, R = Kinematics().forward_kinematics(q)
    R = R.clone()
    R[1] = NOT_ROTATIONS["reflection"]
    target = TaskTarget(p, R, torch.zeros(3, 6, dtype=D), torch.zeros(3, 6, dtype=D))
    with pytest.raises(ShapeError, match=r"batch rows \[1\] \(row 1: max \|RᵀR − I\| = 0, det R = -1"):
        controller(q, target)
    controller.hold_failed_rows = True
    tau = controller(q, target)
    assert controller.held_rows.tolist() == [False, True, False]
    assert torch.equal(tau[1], torch.zeros(6, dtype=D))


def test_a_non_finite_rotation_is_still_a_non_finite_error(home_q):
    controller = LagrangianController()
    p, R = Kinematics().forward_kinematics(home_q)
    R = R.clone()
    R[0, 1, 1] = math.nan
    with pytest.raises(NonFiniteError, match="target.R"):
        controller(home_q, TaskTarget(p, R, torch.zeros(1, 6, dtype=D), torch.zeros(1, 6, dtype=D)))


def test_a_float32_target_of_a_float32_controller_is_a_rotation(home_q):
    controller = NNFilteredController(dtype=torch.float32)
    p, R = Kinematics(dtype=torch.float32).forward_kinematics(home_q.float())
    controller(home_q.float(), TaskTarget.hold(p, R))


def test_a_target_changed_in_place_after_a_good_step_is_checked_again(home_q):
    """The eager step skips the check for the R it last found good, by value: a loop that fills one
    preallocated target in place each tick (the hardware loop does) is still checked every tick."""
    controller = NNObserverController()
    p, R = Kinematics().forward_kinematics(home_q)
    target = TaskTarget(p.clone(), R.clone(), torch.zeros(1, 6, dtype=D), torch.zeros(1, 6, dtype=D))
    controller(home_q, target)
    controller(home_q, target)  # the same R: the comparison path
    target.R[0, :, 2] *= -1.0  # a reflection, in the same tensor
    with pytest.raises(ShapeError, match="not a rotation matrix"):
        controller(home_q, target)
    target.R.copy_(R)
    controller(home_q, target)
