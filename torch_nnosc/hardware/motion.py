"""The motion of an online run, planned before the loop starts: hold, move, track, stop.

A run never jumps. It holds the measured pose, moves to the trajectory's start on a rest-to-rest
quintic (position on a line, orientation about one axis), tracks the trajectory, then ramps the
velocity down to a hold. :func:`stop_segment` plans the same ramp-down from any tick (Ctrl-C).
Every target is sampled here into contiguous float64 arrays, so the loop only copies rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from torch_nnosc.control.trajectory import Trajectory
from torch_nnosc.errors import TrajectoryError

__all__ = ["Phase", "MotionPlan", "plan_motion", "stop_segment"]


class Phase:
    """The ``phase`` of a recorded tick."""

    HOLD, MOVE, TRACK, STOP, FALLBACK = 0, 1, 2, 3, 4
    NAMES = ("hold", "move", "track", "stop", "fallback")


@dataclass
class MotionPlan:
    """Targets of every tick: ``p (N, 3) [m]``, ``R (N, 3, 3)``, ``xd_dot (N, 6)``, ``xd_ddot (N, 6)``
    (rows [linear; angular]) and ``phase (N,)``; tracking runs over ticks ``[track_start, track_end)``."""

    p: np.ndarray
    R: np.ndarray
    xd_dot: np.ndarray
    xd_ddot: np.ndarray
    phase: np.ndarray
    track_start: int
    track_end: int
    stop_seconds: float = 1.0  # the ramp-down, also of a Ctrl-C [s]
    hold_seconds: float = 0.5  # the hold after it [s]

    def __len__(self) -> int:
        return len(self.p)


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _exp_along(w: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)``: the rotations of ``scale[k] · w`` for a fixed rotation vector ``w (3,)``
    (Rodrigues, vectorised: the ramp-down of a Ctrl-C is planned between two ticks)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.broadcast_to(np.eye(3), (len(scale), 3, 3)).copy()
    K = _skew(w / theta)
    angle = scale * theta
    return np.eye(3) + np.sin(angle)[:, None, None] * K + (1.0 - np.cos(angle))[:, None, None] * (K @ K)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,) [rad]`` of ``R`` (angle in [0, π])."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    theta = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-9:
        return v / 2.0
    if math.pi - theta < 1e-6:  # near π the antisymmetric part vanishes: the axis from (R + I) / 2
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        return theta * axis / np.linalg.norm(axis)
    return theta * v / (2.0 * math.sin(theta))


def _quintic(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s, ds/dτ, d²s/dτ²`` of the rest-to-rest quintic ``10τ³ − 15τ⁴ + 6τ⁵``."""
    return (
        10 * tau**3 - 15 * tau**4 + 6 * tau**5,
        30 * tau**2 - 60 * tau**3 + 30 * tau**4,
        60 * tau - 180 * tau**2 + 120 * tau**3,
    )


def _move(p0, R0, p1, R1, duration: float, n: int, dt: float):
    tau = np.arange(n) * dt / duration
    s, sd, sdd = _quintic(np.clip(tau, 0.0, 1.0))
    sd, sdd = sd / duration, sdd / duration**2
    d = p1 - p0
    w = R0 @ _log(R0.T @ R1)  # the rotation from R0 to R1, in the base frame
    p = p0 + s[:, None] * d
    R = _exp_along(w, s) @ R0
    v = np.concatenate([sd[:, None] * d, sd[:, None] * w], axis=1)
    a = np.concatenate([sdd[:, None] * d, sdd[:, None] * w], axis=1)
    return p, R, v, a


