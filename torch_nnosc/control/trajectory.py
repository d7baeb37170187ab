"""Desired task-space trajectories: the paper's circle, a figure-eight, a point-to-point move and a
point-to-point sweep through a box of the workspace.

Every trajectory starts at rest at its start pose: ``xd(0) = x_start``, ``ẋd(0) = ẍd(0) = 0``,
with a smooth speed ramp (a quintic smoothstep of the path speed over ``ramp`` seconds), so the
initial errors of Proposition 4.1 (item 3) are zero when the arm starts at rest at ``x_start``.
The tool orientation is constant (``R_start``, pointing down at the home pose). The start pose is
the home pose's tool pose moved by ``center_offset``; :func:`validate_trajectory` finds the joint
angles that reach it (and the whole path) before a run, or refuses the trajectory.

``sample(t)`` is vectorised: ``t (T,) [s]`` gives a :class:`TaskTarget` with leading dimension T.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torch_nnosc._checks import TensorLike, check_rotation, finite_number
from torch_nnosc.choices import Plane, TrajectoryShape, check_choice
from torch_nnosc.errors import ConfigError, TrajectoryError
from torch_nnosc.model.ik import IKFailure, newton_ik
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget

__all__ = [
    "Trajectory",
    "Circle",
    "FigureEight",
    "PointToPoint",
    "Sweep",
    "validate_trajectory",
    "make_trajectory",
    "ValidatedPath",
]

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}

_Derivatives = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # a value and its first two derivatives


def _smooth_phase(t: torch.Tensor, ramp: float) -> _Derivatives:
    """Path parameter s(t) with speed ṡ rising from 0 to 1 by a quintic smoothstep over ``ramp``.

    Returns ``(s, ṡ, s̈)``; ``s = t − ramp/2`` after the ramp.
    """
    if ramp <= 0:
        return t, torch.ones_like(t), torch.zeros_like(t)
    tau = (t / ramp).clamp(0.0, 1.0)
    in_ramp = t < ramp
    s = torch.where(in_ramp, ramp * (2.5 * tau**4 - 3 * tau**5 + tau**6), t - 0.5 * ramp)
    sd = torch.where(in_ramp, 10 * tau**3 - 15 * tau**4 + 6 * tau**5, torch.ones_like(t))
    sdd = torch.where(in_ramp, (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / ramp, torch.zeros_like(t))
    return s, sd, sdd


def _quintic(tau: torch.Tensor, duration: float) -> _Derivatives:
    """Rest-to-rest quintic ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` over ``duration`` [s] and its time derivatives."""
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    sd = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    sdd = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return s, sd, sdd


def _as_float64(x: TensorLike, name: str, size: int) -> torch.Tensor:
    """``x`` (a tensor, an array or nested numbers, ``size`` of them) as a flat float64 CPU tensor."""
    if torch.is_tensor(x):
        if x.is_complex() or x.dtype == torch.bool or x.device.type == "meta":
            raise ConfigError(f"{name} must be real numbers, got a {x.dtype} tensor on {x.device}")
        t = x.detach().to("cpu", torch.float64)
    else:
        try:
            t = torch.as_tensor(x, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise ConfigError(f"{name} must be {size} numbers, got {type(x).__name__}") from None
    if t.numel() != size:
        raise ConfigError(f"{name} must be {size} numbers, got shape {tuple(t.shape)}")
    return t.reshape(-1)


class Trajectory:
    """Base class: a path ``c(φ)`` relative to the start point, timed by a smooth ramp.

    Every trajectory raises :class:`~torch_nnosc.errors.ConfigError` when made with a start point
    that is not 3 finite numbers, a start ``R`` that is not a rotation (``RᵀR = I``, ``det R = +1``)
    or a size or period that is not a finite positive number (a ramp may be 0).
    """

    def __init__(self, start_p: TensorLike, start_R: TensorLike, period: float, ramp: float):
        self.period = finite_number(period, "trajectory period", error=ConfigError)
        self.ramp = finite_number(ramp, "trajectory ramp", allow_zero=True, error=ConfigError)
        self.start_p = _as_float64(start_p, "trajectory start pose: p", 3)
        if not bool(torch.isfinite(self.start_p).all()):
            raise ConfigError(f"trajectory start pose must be finite, got {self.start_p.tolist()}")
        R = _as_float64(start_R, "trajectory start pose: R", 9).reshape(3, 3)
        self.start_R = check_rotation(R, "trajectory start pose: R", error=ConfigError)
        self.plane: Plane = "xy"

    def _offset(self, phi: torch.Tensor) -> _Derivatives:
        """Offset from the start and its first two derivatives w.r.t. φ, each ``(T, 3)``."""
        raise NotImplementedError

    def _set_plane(self, plane: Plane) -> None:
        self.plane = check_choice(plane, Plane, "trajectory plane", ConfigError)

    def _planar(
        self,
        phi: torch.Tensor,
        u: torch.Tensor,
        du: torch.Tensor,
        ddu: torch.Tensor,
        v: torch.Tensor,
        dv: torch.Tensor,
        ddv: torch.Tensor,
    ) -> _Derivatives:
        """Place a planar curve (u(φ), v(φ)) and its φ-derivatives on the trajectory's plane."""
        i, j = _PLANES[self.plane]
        c, dc, ddc = (torch.zeros(len(phi), 3, dtype=phi.dtype) for _ in range(3))
        c[:, i], c[:, j] = u, v
        dc[:, i], dc[:, j] = du, dv
        ddc[:, i], ddc[:, j] = ddu, ddv
        return c, dc, ddc

    def _phase(self, t: torch.Tensor) -> _Derivatives:
        s, sd, sdd = _smooth_phase(t, self.ramp)
        w = 2 * math.pi / self.period
        return w * s, w * sd, w * sdd

    def sample(self, t: TensorLike) -> TaskTarget:
        """The desired point at times ``t (T,) [s]``: ``TaskTarget`` with leading dimension T."""
        t = torch.as_tensor(t, dtype=torch.float64).reshape(-1)
        phi, phid, phidd = self._phase(t)
        c, dc, ddc = self._offset(phi)
        return self._target(self.start_p + c, dc * phid[:, None], ddc * (phid**2)[:, None] + dc * phidd[:, None])

    def _target(self, p: torch.Tensor, v: torch.Tensor, a: torch.Tensor) -> TaskTarget:
        """Positions, velocities, accelerations ``(T, 3)`` at the constant start orientation."""
        zeros = torch.zeros_like(v)
        return TaskTarget(
            p, self.start_R.expand(len(p), 3, 3).clone(), torch.cat([v, zeros], -1), torch.cat([a, zeros], -1)
        )


class Circle(Trajectory):
    """The paper's circle: radius ``radius`` [m], one revolution per ``period`` [s], in a plane of
    the base frame (``"xy"``: horizontal), passing through the start point, centre at
    ``start − radius·u1``."""

    def __init__(
        self,
        start_p: TensorLike,
        start_R: TensorLike,
        radius: float = 0.075,
        period: float = 2.0,
        plane: Plane = "xy",
        ramp: float = 1.0,
    ):
        super().__init__(start_p, start_R, period, ramp)
        self.radius = finite_number(radius, "circle radius", error=ConfigError)
        self._set_plane(plane)

    def _offset(self, phi: torch.Tensor) -> _Derivatives:
        r, c, s = self.radius, torch.cos(phi), torch.sin(phi)
        return self._planar(phi, r * (c - 1), -r * s, -r * c, r * s, r * c, -r * s)


class FigureEight(Trajectory):
    """Gerono lemniscate through the start point: ``size·(sin φ, sin φ cos φ)`` in the plane."""

    def __init__(
        self,
        start_p: TensorLike,
        start_R: TensorLike,
        size: float = 0.075,
        period: float = 4.0,
        plane: Plane = "xy",
        ramp: float = 1.0,
    ):
        super().__init__(start_p, start_R, period, ramp)
        self.size = finite_number(size, "figure-eight size", error=ConfigError)
        self._set_plane(plane)

    def _offset(self, phi: torch.Tensor) -> _Derivatives:
        A, s, s2 = self.size, torch.sin(phi), torch.sin(2 * phi)
        return self._planar(phi, A * s, A * torch.cos(phi), -A * s, 0.5 * A * s2, A * torch.cos(2 * phi), -2 * A * s2)


class PointToPoint(Trajectory):
    """Rest-to-rest move by ``displacement (3,) [m]`` over ``duration`` [s] (quintic), then hold."""

    def __init__(
        self,
        start_p: TensorLike,
        start_R: TensorLike,
        displacement: TensorLike = (0.1, 0.0, 0.0),
        duration: float = 2.0,
    ):
        super().__init__(start_p, start_R, period=duration, ramp=0.0)
        self.displacement = _as_float64(displacement, "point-to-point displacement", 3)
        if not bool(torch.isfinite(self.displacement).all()):
            raise ConfigError(f"point-to-point displacement must be finite, got {self.displacement.tolist()}")

    def sample(self, t: TensorLike) -> TaskTarget:
        t = torch.as_tensor(t, dtype=torch.float64).reshape(-1)
        tau = (t / self.period).clamp(0.0, 1.0)
        moving = ((t > 0) & (t < self.period)).to(t.dtype)
        s, sd, sdd = _quintic(tau, self.period)
        d = self.displacement
        return self._target(self.start_p + s[:, None] * d, (moving * sd)[:, None] * d, (moving * sdd)[:, None] * d)


class Sweep(Trajectory):
    """Point-to-point sweep: rest-to-rest quintic moves along the eight corners of a cube of edge
    ``2 · size`` [m] (the circle's diameter; one corner is the start point, the cube extends to −x,
    +y and −z of it), one edge per ``period / 2`` [s], back to the start after ``4 · period``.

    It moves along the three axes, both ways, and stops at every corner, so the arm is seen at
    rest (gravity alone) and moving, at poses a planar path never reaches: a path for
    identification runs (:mod:`torch_nnosc.workflow.identify`)."""

    # a Gray-code walk: each move changes one coordinate (unit cube, z downwards from the start)
    CORNERS = ((0, 0, 0), (-1, 0, 0), (-1, 1, 0), (0, 1, 0), (0, 1, -1), (-1, 1, -1), (-1, 0, -1), (0, 0, -1))

    def __init__(self, start_p: TensorLike, start_R: TensorLike, size: float = 0.075, period: float = 2.0):
        super().__init__(start_p, start_R, period=4 * period, ramp=0.0)
        self.size = finite_number(size, "sweep size", error=ConfigError)
        self.segment = finite_number(period, "sweep period", error=ConfigError) / 2
        self._corners = torch.tensor(self.CORNERS, dtype=torch.float64) * (2 * self.size)

    def sample(self, t: TensorLike) -> TaskTarget:
        t = torch.as_tensor(t, dtype=torch.float64).reshape(-1)
        n = len(self.CORNERS)
        k = torch.floor(t.clamp(min=0.0) / self.segment)
        tau = t.clamp(min=0.0) / self.segment - k
        i = k.long() % n
        a, b = self._corners[i], self._corners[(i + 1) % n]
        s, sd, sdd = _quintic(tau, self.segment)
        d = b - a
        return self._target(self.start_p + a + s[:, None] * d, sd[:, None] * d, sdd[:, None] * d)


def make_trajectory(
    shape: TrajectoryShape,
    start_p: TensorLike,
    start_R: TensorLike,
    *,
    size: float = 0.075,
    period: float = 2.0,
    plane: Plane = "xy",
    ramp: float = 1.0,
    displacement: TensorLike = (0.1, 0.0, 0.0),
) -> Trajectory:
    """Build a trajectory by name: ``"circle"``, ``"figure_eight"``, ``"point_to_point"`` or ``"sweep"``."""
    check_choice(shape, TrajectoryShape, "trajectory shape", ConfigError)
    if shape == "circle":
        return Circle(start_p, start_R, radius=size, period=period, plane=plane, ramp=ramp)
    if shape == "figure_eight":
        return FigureEight(start_p, start_R, size=size, period=period, plane=plane, ramp=ramp)
    if shape == "sweep":
        return Sweep(start_p, start_R, size=size, period=period)
    return PointToPoint(start_p, start_R, displacement=displacement, duration=period)


class ValidatedPath(NamedTuple):
    t: torch.Tensor  # (T,) [s]
    q: torch.Tensor  # (T, n) [rad], inverse kinematics along the path
    min_singular_value: float  # smallest σ_min(J) met along the path
    max_joint_margin_used: float  # closest approach to a joint limit [rad]


def validate_trajectory(
    trajectory: Trajectory,
    kinematics: Kinematics,
    seconds: float,
    q_seed: TensorLike,
    *,
    check_dt: float = 0.01,
    joint_margin: float = 0.02,
    min_singular_value: float = 0.02,
    tolerance: float = 1e-6,
    newton_iters: int = 20,
) -> ValidatedPath:
    """Solve inverse kinematics along the trajectory before a run, or refuse it.

    Starting from ``q_seed (n,)`` (the home pose), each sample (every ``check_dt`` s) is solved by
    :func:`~torch_nnosc.model.ik.newton_ik` from the previous solution, so the arm's branch (elbow up)
    is kept. Raises :class:`TrajectoryError` naming the time and the desired position when a
    sample cannot be reached (outside the workspace), a joint comes within ``joint_margin`` of its
    limit, or ``σ_min(J) < min_singular_value`` (near a singularity).
    """
    seconds = finite_number(seconds, "trajectory horizon", error=ConfigError)
    check_dt = finite_number(check_dt, "trajectory.check_dt", error=ConfigError)
    n_samples = int(math.floor(seconds / check_dt + 1e-9)) + 1
    if n_samples > 1_000_000:
        raise ConfigError(
            f"trajectory.check_dt {check_dt:g} s: {n_samples} samples over {seconds:g} s to check is too many "
            "(at most 1000000)"
        )
    t = torch.arange(n_samples, dtype=torch.float64) * check_dt
    target = trajectory.sample(t)
    lo, hi = kinematics.q_lower.cpu(), kinematics.q_upper.cpu()
    worst = {"smin": math.inf, "margin": math.inf}

    def where(k: int) -> str:
        p = target.p[k].tolist()
        return f"t = {t[k].item():.3f} s, desired position [{p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}] m"

    def check(k: int, q: torch.Tensor) -> None:
        smin = float(torch.linalg.svdvals(kinematics.fk_jacobian_tensor(q)[2])[0, -1])
        if smin < min_singular_value:
            raise TrajectoryError(
                f"trajectory comes near a singularity at {where(k)}: smallest singular "
                f"value of J {smin:.3g} < {min_singular_value:g}"
            )
        qc = q[0].cpu()
        gap = torch.minimum(qc - lo, hi - qc)
        if float(gap.min()) < joint_margin:
            j = int(torch.argmin(gap))
            raise TrajectoryError(
                f"trajectory exceeds the limits of joint {j + 1} at {where(k)} "
                f"(q{j + 1} = {float(qc[j]):.3f} rad, limits "
                f"[{float(lo[j]):.3f}, {float(hi[j]):.3f}], margin {joint_margin} rad)"
            )
        worst["smin"] = min(worst["smin"], smin)
        worst["margin"] = min(worst["margin"], float(gap.min()))

    try:
        qs = newton_ik(kinematics, target, q_seed, tolerance=tolerance, iterations=newton_iters, on_solution=check)
    except IKFailure as exc:
        if exc.reason == "singular":
            raise TrajectoryError(f"trajectory passes through a singularity at {where(exc.index)}") from None
        raise TrajectoryError(
            f"trajectory leaves the workspace at {where(exc.index)} "
            f"(pose error {exc.residual:.2e} after {newton_iters} Newton steps)"
        ) from None
    return ValidatedPath(t, qs, worst["smin"], worst["margin"])
