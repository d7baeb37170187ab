"""The online loop on the simulated robot: a nominal run, every safety rule tripping on the robot
(what the robot received checked from the recording and from torques logged as the robot got
them), the faults a real robot shows (late, stale, dropped, lost), Ctrl-C, and the motion's
continuity as the loop sent it.

The controllers run eager (compile=False, about 1–2 ms a tick here), so runs are a few hundred
ticks: hold 0.05 s, the shortest move, track 0.2–0.3 s. Independent references: the recorded
readings (q, period) with the rules' documented thresholds, the robot's own log of the torques it
was sent, and the documented fallback (k (q_trip − q) − d q̇, clamped, then rate-limited).
"""

import dataclasses
import math
import os
import signal
import threading

import numpy as np
import pytest
import torch

from torch_nnosc import LagrangianController, NNObserverController
from torch_nnosc.control.trajectory import Circle
from torch_nnosc.errors import RobotError, SingularityError
from torch_nnosc.hardware.interface import Reading
from torch_nnosc.hardware.loop import run_online
from torch_nnosc.hardware.motion import Phase, plan_motion
from torch_nnosc.hardware.recorder import FlightRecorder, read_recording
from torch_nnosc.hardware.safety import Flag, SafetyLayer, SafetySpec
from torch_nnosc.hardware.simulated import Faults, SimulatedRobot
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot
from torch_nnosc.model.targets import TaskTarget

# eager controllers are slower than the latency budget: the loop's warning is expected here
pytestmark = pytest.mark.filterwarnings("ignore:the loop's p99.9 read-to-write latency:RuntimeWarning")

PUMA = load_robot("puma560")
PUMA_GC = dataclasses.replace(PUMA, gravity_compensated=True)  # an arm that adds g(q) itself (as a Franka)
HOME = np.asarray(PUMA.keyframe("home"), dtype=np.float64)
LOWER, UPPER = PUMA.joint_limits[:, 0], PUMA.joint_limits[:, 1]


class LoggingRobot(SimulatedRobot):
    """The simulated robot, keeping every torque it received (a dropped write is not received);
    optionally a non-finite reading or period at a tick, or a SIGINT sent from its read."""

    def __init__(self, robot=PUMA, *, nan_q_at=None, nan_period_at=None, sigint_at=None, **kw):
        super().__init__(robot, **kw)
        self.received: list[np.ndarray] = []
        self.nan_q_at, self.nan_period_at, self.sigint_at = nan_q_at, nan_period_at, sigint_at

    def read(self) -> Reading:
        r = super().read()
        if self.tick == self.sigint_at:
            os.kill(os.getpid(), signal.SIGINT)
        if self.tick == self.nan_q_at:
            q = r.q.copy()
            q[2] = math.nan
            return Reading(r.t, q, r.period)
        if self.tick == self.nan_period_at:
            return Reading(r.t, r.q, math.nan)
        return r

    def write(self, tau: np.ndarray) -> None:
        dropped = self.tick in self.faults.dropped
        super().write(tau)
        if not dropped:
            self.received.append(np.array(tau, dtype=np.float64))


def _start_pose(kin: Kinematics, q0: np.ndarray):
    p, R = kin.forward_kinematics(torch.as_tensor(q0).unsqueeze(0))
    return p[0].numpy(), R[0].numpy()


def _plan(
    robot, *, offset=(0.0, 0.0, 0.0), seconds=0.2, radius=0.02, period=0.5, ramp=0.1, stop=0.05, hold=0.05, move=0.05
):
    """A short run from the robot's pose: hold, the shortest move (to ``offset``), a circle, stop."""
    kin = Kinematics(robot.description)
    p0, R0 = _start_pose(kin, robot.initial_q())
    traj = Circle(p0 + np.asarray(offset), R0, radius=radius, period=period, ramp=ramp)
    plan = plan_motion(
        (p0, R0),
        traj,
        seconds=seconds,
        rate_hz=robot.rate_hz,
        hold_seconds=hold,
        min_move_seconds=move,
        move_speed=10.0,
        move_angular_speed=10.0,
        stop_seconds=stop,
    )
    return plan, (p0, R0)


