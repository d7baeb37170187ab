"""The online run's motion plan (hold, move, track, stop) and the ramp-down, against finite
differences of the plan itself: the planned velocity is the derivative of the planned position and
the planned acceleration that of the velocity (trapezoid rule between ticks); the angular velocity
is the one of the planned rotations, ``(R[k+1] R[k]ᵀ − I) / dt ≈ skew(ω)``. Nothing jumps: every
tick's step is within the planned speed × dt.
"""

import math

import numpy as np
import pytest
import torch
from conftest import rotation

from torch_nnosc.control.trajectory import Circle
from torch_nnosc.hardware.motion import Phase, plan_motion, stop_segment

RATE = 1000.0
DT = 1.0 / RATE
P0 = np.array([0.45, 0.12, 0.38])
R0 = rotation([1.0, 2.0, 3.0], 0.4).numpy()


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The rotation angle between two rotations: atan2(sin, cos) of Raᵀ Rb (exact for tiny angles too)."""
    D = Ra.T @ Rb
    return math.atan2(float(np.linalg.norm(_vee(D))), (np.trace(D) - 1.0) / 2.0)


def _circle(offset=(0.05, 0.02, -0.03), turn=0.3, radius=0.05, period=1.0, ramp=0.3) -> Circle:
    R1 = rotation([0.3, -1.0, 0.5], turn).numpy() @ R0
    return Circle(P0 + np.asarray(offset), R1, radius=radius, period=period, ramp=ramp)


def _plan(traj=None, **kw):
    args = dict(seconds=1.0, rate_hz=RATE, hold_seconds=0.2, min_move_seconds=0.5, stop_seconds=0.4)
    args.update(kw)
    return plan_motion((P0, R0), traj or _circle(), **args)


def _vee(S: np.ndarray) -> np.ndarray:
    """The vector of the antisymmetric part of ``S (..., 3, 3)``."""
    A = 0.5 * (S - np.swapaxes(S, -1, -2))
    return np.stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], axis=-1)


def _angular_fd(R: np.ndarray) -> np.ndarray:
    """``(N − 1, 3)``: the angular velocity between ticks from ``(R[k+1] R[k]ᵀ − I) / dt``."""
    return _vee((R[1:] @ np.swapaxes(R[:-1], -1, -2) - np.eye(3)) / DT)


def assert_consistent(p, R, v, a, *, skip_accel=(), atol_v=2e-5, atol_a=2e-3):
    """The planned derivatives are those of the planned positions and rotations, tick to tick."""
    lin_fd = np.diff(p, axis=0) / DT
    lin_mid = 0.5 * (v[1:, :3] + v[:-1, :3])
    bad = np.abs(lin_fd - lin_mid).max(axis=1)
    assert bad.max() < atol_v, f"linear velocity vs d/dt p: {bad.max():.3g} m/s at tick {bad.argmax()}"
    ang_mid = 0.5 * (v[1:, 3:] + v[:-1, 3:])
    bad = np.abs(_angular_fd(R) - ang_mid).max(axis=1)
    assert bad.max() < atol_v, f"angular velocity vs d/dt R: {bad.max():.3g} rad/s at tick {bad.argmax()}"
    acc_fd = np.diff(v, axis=0) / DT
    acc_mid = 0.5 * (a[1:] + a[:-1])
    bad = np.abs(acc_fd - acc_mid).max(axis=1)
    bad[list(skip_accel)] = 0.0
    assert bad.max() < atol_a, f"acceleration vs d/dt v: {bad.max():.3g} at tick {bad.argmax()}"


def assert_no_jump(p, R, v, tol=1e-8):
    """Every tick's step is within the larger planned speed of its two ends × dt (and a hair)."""
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    speed = np.linalg.norm(v[:, :3], axis=1)
    allowed = np.maximum(speed[1:], speed[:-1]) * DT + tol
    worst = int(np.argmax(step - allowed))
    assert np.all(step <= allowed), f"position step {step[worst]:.3g} m > {allowed[worst]:.3g} m at tick {worst}"
    turn = np.array([_angle(R[k], R[k + 1]) for k in range(len(R) - 1)])
    wspeed = np.linalg.norm(v[:, 3:], axis=1)
    allowed = np.maximum(wspeed[1:], wspeed[:-1]) * DT + tol
    worst = int(np.argmax(turn - allowed))
    assert np.all(turn <= allowed), f"rotation step {turn[worst]:.3g} rad > {allowed[worst]:.3g} at tick {worst}"


