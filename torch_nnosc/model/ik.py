"""Inverse kinematics along a path: Newton steps on the pose error (eq. 117), warm-started from the
previous sample so the arm keeps its branch (elbow up), for square and redundant arms.

Used before a run to check that a desired trajectory can be followed (:mod:`torch_nnosc.control.trajectory`)
and to find the joint configuration a trajectory starts from.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from torch_nnosc._checks import TensorLike
from torch_nnosc.model.kinematics import Kinematics, pose_error_tensor
from torch_nnosc.model.linalg import jacobian_inverse_tensor
from torch_nnosc.model.targets import TaskTarget

__all__ = ["newton_ik", "IKFailure"]


class IKFailure(Exception):
    """Raised by :func:`newton_ik` with the index of the sample that did not converge and why."""

    def __init__(self, index: int, reason: str, residual: float):
        super().__init__(reason)
        self.index, self.reason, self.residual = index, reason, residual


def newton_ik(
    kinematics: Kinematics,
    targets: TaskTarget,
    q_seed: TensorLike,
    *,
    tolerance: float = 1e-6,
    iterations: int = 20,
    damping: float = 1e-6,
    on_solution: Callable[[int, torch.Tensor], None] | None = None,
) -> torch.Tensor:
    """Joint angles ``(T, n) [rad]`` reaching each of ``T`` target poses ``(p (T, 3), R (T, 3, 3))``.

    Each sample starts from the previous solution (the first from ``q_seed (n,)``) and takes up to
    ``iterations`` steps ``q += J⁺(q) e`` with ``e`` the pose error of eq. (117), until
    ``max |e| < tolerance``. ``on_solution(k, q)`` may inspect (and reject by raising) each
    solution. Raises :class:`IKFailure` for a sample that does not converge or meets a singular J.
    """
    dt_, dev = kinematics.dtype, kinematics.device
    q = torch.as_tensor(q_seed, dtype=dt_, device=dev).reshape(1, -1).clone()
    out = torch.empty(targets.p.shape[0], q.shape[1], dtype=dt_)
    for k in range(targets.p.shape[0]):
        pd, Rd = targets.p[k : k + 1].to(dt_), targets.R[k : k + 1].to(dt_)
        err = torch.full((1, 6), float("inf"), dtype=dt_)
        for _ in range(iterations):
            p, R, J = kinematics.fk_jacobian_tensor(q)
            err = pose_error_tensor(pd, Rd, p, R)
            if float(err.abs().max()) < tolerance:
                break
            J_inv, sigma = jacobian_inverse_tensor(J, damping if J.shape[-1] > 6 else 0.0)
            if not float(sigma) > 1e-6:
                raise IKFailure(k, "singular", float(err.abs().max()))
            q = q + (J_inv @ err.unsqueeze(-1)).squeeze(-1)
        residual = float(err.abs().max())
        if not residual < tolerance:
            raise IKFailure(k, "no convergence", residual)
        if on_solution is not None:
            on_solution(k, q)
        out[k] = q[0].cpu()
    return out