def _layer(robot, plan, **spec) -> SafetyLayer:
    s = SafetySpec(**spec)
    margin = s.workspace_margin
    return SafetyLayer(
        s,
        torque_limits=robot.torque_limits,
        joint_limits=robot.description.joint_limits,
        period=robot.period,
        gravity_compensated=robot.gravity_compensated,
        workspace=(plan.p.min(axis=0) - margin, plan.p.max(axis=0) + margin),
    )


def _controller(robot, kind=LagrangianController, **kw):
    return kind(robot.description, dt=robot.period, compile=False, **kw)


def _run(tmp_path, robot, plan, layer, controller=None):
    controller = controller or _controller(robot)
    recorder = FlightRecorder(tmp_path / "run.arrows", n_joints=robot.n_joints, metadata={"test": True})
    result = run_online(controller, robot, plan, layer, recorder)
    assert recorder.closed
    rec = read_recording(tmp_path / "run.arrows")
    assert rec.complete and rec.n_rows == result.ticks
    return result, rec.columns


def _count_calls(controller) -> list[int]:
    calls = [0]
    step = controller.step_tensor

    def counted(*args, **kwargs):
        calls[0] += 1
        return step(*args, **kwargs)

    controller.step_tensor = counted
    return calls


def expected_fallback(cols, trip_tick, layer, *, velocity=None):
    """The documented fallback from the trip tick on, from the recorded readings: the target (zero
    for a gravity-compensated robot, else τ_last + k (q_trip − q) − d q̇), clamped, then moved from the last
    torque sent by at most the rate limit."""
    spec = layer.spec
    q, sent = cols["q"], cols["tau_sent"]
    cap = np.asarray(layer.tau_max)
    step = math.inf if spec.torque_rate_limit is None else spec.torque_rate_limit * layer.period
    q_trip = q[trip_tick]
    out = []
    prev = sent[trip_tick - 1] if trip_tick > 0 else np.zeros(q.shape[1])
    for t in range(trip_tick, len(q)):
        if layer.gravity_compensated:
            target = np.zeros(q.shape[1])
        else:
            qd = 0.0 if velocity is None else velocity[t]
            feedforward = sent[trip_tick - 1] if trip_tick > 0 else 0.0  # the last torque sent before the trip
            target = feedforward + spec.hold_stiffness * (q_trip - q[t]) - spec.hold_damping * qd
        target = np.clip(target, -cap, cap)
        prev = np.clip(target, prev - step, prev + step)
        out.append(prev)
    return np.array(out)