def _boundaries(phase: np.ndarray) -> list[int]:
    """The ticks k where phase[k] != phase[k + 1] (the difference k -> k + 1 spans two phases)."""
    return list(np.flatnonzero(np.diff(phase.astype(int)) != 0))


# --- the plan -----------------------------------------------------------------------------------
def test_plan_layout_and_the_tracked_rows_are_the_trajectory():
    traj = _circle()
    plan = _plan(traj)
    dist = float(np.linalg.norm(traj.start_p.numpy() - P0))
    move_s = max(0.5, dist / 0.05, _angle(R0, traj.start_R.numpy()) / 0.25)
    n_hold, n_move, n_track, n_stop = 200, round(move_s * RATE), 1000, round((0.4 + 0.2) * RATE)
    expected = [Phase.HOLD] * n_hold + [Phase.MOVE] * n_move + [Phase.TRACK] * n_track + [Phase.STOP] * n_stop
    np.testing.assert_array_equal(plan.phase, expected)
    assert len(plan) == len(expected) and plan.phase.dtype == np.uint8
    assert (plan.track_start, plan.track_end) == (n_hold + n_move, n_hold + n_move + n_track)
    target = traj.sample(torch.arange(n_track, dtype=torch.float64) * DT)
    rows = slice(plan.track_start, plan.track_end)
    for got, want in zip((plan.p, plan.R, plan.xd_dot, plan.xd_ddot), target, strict=True):
        np.testing.assert_array_equal(got[rows], want.numpy())
    for x in (plan.p, plan.R, plan.xd_dot, plan.xd_ddot):
        assert x.dtype == np.float64 and x.flags.c_contiguous


def test_plan_starts_at_the_measured_pose_and_holds_it():
    plan = _plan()
    hold = plan.phase == Phase.HOLD
    np.testing.assert_array_equal(plan.p[hold], np.broadcast_to(P0, (hold.sum(), 3)))
    np.testing.assert_array_equal(plan.R[hold], np.broadcast_to(R0, (hold.sum(), 3, 3)))
    np.testing.assert_array_equal(plan.xd_dot[hold], 0.0)
    np.testing.assert_array_equal(plan.xd_ddot[hold], 0.0)


def test_plan_moves_to_the_trajectory_start():
    traj = _circle()
    plan = _plan(traj)
    last_move = plan.track_start - 1
    assert plan.phase[last_move] == Phase.MOVE
    np.testing.assert_allclose(plan.p[last_move], traj.start_p.numpy(), atol=1e-8)
    assert _angle(plan.R[last_move], traj.start_R.numpy()) < 1e-8
    np.testing.assert_allclose(plan.xd_dot[last_move], 0.0, atol=1e-4)  # one tick before rest


def test_plan_ends_at_rest_and_holds():
    plan = _plan()
    n_hold = 200
    tail = slice(len(plan) - n_hold, None)
    np.testing.assert_array_equal(plan.xd_dot[tail], 0.0)
    np.testing.assert_array_equal(plan.xd_ddot[tail], 0.0)
    np.testing.assert_array_equal(plan.p[tail], np.broadcast_to(plan.p[-1], (n_hold, 3)))
    np.testing.assert_array_equal(plan.R[tail], np.broadcast_to(plan.R[-1], (n_hold, 3, 3)))
    assert plan.phase[-1] == Phase.STOP


def test_plan_rotations_are_rotations():
    R = _plan().R
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_plan_derivatives_match_finite_differences():
    plan = _plan()
    # the acceleration may step between phases (the ramp-down runs straight along the last velocity:
    # the circle's centripetal acceleration ends there); velocity and position may not
    assert_consistent(plan.p, plan.R, plan.xd_dot, plan.xd_ddot, skip_accel=_boundaries(plan.phase))


