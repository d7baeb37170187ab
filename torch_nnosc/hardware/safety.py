"""The safety layer between the controller and the robot; the online loop cannot skip it.

Every tick the loop hands the layer the robot's reading before the controller runs
(:meth:`SafetyLayer.check`) and the controller's torque after (:meth:`SafetyLayer.command`);
only the layer's output reaches :meth:`~torch_nnosc.hardware.interface.RobotInterface.write`.

Rules that trip (checked on the reading, before the controller, so a tripped tick never adapts):

==================  ===========================================================================
``non_finite``      a NaN/Inf reading, period or torque
``deadline``        one period over ``deadline`` [s] (default 20 ms)
``late_ticks``      ``late_ticks`` periods in a row over ``late_factor`` × the nominal period
``joint_limit``     a joint within ``joint_trip`` [rad] of its limit
``joint_velocity``  a joint speed (backward difference, low-passed) over ``joint_velocity_limit``
``workspace``       the tool outside the Cartesian box (default: the planned path's box grown by
                    ``workspace_margin``)
``tracking_error``  ``‖p_d − p‖`` over ``tracking_error_limit`` [m]
``controller``      the controller refused the tick (non-finite output, a singularity) or failed
``recorder``        the recording cannot be written (a full disk): no run goes on unrecorded
==================  ===========================================================================

The two Cartesian rules see the tool position the controller computed from the previous reading
(≤ one period old): the layer computes no forward kinematics of its own, which would cost more
than the controller's whole step in numpy.

Limits that shape the command without tripping: a soft repulsion in the band of ``joint_band``
[rad] inside each limit (``joint_band_stiffness`` [N m/rad] times the depth), a clamp at
``torque_limits × torque_margin``, and a rate limit of ``torque_rate_limit`` [N m/s] per joint
(the Franka refuses steps above about 1,000 N m/s).

On a trip the layer latches: from that tick on it sends the robot's fallback — zero torque where
the robot holds gravity itself, else a damped hold at the trip pose on top of the last torque
sent (no model here: that torque held the arm against gravity a tick ago) — through the clamp and the
rate limit (the fallback never jumps either), for ``fallback_seconds``; then the loop stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torch_nnosc._checks import finite_number
from torch_nnosc.errors import ConfigError, SafetyTrip

__all__ = ["SafetySpec", "SafetyLayer", "Flag", "RULES", "flag_names"]


class Flag:
    """Bits of the per-tick ``safety_flags`` word of a recording."""

    CLAMPED = 1 << 0  # the torque clamp cut a joint
    RATE_LIMITED = 1 << 1  # the rate limit cut a joint
    JOINT_BAND = 1 << 2  # the joint-limit repulsion pushed
    LATE = 1 << 3  # this tick's period was late (over late_factor × nominal)
    FALLBACK = 1 << 4  # the layer sent the fallback (after a trip)
    # the rule that tripped (latched on its tick only)
    NON_FINITE = 1 << 8
    DEADLINE = 1 << 9
    LATE_TICKS = 1 << 10
    JOINT_LIMIT = 1 << 11
    JOINT_VELOCITY = 1 << 12
    WORKSPACE = 1 << 13
    TRACKING_ERROR = 1 << 14
    CONTROLLER = 1 << 15
    RECORDER = 1 << 16


RULES: dict[str, int] = {
    "non_finite": Flag.NON_FINITE,
    "deadline": Flag.DEADLINE,
    "late_ticks": Flag.LATE_TICKS,
    "joint_limit": Flag.JOINT_LIMIT,
    "joint_velocity": Flag.JOINT_VELOCITY,
    "workspace": Flag.WORKSPACE,
    "tracking_error": Flag.TRACKING_ERROR,
    "controller": Flag.CONTROLLER,
    "recorder": Flag.RECORDER,
}
_NAMES = {
    Flag.CLAMPED: "clamped",
    Flag.RATE_LIMITED: "rate_limited",
    Flag.JOINT_BAND: "joint_band",
    Flag.LATE: "late",
    Flag.FALLBACK: "fallback",
    **{bit: name for name, bit in RULES.items()},
}


def flag_names(flags: int) -> list[str]:
    """The names of the bits set in a ``safety_flags`` word."""
    return [name for bit, name in _NAMES.items() if flags & bit]


@dataclass(frozen=True)
class SafetySpec:
    """The limits of :class:`SafetyLayer`, and the ``safety:`` config section itself (same keys;
    units in brackets).

    ``None`` turns a rule off (``torque_rate_limit``, ``joint_velocity_limit``,
    ``tracking_error_limit``, ``deadline``); ``workspace_min``/``workspace_max`` of ``None`` take
    the planned path's bounding box grown by ``workspace_margin``.
    """

    torque_margin: float = 1.0  # clamp at torque_limits × margin
    torque_rate_limit: float | None = None  # [N m/s]; a Franka allows about 1000
    joint_band: float = 0.1  # [rad] repulsion zone inside each limit
    joint_band_stiffness: float = 20.0  # [N m/rad]
    joint_trip: float = 0.01  # [rad] trip this close to a limit
    joint_velocity_limit: float | None = 2.0  # [rad/s]
    velocity_cutoff_hz: float = 50.0  # low-pass of the velocity guard's backward difference
    workspace_min: list[float] | None = None  # [m] (3,)
    workspace_max: list[float] | None = None  # [m] (3,)
    workspace_margin: float = 0.1  # [m]
    tracking_error_limit: float | None = 0.05  # [m]
    deadline: float | None = 0.02  # [s]
    late_factor: float = 1.5
    late_ticks: int = 10
    fallback_seconds: float = 0.5  # [s]
    hold_stiffness: float = 50.0  # [N m/rad] the damped hold of a robot without gravity compensation
    hold_damping: float = 5.0  # [N m s/rad]

    def __post_init__(self) -> None:
        for name in ("torque_margin", "velocity_cutoff_hz", "late_factor"):
            finite_number(getattr(self, name), f"safety.{name}", error=ConfigError)
        for name in (
            "joint_band",
            "joint_band_stiffness",
            "joint_trip",
            "workspace_margin",
            "fallback_seconds",
            "hold_stiffness",
            "hold_damping",
        ):
            finite_number(getattr(self, name), f"safety.{name}", allow_zero=True, error=ConfigError)
        for name in ("torque_rate_limit", "joint_velocity_limit", "tracking_error_limit", "deadline"):
            if getattr(self, name) is not None:
                finite_number(getattr(self, name), f"safety.{name}", error=ConfigError)
        if self.torque_margin > 1.0:
            raise ConfigError(f"safety.torque_margin must be in (0, 1], got {self.torque_margin!r}")
        if self.late_factor <= 1.0:
            raise ConfigError(f"safety.late_factor must be above 1, got {self.late_factor!r}")
        if isinstance(self.late_ticks, bool) or not isinstance(self.late_ticks, int) or self.late_ticks < 1:
            raise ConfigError(f"safety.late_ticks must be a positive integer, got {self.late_ticks!r}")
        if (self.workspace_min is None) != (self.workspace_max is None):
            raise ConfigError("safety.workspace_min and workspace_max: give both or neither")
        if self.workspace_min is not None and self.workspace_max is not None:
            lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
                raise ConfigError("safety.workspace_min/max must be three finite numbers [m] each")
            if np.any(lo >= hi):
                raise ConfigError(f"safety.workspace_min {lo.tolist()} must be below workspace_max {hi.tolist()}")


class SafetyLayer:
    """The limits of a :class:`SafetySpec` applied to one arm.

    Args:
        spec: the limits.
        torque_limits: ``(n,) [N m]`` the robot's own limits (clamped at ``× torque_margin``).
        joint_limits: ``(n, 2) [rad]`` lower and upper limits (±inf: none).
        period: the robot's nominal tick [s].
        gravity_compensated: the robot holds gravity itself (its fallback is zero torque).
        workspace: ``(lo (3,), hi (3,)) [m]``, used where the spec gives no box.

    The per-tick work runs on Python floats: for seven joints that is several times faster than
    numpy's per-call overhead (4.4 µs a tick for the check and the command together, measured
    back to back; a tick of an online run measures more, the loop's wake-up included).
    """

    def __init__(
        self,
        spec: SafetySpec,
        *,
        torque_limits: np.ndarray,
        joint_limits: np.ndarray,
        period: float,
        gravity_compensated: bool,
        workspace: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.spec = spec
        self.n = len(torque_limits)
        self.period = finite_number(period, "period", error=ConfigError)
        self.gravity_compensated = bool(gravity_compensated)
        limits = np.asarray(joint_limits, dtype=np.float64)
        if limits.shape != (self.n, 2):
            raise ConfigError(f"joint_limits must be ({self.n}, 2) [rad], got {limits.shape}")
        self.tau_max = [float(v) * spec.torque_margin for v in torque_limits]
        self.lower, self.upper = limits[:, 0].tolist(), limits[:, 1].tolist()
        self._trip_lo = [v + spec.joint_trip for v in self.lower]
        self._trip_hi = [v - spec.joint_trip for v in self.upper]
        self._band_lo = [v + spec.joint_band for v in self.lower]
        self._band_hi = [v - spec.joint_band for v in self.upper]
        self.step_max = math.inf if spec.torque_rate_limit is None else spec.torque_rate_limit * self.period
        self.qd_max = math.inf if spec.joint_velocity_limit is None else spec.joint_velocity_limit
        self.error_max = math.inf if spec.tracking_error_limit is None else spec.tracking_error_limit
        self.deadline = math.inf if spec.deadline is None else spec.deadline
        if spec.workspace_min is not None and spec.workspace_max is not None:
            workspace = (np.asarray(spec.workspace_min, float), np.asarray(spec.workspace_max, float))
        self.box = None if workspace is None else (np.asarray(workspace[0], float), np.asarray(workspace[1], float))
        self._box = None if self.box is None else (self.box[0].tolist(), self.box[1].tolist())
        # the velocity guard's low-pass of the backward difference (one pole at velocity_cutoff_hz)
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * spec.velocity_cutoff_hz * self.period)
        self.late_limit = spec.late_factor * self.period
        self._out = np.zeros(self.n)
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start a run at the reading ``q (n,) [rad]`` with zero torque last sent."""
        self._started = q is not None
        self._q_prev = [0.0] * self.n if q is None else [float(v) for v in q]
        self._qd = [0.0] * self.n
        self._sent = [0.0] * self.n  # the last torque written (the rate limit's reference)
        self._hold_q = list(self._q_prev)
        self._hold_tau = [0.0] * self.n
        self._late_run = 0
        self.flags = 0
        self.trip: SafetyTrip | None = None
        self.fallback_ticks = 0
        self.late_count = 0  # late ticks of the run (counted, tripping only in a row)
        self._tick = -1  # the tick of the last check (a trip in command() is of that tick)

    @property
    def velocity(self) -> np.ndarray:
        """``(n,) [rad/s]`` the velocity guard's estimate."""
        return np.array(self._qd)

    # --- the reading ---------------------------------------------------------------------------
    def check(
        self, tick: int, q: np.ndarray, period: float, p: np.ndarray | None = None, p_d: np.ndarray | None = None
    ) -> bool:
        """Check the reading of ``tick``: joint positions ``q (n,) [rad]``, the reported ``period``
        [s], the tool position ``p (3,) [m]`` (the controller's, of the previous reading) and the
        desired one ``p_d (3,)``. Returns False once a rule has tripped (now or earlier): the loop
        then skips the controller and sends :meth:`fallback`."""
        self.flags = 0
        self._tick = tick
        ql = q.tolist()
        if self.trip is not None:
            if math.isfinite(sum(ql)):
                self._update_velocity(ql, period)
            return False
        rule = self._tripped_rule(ql, period, p, p_d)
        if rule is not None:
            self._latch_reading(rule, tick, ql, period, p, p_d)
            return False
        return True

    def _update_velocity(self, ql: list[float], period: float) -> None:
        if not self._started:
            self._q_prev[:] = ql
            self._started = True
        gain = self._alpha / (period if period > 0 else self.period)
        qd, prev, alpha = self._qd, self._q_prev, self._alpha
        for i, x in enumerate(ql):
            qd[i] += gain * (x - prev[i]) - alpha * qd[i]
        self._q_prev = ql

    def _tripped_rule(self, ql: list[float], period: float, p: np.ndarray | None, p_d: np.ndarray | None) -> str | None:
        if not (math.isfinite(period) and math.isfinite(sum(ql))):
            return "non_finite"
        if period > self.late_limit:
            self.flags |= Flag.LATE
            self.late_count += 1
            self._late_run += 1
        else:
            self._late_run = 0
        if period > self.deadline:
            return "deadline"
        if self._late_run >= self.spec.late_ticks:
            return "late_ticks"
        lo, hi = self._trip_lo, self._trip_hi
        for i, x in enumerate(ql):
            if x < lo[i] or x > hi[i]:
                return "joint_limit"
        self._update_velocity(ql, period)
        vmax = self.qd_max
        for v in self._qd:
            if v > vmax or v < -vmax:
                return "joint_velocity"
        if p is not None:
            pl = p.tolist()
            if not math.isfinite(sum(pl)):
                return "non_finite"
            box = self._box
            if box is not None:
                for i in range(3):
                    if pl[i] < box[0][i] or pl[i] > box[1][i]:
                        return "workspace"
            if p_d is not None and math.dist(pl, p_d.tolist()) > self.error_max:
                return "tracking_error"
        return None

    def _latch_reading(
        self, rule: str, tick: int, ql: list[float], period: float, p: np.ndarray | None, p_d: np.ndarray | None
    ) -> None:
        values: dict[str, object] = {"period": period}
        if rule == "joint_limit":
            bad = [i for i, x in enumerate(ql) if not self._trip_lo[i] <= x <= self._trip_hi[i]]
            values["joint"] = bad[0] + 1
            values["q"] = ql[bad[0]]
            values["limits"] = [self.lower[bad[0]], self.upper[bad[0]]]
        elif rule == "joint_velocity":
            j = max(range(self.n), key=lambda i: abs(self._qd[i]))
            values["joint"], values["qd"], values["limit"] = j + 1, self._qd[j], self.qd_max
        elif rule == "deadline":
            values["limit"] = self.deadline
        elif rule == "late_ticks":
            values["in_a_row"], values["late_over"] = self._late_run, self.late_limit
        elif rule == "workspace" and p is not None and self._box is not None:
            values["p"], values["box"] = p.tolist(), [self._box[0], self._box[1]]
        elif rule == "tracking_error" and p is not None and p_d is not None:
            values["error"], values["limit"] = math.dist(p.tolist(), p_d.tolist()), self.error_max
        values["q_all"] = ql
        self.latch(rule, tick, values)
        if math.isfinite(sum(ql)):
            if self._q_prev is not ql:  # tripped before the velocity guard saw this reading: it does now,
                self._update_velocity(ql, period)  # so the next difference spans one period, not two
            self._hold_q = list(ql)

    def latch(self, rule: str, tick: int, values: dict) -> None:
        """Latch a trip of ``rule`` at ``tick``: the layer's own rules, and the loop's
        (``"controller"`` when the controller failed, ``"recorder"`` when the recording cannot be
        written). The first trip of a run is kept."""
        if self.trip is not None:
            return
        self.flags |= RULES[rule]
        self._hold_q = list(self._q_prev)
        self._hold_tau = list(self._sent)  # the last torque sent: the hold's feedforward (gravity, mostly)
        shown = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in values.items() if not isinstance(v, list)}
        detail = ", ".join(f"{k} {v}" for k, v in shown.items())
        self.trip = SafetyTrip(
            f"safety rule {rule!r} tripped at tick {tick}" + (f" ({detail})" if detail else ""),
            rule=rule,
            tick=tick,
            values=values,
        )

    # --- the command ---------------------------------------------------------------------------
    def command(self, tau: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The torque to send for the controller's ``tau (n,) [N m]`` at the reading ``q``: the
        joint-band repulsion added, then clamped and rate-limited. A non-finite ``tau`` trips
        ``non_finite`` and gives the fallback. The returned array is reused by the next call."""
        tl = tau.tolist()
        if not math.isfinite(sum(tl)):
            self.latch("non_finite", self._tick, {"tau": tl})
            return self.fallback(q)
        self._repel(q.tolist(), tl)
        return self._limit(tl)

    def fallback(self, q: np.ndarray) -> np.ndarray:
        """The fallback torque at the reading ``q``: zero where the robot holds gravity, else a
        damped hold at the trip pose, ``τ_last + k (q_trip − q) − d q̇`` with ``τ_last`` the last
        torque sent before the trip (which held the arm against gravity there); clamped and
        rate-limited like any command."""
        self.flags |= Flag.FALLBACK
        self.fallback_ticks += 1
        if self.gravity_compensated:
            out = [0.0] * self.n
        else:
            k, d = self.spec.hold_stiffness, self.spec.hold_damping
            out = [
                f + k * (h - x) - d * v
                for f, h, x, v in zip(self._hold_tau, self._hold_q, q.tolist(), self._qd, strict=True)
            ]
            if not math.isfinite(sum(out)):  # a NaN reading: hold the torque that held the arm
                out = list(self._hold_tau)
        return self._limit(out)

    @property
    def fallback_done(self) -> bool:
        """The fallback has run for ``fallback_seconds``: time to stop."""
        return self.fallback_ticks * self.period >= self.spec.fallback_seconds

    def _repel(self, ql: list[float], out: list[float]) -> None:
        k = self.spec.joint_band_stiffness
        if k <= 0:
            return
        lo, hi = self._band_lo, self._band_hi
        for i, x in enumerate(ql):
            if x < lo[i]:
                out[i] += k * (lo[i] - x)
                self.flags |= Flag.JOINT_BAND
            elif x > hi[i]:
                out[i] -= k * (x - hi[i])
                self.flags |= Flag.JOINT_BAND

    def _limit(self, out: list[float]) -> np.ndarray:
        sent, tau_max, step = self._sent, self.tau_max, self.step_max
        for i, x in enumerate(out):
            m = tau_max[i]
            if x > m or x < -m:
                x = m if x > m else -m
                self.flags |= Flag.CLAMPED
            d = x - sent[i]
            if d > step or d < -step:
                x = sent[i] + (step if d > 0 else -step)
                self.flags |= Flag.RATE_LIMITED
            sent[i] = x
        self._out[:] = sent
        return self._out