def guard_velocity(q: np.ndarray, period: np.ndarray, cutoff: float, nominal: float) -> np.ndarray:
    """The velocity guard as documented: the backward difference over the reported period, low-passed
    by one pole at ``cutoff`` (discrete pole exp(−2π f_c T)), from rest at the first reading."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * nominal)
    qd = np.zeros_like(q)
    for t in range(1, len(q)):
        p = period[t] if period[t] > 0 else nominal
        qd[t] = qd[t - 1] + alpha * ((q[t] - q[t - 1]) / p - qd[t - 1])
    return qd


def assert_targets_continuous(cols, dt):
    """The targets sent never jump: each tick's position step within the planned speed × dt (and a
    hair), each velocity step within |a| dt."""
    p, v, a = cols["p_d"], cols["xd_dot"], cols["xd_ddot"]
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    speed = np.linalg.norm(v[:, :3], axis=1)
    allowed = np.maximum(speed[1:], speed[:-1]) * dt + 1e-8
    worst = int(np.argmax(step - allowed))
    assert np.all(step <= allowed), f"target step {step[worst]:.3g} m > {allowed[worst]:.3g} m at tick {worst}"
    dv = np.abs(np.diff(v, axis=0)).max(axis=1)
    amax = np.abs(a).max(axis=1)
    allowed = np.maximum(amax[1:], amax[:-1]) * dt * 1.01 + 1e-8
    worst = int(np.argmax(dv - allowed))
    assert np.all(dv <= allowed), f"target velocity step {dv[worst]:.3g} at tick {worst}"


def assert_rate_limited(cols, layer, start=0):
    """Every step of the torque sent is within the rate limit (from zero before the first tick)."""
    sent = np.vstack([np.zeros(cols["tau_sent"].shape[1]), cols["tau_sent"]])[start:]
    step = layer.spec.torque_rate_limit * layer.period
    assert np.abs(np.diff(sent, axis=0)).max() <= step * (1 + 1e-9)


def assert_received(robot, cols, dropped=()):
    """The robot got exactly the torques recorded as sent (but the dropped ones)."""
    kept = [t for t in range(len(cols["tau_sent"])) if t not in dropped]
    np.testing.assert_array_equal(np.array(robot.received), cols["tau_sent"][kept])
    # the plant's last step (in the last read) ran on the torque written the tick before
    np.testing.assert_array_equal(robot.plant.commanded_torque[0], robot.received[-2])


def assert_tripped(result, cols, rule, tick, layer):
    assert result.status == "tripped", (result.status, result.trip, result.error)
    assert (result.trip.rule, result.trip.tick) == (rule, tick), str(result.trip)
    fallback_ticks = math.ceil(layer.spec.fallback_seconds / layer.period - 1e-9)
    assert result.ticks == tick + fallback_ticks  # the fallback ran its time (trip tick included), then stopped
    ran = np.isfinite(cols["tau_controller"]).all(axis=1)
    assert ran[:tick].all() and not ran[tick:].any()  # the controller not called from the trip tick on
    np.testing.assert_array_equal(cols["phase"][tick:], Phase.FALLBACK)
    assert not (cols["phase"][:tick] == Phase.FALLBACK).any()
    assert cols["safety_flags"][tick] & Flag.FALLBACK and (cols["safety_flags"][tick:] & Flag.FALLBACK).all()
    assert np.isfinite(cols["tau_sent"]).all()


# --- a nominal run ------------------------------------------------------------------------------
def test_nominal_run_tracks_starts_at_the_measured_pose_and_ends_at_rest(tmp_path):
    robot = LoggingRobot()
    plan, (p0, R0) = _plan(robot)
    layer = _layer(robot, plan)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert result.status == "ok" and result.trip is None and result.error is None
    assert result.ticks == len(plan) == robot.writes
    np.testing.assert_array_equal(cols["phase"], plan.phase)
    np.testing.assert_array_equal(cols["p_d"], plan.p)
    np.testing.assert_array_equal(cols["p_d"][0], p0)  # target 0 is the tool pose of the first reading
    np.testing.assert_array_equal(cols["R_d"][0].reshape(3, 3), R0)
    np.testing.assert_array_equal(cols["xd_dot"][-20:], 0.0)  # the last targets at rest
    assert_targets_continuous(cols, robot.period)
    assert np.isfinite(cols["tau_controller"]).all()
    quiet = cols["safety_flags"] == 0
    assert quiet.mean() > 0.9
    np.testing.assert_array_equal(cols["tau_sent"][quiet], cols["tau_controller"][quiet])
    assert_received(robot, cols)
    assert result.tracking()["max_mm"] < 20.0
    np.testing.assert_array_equal(cols["tick"], np.arange(result.ticks))
    assert np.all(np.diff(cols["t"]) > 0)


def test_nominal_run_of_an_nn_observer_controller(tmp_path):
    robot = LoggingRobot()
    plan, _ = _plan(robot, seconds=0.1)
    layer = _layer(robot, plan)
    result, cols = _run(tmp_path, robot, plan, layer, _controller(robot, NNObserverController))
    assert result.status == "ok", result.trip
    assert cols["adapt"].all()  # it adapted on every tick the controller ran
    assert_received(robot, cols)


# --- the limits that shape the command, on the robot ------------------------------------------------
def test_torque_clamp_on_the_robot(tmp_path):
    robot = LoggingRobot()
    plan, _ = _plan(robot, seconds=0.1)
    margin = 0.15  # joint 2 holds about 37 N m of gravity at home: over 0.15 × 186 N m
    layer = _layer(
        robot, plan, torque_margin=margin, joint_band=0.0, tracking_error_limit=None, joint_velocity_limit=None
    )
    result, cols = _run(tmp_path, robot, plan, layer)
    cap = robot.torque_limits * margin
    ran = np.isfinite(cols["tau_controller"]).all(axis=1)
    assert ran.sum() > 100
    tau, sent = cols["tau_controller"][ran], cols["tau_sent"][ran]
    np.testing.assert_array_equal(sent, np.clip(tau, -cap, cap))
    over = (np.abs(tau) > cap).any(axis=1)
    assert over.any()
    np.testing.assert_array_equal((cols["safety_flags"][ran] & Flag.CLAMPED) != 0, over)
    assert np.all(np.abs(cols["tau_sent"]) <= cap)
    assert_received(robot, cols)


def test_torque_rate_limit_on_the_robot(tmp_path):
    robot = LoggingRobot(PUMA_GC)
    plan, _ = _plan(robot)
    layer = _layer(robot, plan, torque_rate_limit=1000.0, joint_band=0.0)  # a Franka's: 1 N m a tick
    result, cols = _run(tmp_path, robot, plan, layer)
    assert result.status == "ok", result.trip
    assert_rate_limited(cols, layer)
    limited = (cols["safety_flags"] & Flag.RATE_LIMITED) != 0
    assert 0 < limited.sum() < len(limited)
    free = cols["safety_flags"] == 0
    np.testing.assert_array_equal(cols["tau_sent"][free], cols["tau_controller"][free])
    # where it cut, the step is exactly the limit on some joint
    steps = np.abs(np.diff(np.vstack([np.zeros(6), cols["tau_sent"]]), axis=0))
    np.testing.assert_allclose(steps[limited].max(axis=1), 1.0, rtol=1e-9)
    assert_received(robot, cols)


def test_joint_band_repulsion_on_the_robot(tmp_path):
    band, stiffness = 0.1, 20.0
    q0 = HOME.copy()
    q0[0] = LOWER[0] + 0.05  # joint 1 in the band, 0.05 rad deep, well clear of joint_trip
    robot = LoggingRobot(q0=q0)
    plan, _ = _plan(robot)
    layer = _layer(robot, plan, joint_band=band, joint_band_stiffness=stiffness)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert result.status == "ok", result.trip
    q = cols["q"]
    depth = np.maximum(LOWER + band - q, 0.0) - np.maximum(q - (UPPER - band), 0.0)
    in_band = (depth != 0).any(axis=1)
    assert in_band.all()
    np.testing.assert_allclose(cols["tau_sent"] - cols["tau_controller"], stiffness * depth, rtol=0, atol=1e-9)
    assert (depth[:, 0] > 0).all()  # pushed up, away from the lower limit
    assert ((cols["safety_flags"] & Flag.JOINT_BAND) != 0).all()
    assert_received(robot, cols)


# --- the rules that trip, on the robot ----------------------------------------------------------
def test_joint_limit_trip_on_the_robot_holds_at_the_trip_pose(tmp_path):
    trip_at = 0.01
    q0 = HOME.copy()
    q0[0] = LOWER[0] + 0.02  # joint 1 0.02 rad from its lower limit; the move turns it toward it
    robot = LoggingRobot(q0=q0)
    kin = Kinematics(PUMA)
    J = kin.jacobian(torch.as_tensor(q0).unsqueeze(0))[0, :3, 0].numpy()
    offset = -0.03 * J / np.linalg.norm(J)  # 3 cm along −∂p/∂q1: about −0.05 rad of joint 1
    plan, _ = _plan(robot, offset=offset, move=0.3)
    layer = _layer(
        robot,
        plan,
        joint_trip=trip_at,
        joint_band=0.0,
        torque_rate_limit=2000.0,
        hold_damping=0.0,
        fallback_seconds=0.1,
    )
    controller = _controller(robot)
    calls = _count_calls(controller)
    result, cols = _run(tmp_path, robot, plan, layer, controller)
    q = cols["q"]
    first = int(np.flatnonzero((q < LOWER + trip_at).any(axis=1) | (q > UPPER - trip_at).any(axis=1))[0])
    assert first > 50 and cols["phase"][first - 1] == Phase.MOVE
    assert_tripped(result, cols, "joint_limit", first, layer)
    assert calls[0] == first + 1  # ticks 0 .. first − 1, and prepare()'s call before the loop
    assert result.trip.values["joint"] == 1 and result.trip.values["q"] == q[first, 0]
    np.testing.assert_allclose(cols["tau_sent"][first:], expected_fallback(cols, first, layer), rtol=0, atol=1e-9)
    assert_rate_limited(cols, layer, start=first)
    assert_received(robot, cols)


def test_joint_limit_trip_at_the_first_tick(tmp_path):
    q0 = HOME.copy()
    q0[3] = UPPER[3] - 0.005  # inside joint_trip from the start: the controller never runs
    robot = LoggingRobot(q0=q0)
    plan, _ = _plan(robot)
    layer = _layer(robot, plan, torque_rate_limit=1000.0, fallback_seconds=0.05)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert_tripped(result, cols, "joint_limit", 0, layer)
    assert result.trip.values["joint"] == 4
    assert_rate_limited(cols, layer)  # from zero: the damped hold ramps up at the rate limit
    assert_received(robot, cols)


def test_joint_velocity_trip_on_the_robot(tmp_path):
    robot = LoggingRobot()
    plan, _ = _plan(robot, offset=(0.0, 0.04, -0.03))  # 5 cm in 0.05 s: joints turn at about 1 rad/s
    limit, cutoff = 0.3, 50.0
    layer = _layer(robot, plan, joint_velocity_limit=limit, velocity_cutoff_hz=cutoff, tracking_error_limit=None)
    result, cols = _run(tmp_path, robot, plan, layer)
    qd = guard_velocity(cols["q"], cols["period"], cutoff, robot.period)
    first = int(np.flatnonzero((np.abs(qd) > limit).any(axis=1))[0])
    assert_tripped(result, cols, "joint_velocity", first, layer)
    j = result.trip.values["joint"] - 1
    assert result.trip.values["qd"] == pytest.approx(qd[first, j], rel=1e-9)
    assert abs(qd[first - 1]).max() <= limit
    np.testing.assert_allclose(
        cols["tau_sent"][first:], expected_fallback(cols, first, layer, velocity=qd), rtol=0, atol=1e-9
    )
    assert_received(robot, cols)


def test_workspace_trip_on_the_robot(tmp_path):
    robot = LoggingRobot()
    plan, (p0, _) = _plan(robot, radius=0.03)
    lo, hi = p0 - 0.01, p0 + 0.01  # the circle (6 cm across) leaves this 2 cm box
    layer = _layer(robot, plan, workspace_min=tuple(lo), workspace_max=tuple(hi))
    result, cols = _run(tmp_path, robot, plan, layer)
    p = result.p  # the tool position the controller computed from each reading; checked the next tick
    outside = ((p < lo) | (p > hi)).any(axis=1)
    first = int(np.flatnonzero(outside)[0]) + 1
    assert cols["phase"][first - 1] == Phase.TRACK
    assert_tripped(result, cols, "workspace", first, layer)
    np.testing.assert_array_equal(result.trip.values["p"], p[first - 1])
    assert_received(robot, cols)


def test_tracking_error_trip_on_the_robot(tmp_path):
    robot = LoggingRobot()
    plan, _ = _plan(robot, radius=0.03, period=0.4)
    limit = 0.002
    layer = _layer(robot, plan, tracking_error_limit=limit)
    result, cols = _run(tmp_path, robot, plan, layer)
    # tick t checks the tool position of reading t − 1 against the target of tick t
    err = np.linalg.norm(result.p[:-1] - cols["p_d"][1:], axis=1)
    first = int(np.flatnonzero(err > limit)[0]) + 1
    assert_tripped(result, cols, "tracking_error", first, layer)
    assert result.trip.values["error"] == pytest.approx(err[first - 1], rel=1e-12)
    assert_received(robot, cols)


@pytest.mark.parametrize("where", ["q", "period"])
def test_non_finite_reading_trips_on_the_robot(tmp_path, where):
    k = 120
    robot = LoggingRobot(**{f"nan_{where}_at": k})
    plan, _ = _plan(robot)
    layer = _layer(robot, plan, torque_rate_limit=2000.0, fallback_seconds=0.05)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert_tripped(result, cols, "non_finite", k, layer)
    assert_rate_limited(cols, layer)
    assert_received(robot, cols)


@pytest.mark.parametrize("gravity_compensated", [False, True])
def test_deadline_trip_on_the_robot_sends_the_fallback_through_the_rate_limit(tmp_path, gravity_compensated):
    k = 200
    robot = LoggingRobot(PUMA_GC if gravity_compensated else PUMA, faults=Faults(late={k: 0.030}))
    assert robot.gravity_compensated is gravity_compensated
    plan, _ = _plan(robot)
    cutoff = 50.0
    layer = _layer(robot, plan, torque_rate_limit=500.0, fallback_seconds=0.1, velocity_cutoff_hz=cutoff)
    controller = _controller(robot)
    calls = _count_calls(controller)
    result, cols = _run(tmp_path, robot, plan, layer, controller)
    assert_tripped(result, cols, "deadline", k, layer)
    assert calls[0] == k + 1  # ticks 0 .. k − 1, and prepare()'s call before the loop
    assert cols["period"][k] == pytest.approx(0.031) and result.trip.values["period"] == pytest.approx(0.031)
    qd = guard_velocity(cols["q"], cols["period"], cutoff, robot.period)
    want = expected_fallback(cols, k, layer, velocity=qd)
    np.testing.assert_allclose(cols["tau_sent"][k:], want, rtol=0, atol=1e-9)
    assert_rate_limited(cols, layer)  # no jump from the last torque of the controller
    if gravity_compensated:
        np.testing.assert_array_equal(cols["tau_sent"][-1], 0.0)  # ramped all the way to zero torque
    assert_received(robot, cols)


def test_a_trip_with_a_long_fallback_still_ends_tripped(tmp_path):
    """The fallback runs its whole time even when that is longer than the rest of the plan."""
    robot = LoggingRobot(PUMA_GC, faults=Faults(late={5: 0.030}))
    plan, _ = _plan(robot, seconds=0.05)
    layer = _layer(robot, plan, fallback_seconds=5.0)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert len(plan) < 1000
    assert_tripped(result, cols, "deadline", 5, layer)


@pytest.mark.parametrize("failure, rule", [("raises", "controller"), ("nan", "non_finite")])
def test_a_controller_that_refuses_or_returns_nan_trips_on_its_tick(tmp_path, failure, rule):
    """The step raises (a singularity) or returns a non-finite torque at tick k: the trip is of tick
    k, the robot never gets that torque, and the fallback follows."""
    k = 150
    robot = LoggingRobot()
    plan, _ = _plan(robot)
    layer = _layer(robot, plan, torque_rate_limit=2000.0, fallback_seconds=0.05, hold_damping=0.0)
    controller = _controller(robot)
    step = controller.step_tensor
    calls = [0]

    def failing(q, target):
        calls[0] += 1
        tau = step(q, target)
        if calls[0] == k + 2:  # prepare() made call 1; tick t makes call t + 2
            if failure == "raises":
                raise SingularityError("injected singularity")
            return torch.full_like(tau, math.nan)
        return tau

    controller.step_tensor = failing
    result, cols = _run(tmp_path, robot, plan, layer, controller)
    assert_tripped(result, cols, rule, k, layer)
    if failure == "raises":
        assert "injected singularity" in result.trip.values["error"]
    np.testing.assert_allclose(cols["tau_sent"][k:], expected_fallback(cols, k, layer), rtol=0, atol=1e-9)
    assert_received(robot, cols)


# --- faults that do not trip ------------------------------------------------------------------
def test_a_5_ms_late_tick_is_counted_not_tripped(tmp_path):
    k = 150
    robot = LoggingRobot(faults=Faults(late={k: 0.005}))
    plan, _ = _plan(robot)
    layer = _layer(robot, plan)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert result.status == "ok", result.trip
    assert cols["period"][k] == pytest.approx(0.006)
    late = (cols["safety_flags"] & Flag.LATE) != 0
    np.testing.assert_array_equal(np.flatnonzero(late), [k])
    assert layer.late_count == 1
    assert np.isfinite(cols["tau_controller"]).all()


@pytest.mark.parametrize("in_a_row, trips", [(4, False), (5, True)])
def test_late_ticks_in_a_row_on_the_robot(tmp_path, in_a_row, trips):
    k = 100
    robot = LoggingRobot(faults=Faults(late={k + i: 0.002 for i in range(in_a_row)}))
    plan, _ = _plan(robot, seconds=0.1)
    layer = _layer(robot, plan, late_ticks=5, fallback_seconds=0.05)
    result, cols = _run(tmp_path, robot, plan, layer)
    late = np.flatnonzero((cols["safety_flags"] & Flag.LATE) != 0)
    if trips:
        np.testing.assert_array_equal(late, np.arange(k, k + 5))  # the tripping tick is late too
        assert_tripped(result, cols, "late_ticks", k + 4, layer)
        assert result.trip.values["in_a_row"] == 5
    else:
        assert result.status == "ok", result.trip
        np.testing.assert_array_equal(late, np.arange(k, k + in_a_row))
        assert layer.late_count == in_a_row


def test_stale_readings_and_dropped_writes_do_not_crash(tmp_path):
    stale, dropped = {180, 181}, {220, 221, 222}  # while tracking: the arm moves
    robot = LoggingRobot(faults=Faults(stale=stale, dropped=dropped))
    plan, _ = _plan(robot)
    layer = _layer(robot, plan)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert result.status == "ok", result.trip
    q = cols["q"]
    np.testing.assert_array_equal(q[180], q[179])  # a stale reading repeats the one before
    np.testing.assert_array_equal(q[181], q[179])
    assert not np.array_equal(q[182], q[179])
    assert robot.writes == result.ticks - len(dropped)
    assert_received(robot, cols, dropped)


def test_disconnect_ends_the_run_with_a_robot_error_and_a_readable_recording(tmp_path):
    k = 90
    robot = LoggingRobot(faults=Faults(disconnect_at=k))
    plan, _ = _plan(robot)
    layer = _layer(robot, plan)
    result, cols = _run(tmp_path, robot, plan, layer)  # read back: complete, n_rows == ticks
    assert result.status == "robot_error" and isinstance(result.error, RobotError)
    assert "tick 90" in str(result.error)
    assert result.ticks == k and len(cols["tick"]) == k and result.trip is None
    assert_received(robot, cols)


# --- Ctrl-C -----------------------------------------------------------------------------------------
def test_sigint_mid_track_ramps_the_motion_down_and_ends_the_loop(tmp_path):
    assert threading.current_thread() is threading.main_thread()  # the loop's handler needs it
    rate = 250.0  # 4 ms ticks: the 1.5 s ramp-down and hold is 375 ticks
    robot = LoggingRobot(rate_hz=rate, sigint_at=None)
    plan, _ = _plan(robot, seconds=1.0, radius=0.03, period=0.8, ramp=0.1, stop=1.0, hold=0.5)
    k = plan.track_start + 60  # mid-track, at full speed
    robot.sigint_at = k
    assert plan.phase[k] == Phase.TRACK and np.linalg.norm(plan.xd_dot[k, :3]) > 0.1
    layer = _layer(robot, plan)
    previous = signal.getsignal(signal.SIGINT)
    result, cols = _run(tmp_path, robot, plan, layer)
    assert signal.getsignal(signal.SIGINT) is previous  # the loop's handler is gone again
    assert result.status == "interrupted" and result.trip is None
    stop = np.flatnonzero(cols["phase"] == Phase.STOP)
    first = int(stop[0])
    assert first in (k, k + 1)  # seen on the tick the signal came in (or the next)
    assert np.all(np.diff(stop) == 1) and stop[-1] == result.ticks - 1  # the ramp-down to the end
    assert result.ticks == first + round(1.5 * rate)  # the plan's 1 s ramp-down and 0.5 s hold, then it ended
    np.testing.assert_array_equal(cols["p_d"][:first], plan.p[:first])  # the plan until the signal
    assert_targets_continuous(cols, 1.0 / rate)
    np.testing.assert_array_equal(cols["xd_dot"][-round(0.5 * rate) :], 0.0)  # the last targets at rest
    np.testing.assert_array_equal(cols["p_d"][-round(0.5 * rate) :], np.broadcast_to(cols["p_d"][-1], (125, 3)))
    assert np.isfinite(cols["tau_controller"]).all()
    assert result.tracking()["max_mm"] < 25.0
    assert_received(robot, cols)


@pytest.mark.slow
def test_compiled_controller_runs_the_loop_like_the_eager_one(tmp_path):
    """compile=True (compiled once per configuration into the test cache, before the first tick by
    prepare()): the torques the loop recorded are the eager step's on the same readings and targets."""
    robot = LoggingRobot()
    plan, _ = _plan(robot, seconds=0.1)
    layer = _layer(robot, plan)
    compiled = LagrangianController(PUMA, dt=robot.period, compile=True)
    result, cols = _run(tmp_path, robot, plan, layer, compiled)
    assert result.status == "ok", result.trip
    assert compiled.compiled
    eager = _controller(robot)
    for t in range(result.ticks):
        row = slice(t, t + 1)
        target = TaskTarget(
            torch.as_tensor(cols["p_d"][row]),
            torch.as_tensor(cols["R_d"][row]).reshape(1, 3, 3),
            torch.as_tensor(cols["xd_dot"][row]),
            torch.as_tensor(cols["xd_ddot"][row]),
        )
        tau = eager(torch.as_tensor(cols["q"][row]), target)
        np.testing.assert_allclose(tau.numpy()[0], cols["tau_controller"][t], rtol=1e-9, atol=1e-9)