def test_plan_never_jumps():
    plan = _plan()
    assert_no_jump(plan.p, plan.R, plan.xd_dot)
    # the velocity is continuous across hold -> move -> track -> stop: a step of about |a| dt at most
    dv = np.abs(np.diff(plan.xd_dot, axis=0)).max(axis=1)
    a = np.abs(plan.xd_ddot).max(axis=1)
    assert np.all(dv <= np.maximum(a[1:], a[:-1]) * DT * 1.001 + 1e-9)


def test_plan_with_a_fast_trajectory_never_jumps():
    plan = _plan(_circle(radius=0.1, period=0.5, ramp=0.1), seconds=0.7, stop_seconds=0.2)
    assert_no_jump(plan.p, plan.R, plan.xd_dot)
    assert_consistent(
        plan.p, plan.R, plan.xd_dot, plan.xd_ddot, skip_accel=_boundaries(plan.phase), atol_v=2e-4, atol_a=0.05
    )


@pytest.mark.parametrize(
    "offset, turn, min_move, expected",
    [
        ((0.0, 0.0, 0.0), 0.0, 0.7, 0.7),  # already there: the minimum
        ((0.09, 0.0, -0.12), 0.1, 0.5, 0.15 / 0.05),  # 15 cm at 5 cm/s: 3 s
        ((0.01, 0.0, 0.0), 0.8, 0.5, 0.8 / 0.25),  # 0.8 rad at 0.25 rad/s: 3.2 s
        ((0.01, 0.0, 0.0), 0.05, 1.25, 1.25),
    ],
)
def test_move_duration_rules(offset, turn, min_move, expected):
    traj = _circle(offset=offset, turn=turn)
    plan = _plan(traj, min_move_seconds=min_move, seconds=0.1)
    n_move = int(np.count_nonzero(plan.phase == Phase.MOVE))
    assert n_move == round(expected * RATE)
    move = plan.phase == Phase.MOVE
    dist = float(np.linalg.norm(np.asarray(offset)))
    if dist > 0:  # the rest-to-rest quintic peaks at 15/8 of the average speed, which is within move_speed
        peak = np.linalg.norm(plan.xd_dot[move, :3], axis=1).max()
        assert peak == pytest.approx(15 / 8 * dist / expected, rel=1e-4)
        assert dist / expected <= 0.05 + 1e-12
    if turn > 0:
        wpeak = np.linalg.norm(plan.xd_dot[move, 3:], axis=1).max()
        assert wpeak == pytest.approx(15 / 8 * turn / expected, rel=1e-4)
    assert_consistent(plan.p, plan.R, plan.xd_dot, plan.xd_ddot, skip_accel=_boundaries(plan.phase))
    assert_no_jump(plan.p, plan.R, plan.xd_dot)


def test_move_speed_and_angular_speed_set_the_duration():
    traj = _circle(offset=(0.06, 0.0, 0.0), turn=0.2)
    assert np.count_nonzero(_plan(traj, move_speed=0.02).phase == Phase.MOVE) == 3000
    assert np.count_nonzero(_plan(traj, move_angular_speed=0.1).phase == Phase.MOVE) == 2000


# --- the ramp-down --------------------------------------------------------------------------------
ROW_V = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.2])
ROW = (np.array([0.4, 0.0, 0.5]), rotation([0.0, 1.0, 0.0], 0.7).numpy(), ROW_V, np.array([1.0, 0.0, 0.0, 0, 0, 0]))


def _with_row(seg):
    """The segment with its start row in front (the row is the tick before the segment)."""
    return [np.concatenate([x[None], s]) for x, s in zip(ROW, seg, strict=True)]


