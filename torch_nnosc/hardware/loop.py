"""The online loop: one controller, one robot, the safety layer between them, a flight recorder.

The robot clocks it (:meth:`~torch_nnosc.hardware.interface.RobotInterface.read` blocks until the
next tick). Each tick: the reading goes through :meth:`SafetyLayer.check`; if no rule tripped, the
controller computes its torque from the measured ``q`` and the planned target (its compiled step,
inputs in tensors allocated before the loop); the safety layer shapes it; the robot gets it; the
recorder appends the row and, when a batch is full, writes it out in the tick's slack (after the
torque has gone). After a trip the controller is no longer called (adaptation is frozen from the
trip tick on): the layer's fallback goes out until it is done, then the loop stops. Ctrl-C ramps
the motion down to a hold (:func:`~torch_nnosc.hardware.motion.stop_segment`) and stops. A lost
robot ends the loop at once: the recording is closed and the error returned.

Every tick's compute is timed (``time.perf_counter_ns``): the controller, the safety layer, the
recorder, and the whole read-to-write latency, beside the period the robot reports.
:class:`OnlineResult` carries them and their percentiles.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np
import torch

from torch_nnosc.control.controllers import TaskSpaceController
from torch_nnosc.errors import ConfigError, OutputError, RobotError, SafetyTrip, ShapeError
from torch_nnosc.hardware.interface import RobotInterface
from torch_nnosc.hardware.motion import MotionPlan, Phase, stop_segment
from torch_nnosc.hardware.recorder import FlightRecorder
from torch_nnosc.hardware.safety import SafetyLayer
from torch_nnosc.model.targets import TaskTarget

__all__ = ["OnlineResult", "run_online", "timing_summary", "check_loop_thread"]

_PERCENTILES = (50.0, 99.0, 99.9)


def timing_summary(seconds: np.ndarray, budget: float | None = None) -> dict[str, float]:
    """``p50``, ``p99``, ``p99.9``, ``max`` of per-tick times [s] in µs, and the ticks over ``budget`` [s]."""
    if len(seconds) == 0:
        return {"p50_us": math.nan, "p99_us": math.nan, "p99.9_us": math.nan, "max_us": math.nan, "ticks": 0}
    us = seconds * 1e6
    out = {f"p{p:g}_us": float(np.percentile(us, p)) for p in _PERCENTILES}
    out["max_us"] = float(us.max())
    out["ticks"] = len(seconds)
    if budget is not None:
        out["over_budget"] = int(np.count_nonzero(seconds > budget))
    return out


@dataclass
class OnlineResult:
    """What an online run did, tick by tick (arrays of length ``ticks``).

    ``status``: ``"ok"`` (the plan ran to its end), ``"interrupted"`` (Ctrl-C: ramped down and
    stopped), ``"tripped"`` (``trip`` says which rule), ``"robot_error"`` (``error``), or ``"cut"``
    (the loop ran out of its preallocated room: a bug).
    """

    status: str
    ticks: int
    rate_hz: float
    trip: SafetyTrip | None
    error: BaseException | None
    phase: np.ndarray  # (N,) uint8, Phase
    t: np.ndarray  # (N,) [s] robot time
    p: np.ndarray  # (N, 3) [m] the tool position the controller computed from the reading (NaN when not run)
    p_d: np.ndarray  # (N, 3) [m]
    tau_sent: np.ndarray  # (N, n) [N m]
    flags: np.ndarray  # (N,) uint32
    period: np.ndarray  # (N,) [s] as the robot reported it
    compute: dict[str, np.ndarray]  # controller, safety, recorder, latency (read to write), busy (the whole tick) [s]
    track_start: int = 0
    track_end: int = 0
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def client_late_ticks(self) -> int:
        """Ticks on which the client itself took longer than a period (read to the end of its work,
        the recorder's write included): the ticks it made late, whatever the robot's clock says."""
        busy = self.compute.get("busy")
        return 0 if busy is None else int(np.count_nonzero(busy > 1.0 / self.rate_hz))

    @property
    def e_pos(self) -> np.ndarray:
        """(N,) [m] ‖p_d − p‖."""
        return np.linalg.norm(self.p_d - self.p, axis=1)

    def tracking(self, last_seconds: float | None = None) -> dict[str, float]:
        """Max and RMS of ‖e_pos‖ [mm] over the tracked ticks (the last ``last_seconds`` of them)."""
        rows = np.flatnonzero(self.phase == Phase.TRACK)
        if last_seconds is not None and len(rows):
            rows = rows[rows >= rows[-1] + 1 - int(round(last_seconds * self.rate_hz))]
        e = self.e_pos[rows]
        e = e[np.isfinite(e)]
        if len(e) == 0:
            return {"max_mm": math.nan, "rms_mm": math.nan, "seconds": 0.0}
        return {
            "max_mm": float(e.max() * 1e3),
            "rms_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
            "seconds": len(e) / self.rate_hz,
        }

    def timing(self) -> dict[str, dict[str, float]]:
        """Percentiles [µs] of each compute part and of the reported period."""
        budget = 1.0 / self.rate_hz
        out = {name: timing_summary(v, budget if name == "latency" else None) for name, v in self.compute.items()}
        out["period"] = timing_summary(self.period[1:])
        return out


class _Interrupt:
    """SIGINT sets a flag (the loop ramps down at the next tick) instead of raising mid-tick."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    @contextmanager
    def installed(self) -> Iterator[None]:
        main = threading.current_thread() is threading.main_thread()
        if main:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        try:
            yield
        finally:
            if main:
                signal.signal(signal.SIGINT, self._previous)


Undo = Callable[[], None]


def _pin(cpu: int) -> Undo:
    """Pin the calling thread to ``cpu``; returns what undoes it. :class:`ConfigError` where it cannot."""
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        raise ConfigError(f"online.cpu {cpu}: not a CPU this process may run on ({sorted(before)})") from None
    return lambda: os.sched_setaffinity(0, before)


def _fifo(priority: int) -> Undo:
    """Run the calling thread under SCHED_FIFO at ``priority``; returns what undoes it."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise ConfigError(
            f"online.priority {priority}: SCHED_FIFO refused ({exc.strerror}); it needs CAP_SYS_NICE "
            "or an rtprio limit (ulimit -r, /etc/security/limits.conf), as libfranka's realtime mode does"
        ) from None
    return lambda: os.sched_setscheduler(0, policy, param)


def _thread_settings(cpu: int | None, priority: int | None) -> list[Undo]:
    undo: list[Undo] = []
    try:
        if cpu is not None:
            undo.append(_pin(cpu))
        if priority is not None:
            undo.append(_fifo(priority))
    except ConfigError:
        for step in reversed(undo):
            step()
        raise
    return undo


def check_loop_thread(cpu: int | None = None, priority: int | None = None) -> None:
    """Whether the loop's thread can be pinned to ``cpu`` and run at SCHED_FIFO ``priority`` here:
    both tried and undone at once (:class:`ConfigError` naming the key where not), so that a run
    can refuse them before it connects to a robot."""
    for step in reversed(_thread_settings(cpu, priority)):
        step()


@contextmanager
def _realtime_process(cpu: int | None = None, priority: int | None = None) -> Iterator[None]:
    """The loop's thread for its deadline: no garbage collection (objects made so far are frozen out
    of it); optionally pinned to one ``cpu`` and run at SCHED_FIFO ``priority`` (1-99), both undone
    after. Raises :class:`ConfigError` before the first tick where either cannot be had."""
    restore = _thread_settings(cpu, priority)
    try:
        enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        restore.append(gc.unfreeze)
        if enabled:
            restore.append(gc.enable)
        yield
    finally:
        for undo in reversed(restore):
            undo()


class _Loop:
    def __init__(
        self,
        controller: TaskSpaceController,
        robot: RobotInterface,
        plan: MotionPlan,
        safety: SafetyLayer,
        recorder: FlightRecorder | None,
        cpu: int | None = None,
        priority: int | None = None,
        spin_us: float | None = None,
    ):
        n = robot.n_joints
        self.cpu, self.priority = cpu, priority
        self.spin_ns = None if spin_us is None else int(spin_us * 1e3)
        if controller.n_dof != n:
            raise ShapeError(f"the controller has {controller.n_dof} joints, the robot {n}")
        if controller.batch_size != 1:
            raise ShapeError(f"an online controller controls one robot, got batch_size {controller.batch_size}")
        self.controller, self.robot, self.plan, self.safety, self.recorder = controller, robot, plan, safety, recorder
        self.rate = robot.rate_hz
        dtype, device = controller.dtype, controller.device
        # inputs of the step, allocated once; rows are copied in each tick
        self.q_np = np.zeros(n)
        self.target_np = (np.zeros((1, 3)), np.zeros((1, 3, 3)), np.zeros((1, 6)), np.zeros((1, 6)))
        self.shared = dtype == torch.float64 and device.type == "cpu"
        if self.shared:
            self.q_t = torch.from_numpy(self.q_np).unsqueeze(0)
            self.target = TaskTarget(*(torch.from_numpy(x) for x in self.target_np))
        else:
            self.q_t = torch.zeros(1, n, dtype=dtype, device=device)
            self.target = TaskTarget(*(torch.zeros(x.shape, dtype=dtype, device=device) for x in self.target_np))
        self.p_cols = controller.signal_columns("p")
        self.tau_ctrl = np.zeros(n)
        self.p_tool = np.full(3, math.nan)
        # per-tick results: the plan's length plus room for a ramp-down started at its last tick
        # and for a whole fallback after a trip at any tick
        fallback = int(math.ceil(safety.spec.fallback_seconds * self.rate))
        ramp_down = int(math.ceil((plan.stop_seconds + plan.hold_seconds) * self.rate))
        cap = len(plan) + ramp_down + fallback + 16
        self.cap = cap
        self.rec: dict[str, np.ndarray] = {
            "phase": np.zeros(cap, np.uint8),
            "t": np.zeros(cap),
            "p": np.full((cap, 3), math.nan),
            "p_d": np.zeros((cap, 3)),
            "tau_sent": np.zeros((cap, n)),
            "flags": np.zeros(cap, np.uint32),
            "period": np.zeros(cap),
        }
        self.times = {name: np.zeros(cap) for name in ("controller", "safety", "recorder", "latency", "busy")}
        self.interrupt = _Interrupt()

    def _step_controller(self, tick: int, k: int, arrays: tuple[np.ndarray, ...]) -> np.ndarray:
        for dst, src in zip(self.target_np, arrays, strict=True):
            dst[0] = src[k]
        if not self.shared:
            self.q_t.copy_(torch.from_numpy(self.q_np).unsqueeze(0))
            for dst_t, src_np in zip(self.target, self.target_np, strict=True):
                dst_t.copy_(torch.from_numpy(src_np))
        self.tau_ctrl[:] = math.nan
        try:
            tau = self.controller.step_tensor(self.q_t, self.target)
        except Exception as exc:  # a singularity, a non-finite output (state unchanged), or a bug
            self.safety.latch("controller", tick, {"error": f"{type(exc).__name__}: {exc}"})
            self.p_tool[:] = math.nan  # no tool position of this reading
            return self.safety.fallback(self.q_np)
        self.tau_ctrl[:] = tau.detach().cpu().numpy()[0] if not self.shared else tau.numpy()[0]
        packed = self.controller.last_packed
        if packed is not None:
            self.p_tool[:] = (packed if self.shared else packed.cpu()).numpy()[0, self.p_cols]
        return self.safety.command(self.tau_ctrl, self.q_np)

    def _prepare(self, arrays: tuple[np.ndarray, ...]) -> None:
        """Build the controller's step (compile or load it) before the first tick, state untouched."""
        self.q_np[:] = self.robot.initial_q()
        for dst, src in zip(self.target_np, arrays, strict=True):
            dst[0] = src[0]
        q = self.q_t if self.shared else torch.from_numpy(self.q_np).unsqueeze(0)
        target = self.target if self.shared else TaskTarget(*(torch.from_numpy(x) for x in self.target_np))
        self.controller.prepare(q, target)

    def run(self) -> OnlineResult:
        plan, safety, robot, rec = self.plan, self.safety, self.robot, self.recorder
        arrays: tuple[np.ndarray, ...] = (plan.p, plan.R, plan.xd_dot, plan.xd_ddot)
        phases = plan.phase
        k, tick, status = 0, 0, "ok"
        error: BaseException | None = None
        stopping = False
        rec_time = 0.0
        clock = time.perf_counter_ns
        self.p_tool[:] = math.nan
        self._prepare(arrays)
        spin = self.spin_ns is not None and robot.paced
        # spin until the nominal period minus the margin after the last tick: never later, so a tick
        # that comes early (a simulator catching up) is not missed; then read() blocks briefly
        until_ns = int(1e9 / self.rate) - (self.spin_ns or 0)
        t0 = 0
        with self.interrupt.installed(), _realtime_process(self.cpu, self.priority):
            while tick < self.cap:
                if spin and tick > 0:  # busy-wait to just before the next tick: a thread that sleeps
                    until = t0 + until_ns  # the whole wait wakes to cold caches (3x slower here)
                    while clock() < until:
                        pass
                try:
                    reading = robot.read()
                except RobotError as exc:
                    status, error = "robot_error", exc
                    break
                t0 = clock()
                self.q_np[:] = reading.q
                if tick == 0:
                    safety.reset(self.q_np)
                if self.interrupt.requested and not stopping and safety.trip is None:
                    stopping, status = True, "interrupted"
                    j = max(k - 1, 0)  # the row sent last tick: the ramp's first row is one tick after it
                    arrays = stop_segment(
                        (arrays[0][j], arrays[1][j], arrays[2][j], arrays[3][j]),
                        self.rate,
                        plan.stop_seconds,
                        plan.hold_seconds,
                    )
                    phases = np.full(len(arrays[0]), Phase.STOP, np.uint8)
                    k = 0
                p_tool = self.p_tool if tick > 0 else None
                ok = safety.check(tick, self.q_np, reading.period, p_tool, arrays[0][k])
                t1 = clock()
                if ok:
                    sent = self._step_controller(tick, k, arrays)
                else:
                    self.tau_ctrl[:] = math.nan  # not run: replay skips the tick
                    sent = safety.fallback(self.q_np)
                t2 = clock()
                try:
                    robot.write(sent)
                except RobotError as exc:
                    status, error = "robot_error", exc
                    break
                t3 = clock()
                phase = Phase.FALLBACK if safety.trip is not None else phases[k]
                if rec is not None:
                    try:
                        self._record(rec, tick, reading, arrays, k, sent, ok, phase, t0, t1, t2, rec_time)
                    except OutputError as exc:  # the disk is full, the file was lost: no run without a record
                        safety.latch("recorder", tick, {"error": str(exc)})
                        rec = None
                t4 = clock()
                rec_time = (t4 - t3) * 1e-9
                self._store(tick, reading, phase, arrays[0][k], sent, ok, t0, t1, t2, t3, t4)
                self.times["busy"][tick] = (clock() - t0) * 1e-9  # the client's whole tick, before it waits
                tick += 1
                if safety.trip is not None:
                    if safety.fallback_done:
                        status = "tripped"
                        break
                    continue
                k += 1
                if k >= len(arrays[0]):
                    break
            else:  # out of room before the plan's end (cannot happen: the room is the plan's and more)
                status = "cut"
        return self._result(tick, status, error)

    def _record(self, rec, tick, reading, arrays, k, sent, ok, phase, t0, t1, t2, rec_time) -> None:
        """Append the tick's row; write the batch out when it is full (the torque has gone already)."""
        rec.append(
            tick,
            reading.t,
            self.q_np,
            arrays[0][k],
            arrays[1][k],
            arrays[2][k],
            arrays[3][k],
            self.tau_ctrl,
            sent,
            self.safety.flags,
            ok and self.safety.trip is None and self.controller_adapts,  # a refused step adapted nothing
            phase,
            reading.period,
            (t2 - t1) * 1e-9 if ok else 0.0,
            (t1 - t0) * 1e-9,
            rec_time,
        )
        if rec.due:
            rec.flush()

    @property
    def controller_adapts(self) -> bool:
        return bool(getattr(self.controller, "adapt", False))

    def _store(self, tick, reading, phase, p_d, sent, ok, t0, t1, t2, t3, t4) -> None:
        r, c = self.rec, self.times
        r["phase"][tick] = phase
        r["t"][tick] = reading.t
        if ok:
            r["p"][tick] = self.p_tool
        r["p_d"][tick] = p_d
        r["tau_sent"][tick] = sent
        r["flags"][tick] = self.safety.flags
        r["period"][tick] = reading.period
        c["controller"][tick] = (t2 - t1) * 1e-9 if ok else 0.0
        c["safety"][tick] = (t1 - t0) * 1e-9  # the checks of the reading; the command's share is in controller
        c["recorder"][tick] = (t4 - t3) * 1e-9
        c["latency"][tick] = (t3 - t0) * 1e-9

    def _result(self, ticks: int, status: str, error: BaseException | None) -> OnlineResult:
        cut = {name: v[:ticks].copy() for name, v in self.rec.items()}
        times = {name: v[:ticks].copy() for name, v in self.times.items()}
        return OnlineResult(
            status=status,
            ticks=ticks,
            rate_hz=self.rate,
            trip=self.safety.trip,
            error=error,
            compute=times,
            track_start=self.plan.track_start,
            track_end=self.plan.track_end,
            phase=cut["phase"],
            t=cut["t"],
            p=cut["p"],
            p_d=cut["p_d"],
            tau_sent=cut["tau_sent"],
            flags=cut["flags"],
            period=cut["period"],
        )


