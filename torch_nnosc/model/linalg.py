"""Inverting the task Jacobian without SVD, for square and redundant arms, never silently.

One Cholesky factorisation per control step of ``A = J Jᵀ + λ² I (B, 6, 6)`` gives both the
inverse the paper writes as ``J⁻¹`` (eq. 112 and the task-space model terms) and a cheap
singularity measure:

* ``J⁺ = Jᵀ A⁻¹``: the exact inverse of a square J for ``λ = 0``, and for a redundant arm
  (n > 6) the damped pseudo-inverse (damped least squares with a constant ``λ``, Nakamura &
  Hanafusa 1986; Wampler 1986);
* ``σ̲² = max(1 / ‖A⁻¹‖_F − λ², 0)``, a lower bound of ``σ_min(J)²`` (``σ̲ ≤ σ_min`` for every
  ``λ``), so a threshold on it refuses early, never late. How early depends on the damping: without
  damping (``λ = 0``) it is at most √6 too small (``σ_min / 6^¼ ≤ σ̲``); with damping only
  ``σ̲² ≥ σ_min² / √6 − (1 − 1/√6) λ²`` holds, which is looser near ``σ_min ≈ λ`` (measured
  ``σ̲ / σ_min = 0.38`` on the Panda at ``σ_min = 1.5 λ``).

The kernels have no data-dependent branch, so they export and compile; callers decide what to do
with ``σ̲`` (:func:`raise_if_singular`).
"""

from __future__ import annotations

import torch

from torch_nnosc.errors import SingularityError

__all__ = ["jacobian_inverse_tensor", "spd_inverse", "raise_if_singular", "solve", "transpose_solve"]


def spd_inverse(A: torch.Tensor) -> torch.Tensor:
    """``A⁻¹`` of a batch of symmetric positive definite ``A (B, m, m)`` by Cholesky (no pivoting
    needed). A non-positive-definite ``A`` gives NaN, never an exception (the callers flag it)."""
    L, info = torch.linalg.cholesky_ex(A)
    ok = (info == 0)[:, None, None]
    # a failed factor may hold a zero pivot, on which cholesky_inverse itself raises: invert I there
    L = torch.where(ok, L, torch.eye(A.shape[-1], dtype=A.dtype, device=A.device))
    inv = torch.cholesky_inverse(L)
    return torch.where(ok, inv, torch.full_like(inv, float("nan")))


def jacobian_inverse_tensor(J: torch.Tensor, damping: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J⁺ (B, n, 6), σ̲ (B,))`` for a task Jacobian ``J (B, 6, n)``, n ≥ 6 (module docstring).

    ``damping`` is ``λ`` [units of J]; use 0 for a square arm (the exact ``J⁻¹``).
    """
    A = J @ J.transpose(-1, -2)
    if damping > 0.0:
        A = A + damping * damping * torch.eye(A.shape[-1], dtype=J.dtype, device=J.device)
    A_inv = spd_inverse(A)
    lower = 1.0 / torch.linalg.matrix_norm(A_inv) - damping * damping
    sigma = torch.sqrt(torch.where(torch.isfinite(lower), lower.clamp_min(0.0), torch.zeros_like(lower)))
    return J.transpose(-1, -2) @ A_inv, sigma


def raise_if_singular(sigma: torch.Tensor, min_singular_value: float, what: str = "Jacobian") -> None:
    """Raise :class:`SingularityError` naming the batch rows whose ``σ̲ < ε``."""
    near = sigma < min_singular_value
    if bool(near.any()):
        rows = torch.nonzero(near).flatten().tolist()
        raise SingularityError(
            f"{what} near a singularity in batch rows {rows[:8]}: smallest singular value (lower bound) "
            f"{float(sigma.min()):.3g} < {min_singular_value:g}"
        )


def _apply(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (M @ v.unsqueeze(-1)).squeeze(-1) if v.ndim == 2 else M @ v


def solve(
    J: torch.Tensor, v: torch.Tensor, min_singular_value: float = 1e-3, *, check: bool = True, damping: float = 0.0
) -> torch.Tensor:
    """``J⁻¹ v`` (``J⁺ v`` for a redundant arm) for ``v (B, 6)`` or ``(B, 6, k)``; raises
    :class:`SingularityError` when ``check`` and ``σ̲ < min_singular_value``."""
    J_inv, sigma = jacobian_inverse_tensor(J, damping)
    if check:
        raise_if_singular(sigma, min_singular_value)
    return _apply(J_inv, v)


def transpose_solve(
    J: torch.Tensor, v: torch.Tensor, min_singular_value: float = 1e-3, *, check: bool = True, damping: float = 0.0
) -> torch.Tensor:
    """``J⁻ᵀ v`` (``J⁺ᵀ v``) for ``v (B, n)`` or ``(B, n, k)``: a joint torque mapped to a task force."""
    J_inv, sigma = jacobian_inverse_tensor(J, damping)
    if check:
        raise_if_singular(sigma, min_singular_value)
    return _apply(J_inv.transpose(-1, -2), v)