def test_stop_segment_ends_at_rest_and_holds():
    stop_s, hold_s = 0.5, 0.2
    p, R, v, a = stop_segment(ROW, RATE, stop_s, hold_s)
    n = round((stop_s + hold_s) * RATE)
    assert len(p) == len(R) == len(v) == len(a) == n
    n_hold = round(hold_s * RATE)
    np.testing.assert_array_equal(v[-n_hold - 1 :], 0.0)
    np.testing.assert_allclose(a[-n_hold - 1 :], 0.0, atol=1e-12)
    np.testing.assert_array_equal(p[-n_hold:], np.broadcast_to(p[-1], (n_hold, 3)))
    np.testing.assert_array_equal(R[-n_hold:], np.broadcast_to(R[-1], (n_hold, 3, 3)))
    # the velocity falls 1 − 3s² + 2s³: the path it covers is half of v × stop_seconds
    np.testing.assert_allclose(p[-1], ROW[0] + 0.5 * stop_s * ROW_V[:3], atol=1e-12)
    turn = rotation(ROW_V[3:], 0.5 * stop_s * np.linalg.norm(ROW_V[3:])).numpy() @ ROW[1]
    np.testing.assert_allclose(R[-1], turn, atol=1e-12)
    speed = np.linalg.norm(v[:, :3], axis=1)
    assert np.all(np.diff(speed) <= 1e-15)  # it only slows down


def test_stop_segment_continues_the_row_and_matches_finite_differences():
    p, R, v, a = _with_row(stop_segment(ROW, RATE, 0.3, 0.1))
    # the first step leaves the row at its velocity (the ramp starts with zero acceleration)
    np.testing.assert_allclose(v[1], ROW_V, atol=1e-4)
    np.testing.assert_allclose(a[1], 0.0, atol=0.02)
    assert_consistent(p, R, v, a, skip_accel=[0])  # the row's own acceleration is not the ramp's
    assert_no_jump(p, R, v)


def test_stop_segment_distance_is_the_integral_of_its_velocity():
    """Independent of the closed form: the trapezoid sum of the planned velocity, row to end."""
    p, R, v, a = _with_row(stop_segment(ROW, RATE, 0.8, 0.0))
    travelled = np.sum(0.5 * (v[1:, :3] + v[:-1, :3]), axis=0) * DT
    np.testing.assert_allclose(p[-1] - p[0], travelled, atol=1e-8)


def test_stop_segment_shorter_than_a_period_stops_in_one_tick():
    p, R, v, a = stop_segment(ROW, RATE, 0.0, 0.05)
    assert len(p) == round((DT + 0.05) * RATE)
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_allclose(p[0], ROW[0] + 0.5 * DT * ROW_V[:3], atol=1e-15)


def test_stop_segment_from_rest_holds_the_row():
    row = (ROW[0], ROW[1], np.zeros(6), np.zeros(6))
    p, R, v, a = stop_segment(row, RATE, 0.2, 0.1)
    np.testing.assert_array_equal(p, np.broadcast_to(ROW[0], p.shape))
    np.testing.assert_allclose(R, np.broadcast_to(ROW[1], R.shape), atol=1e-15)
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)


@pytest.mark.parametrize("k", [150, 900, 1500, 2300])  # hold, move, track, the plan's own stop
def test_a_stop_from_any_tick_of_a_plan_never_jumps(k):
    """What the loop does on Ctrl-C: the plan's rows up to tick k − 1, then the ramp-down from the
    row last sent."""
    plan = _plan()
    arrays = (plan.p, plan.R, plan.xd_dot, plan.xd_ddot)
    seg = stop_segment(tuple(x[k - 1] for x in arrays), RATE, 1.0, 0.5)
    p, R, v, a = (np.concatenate([x[:k], s]) for x, s in zip(arrays, seg, strict=True))
    assert_no_jump(p, R, v)
    assert_consistent(p, R, v, a, skip_accel=[k - 1, *_boundaries(plan.phase[:k])])
    np.testing.assert_array_equal(v[-500:], 0.0)


def test_a_trajectory_that_does_not_start_at_rest_is_refused():
    """No speed ramp: the move to its start would end in a jump of velocity."""
    from torch_nnosc.control.trajectory import Circle
    from torch_nnosc.errors import TrajectoryError
    from torch_nnosc.hardware.motion import plan_motion

    R = np.eye(3)
    circle = Circle(np.zeros(3), R, radius=0.05, period=4.0, ramp=0.0)
    with pytest.raises(TrajectoryError, match="does not start at rest"):
        plan_motion((np.zeros(3), R), circle, seconds=1.0, rate_hz=1000.0)