def run_online(
    controller: TaskSpaceController,
    robot: RobotInterface,
    plan: MotionPlan,
    safety: SafetyLayer,
    recorder: FlightRecorder | None = None,
    *,
    cpu: int | None = None,
    priority: int | None = None,
    spin_us: float | None = None,
) -> OnlineResult:
    """Run ``plan`` on ``robot`` with ``controller``, every command through ``safety``.

    ``cpu`` pins the loop's thread to one CPU, ``priority`` runs it at that SCHED_FIFO priority
    (1-99; it needs CAP_SYS_NICE or an rtprio limit): both are undone after the loop. ``spin_us``
    busy-waits after each tick until that many µs before the next is due, instead of sleeping in
    ``read()`` the whole wait (a core at 100 %, for a step that does not wake to cold caches).

    The loop stops at the plan's end, after a trip's fallback, on Ctrl-C (after ramping down), or
    when the robot is lost; it never raises for those (see :class:`OnlineResult`'s ``status``). The
    recorder, when given, is closed at the end, whatever happened. Warns (``RuntimeWarning``) when
    the p99.9 read-to-write latency passes half the robot's period.
    """
    try:
        result = _Loop(controller, robot, plan, safety, recorder, cpu, priority, spin_us).run()
    finally:
        if recorder is not None:
            recorder.close()
    p999 = result.timing()["latency"]["p99.9_us"]
    if math.isfinite(p999) and p999 * 1e-6 > 0.5 / robot.rate_hz:
        warnings.warn(
            f"the loop's p99.9 read-to-write latency {p999:.0f} µs is over half the robot's period "
            f"({0.5e6 / robot.rate_hz:.0f} µs)",
            RuntimeWarning,
            stacklevel=2,
        )
    return result