def plan_motion(
    start: tuple[np.ndarray, np.ndarray],
    trajectory: Trajectory,
    *,
    seconds: float,
    rate_hz: float,
    hold_seconds: float = 0.5,
    move_speed: float = 0.05,
    move_angular_speed: float = 0.25,
    min_move_seconds: float = 1.0,
    stop_seconds: float = 1.0,
) -> MotionPlan:
    """Plan a run from the measured tool pose ``start = (p (3,) [m], R (3, 3))``.

    Holds ``hold_seconds``, moves to the trajectory's start (at most ``move_speed`` [m/s] and
    ``move_angular_speed`` [rad/s] on average, at least ``min_move_seconds``), tracks
    ``trajectory`` for ``seconds`` and ramps down over ``stop_seconds``, then holds
    ``hold_seconds``.
    """
    dt = 1.0 / rate_hz
    p0, R0 = (np.asarray(x, dtype=np.float64) for x in start)
    p1, R1 = trajectory.start_p.numpy(), trajectory.start_R.numpy()
    dist, angle = float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(_log(R0.T @ R1)))
    move_s = max(min_move_seconds, dist / move_speed, angle / move_angular_speed)
    n_hold, n_move, n_track = (int(round(x * rate_hz)) for x in (hold_seconds, move_s, seconds))
    hold = (
        np.repeat(p0[None], n_hold, 0),
        np.repeat(R0[None], n_hold, 0),
        np.zeros((n_hold, 6)),
        np.zeros((n_hold, 6)),
    )
    move = _move(p0, R0, p1, R1, move_s, n_move + 1, dt)
    move = tuple(x[:n_move] for x in move)
    target = trajectory.sample(torch.arange(n_track + 1, dtype=torch.float64) * dt)
    track = tuple(x.numpy() for x in target)
    if n_track and (np.abs(track[2][0]).max() > 1e-9 or np.abs(track[3][0]).max() > 1e-6):
        raise TrajectoryError(
            "the trajectory does not start at rest (ẋd(0) or ẍd(0) is not 0): the move to its start "
            "would end in a jump of velocity; give it a speed ramp (trajectory.ramp > 0)"
        )
    parts = [hold, move, tuple(x[:n_track] for x in track)]
    phases = [Phase.HOLD] * n_hold + [Phase.MOVE] * n_move + [Phase.TRACK] * n_track
    body = [np.concatenate([part[i] for part in parts]) for i in range(4)]
    # the ramp-down starts from the last row planned (its first row is one tick after that one)
    last = (body[0][-1], body[1][-1], body[2][-1], body[3][-1]) if len(body[0]) else (p0, R0, np.zeros(6), np.zeros(6))
    stop = stop_segment(last, rate_hz, stop_seconds, hold_seconds)
    full = [np.ascontiguousarray(np.concatenate([body[i], stop[i]])) for i in range(4)]
    phase = np.array(phases + [Phase.STOP] * len(stop[0]), dtype=np.uint8)
    return MotionPlan(
        p=full[0],
        R=full[1],
        xd_dot=full[2],
        xd_ddot=full[3],
        phase=phase,
        track_start=n_hold + n_move,
        track_end=n_hold + n_move + n_track,
        stop_seconds=stop_seconds,
        hold_seconds=hold_seconds,
    )


def stop_segment(
    row: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    rate_hz: float,
    stop_seconds: float = 1.0,
    hold_seconds: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ramp down from the target ``row = (p (3,), R (3, 3), ẋd (6,), ẍd (6,))`` (the last one sent:
    the segment's first row is one tick after it): the velocity falls as ``1 − 3s² + 2s³``
    (s = t / stop_seconds, zero acceleration at both ends), then the pose is held.

    Returns the four arrays of the segment, each with leading dimension ``(stop + hold) · rate``.
    """
    p_c, R_c, v_c = (np.asarray(x, dtype=np.float64) for x in row[:3])
    T = max(stop_seconds, 1.0 / rate_hz)
    n = int(round((T + hold_seconds) * rate_hz))
    s = np.clip(np.arange(1, n + 1) / rate_hz / T, 0.0, 1.0)
    dist = T * (s - s**3 + 0.5 * s**4)  # ∫ (1 − 3s² + 2s³) dt
    speed = 1 - 3 * s**2 + 2 * s**3
    accel = (-6 * s + 6 * s**2) / T
    lin, ang = v_c[:3], v_c[3:]
    p = p_c + dist[:, None] * lin
    R = _exp_along(ang, dist) @ R_c
    v = np.concatenate([speed[:, None] * lin, speed[:, None] * ang], axis=1)
    a = np.concatenate([accel[:, None] * lin, accel[:, None] * ang], axis=1)
    return p, R, v, a
