"""The task-space velocity observer (eqs. 31-32) with the estimated pose of section 5 (eqs. 112-117).

    x̂̇ = z + (lD + Λ2) x̃,        clamped element-wise to ±ẋM (section 4.5)          (31)
    ż  = ẍr + (lD Λ2) x̃                                                          (32)
    q̂̇ = J⁻¹(q) x̂̇,  q̂ = ∫ q̂̇,  x̂ = FK(q̂)                                        (112-113)
    x̃ = [xp − x̂p; δϕ(R, R̂)]                                                     (114-117)

The estimate is carried in joint space (q̂) because a pose cannot be integrated from x̂̇
directly (section 5). Initial state (Proposition 4.1, item 3): ``q̂(0) = q(0)`` so
``x̂(0) = x(0)``, and ``z(0) = 0`` so ``x̂̇(0) = 0``; :meth:`VelocityObserver.reset` re-arms that
initialisation, which happens on the next measurement.

For a redundant arm (n > 6) eq. (112) uses the damped pseudo-inverse ``J⁺``, which moves q̂ only
in the task directions; the null-space part of q̂ is pulled toward the measured q at the rate
``min(lD)`` (``q̂̇ += (I − J⁺J)(q − q̂) min(lD)``), so q̂ cannot drift along the self-motion of the
arm. For n = 6 that term is absent and the equations are the paper's.

Integration is forward Euler over the control period dt; ``dt·max(lD + Λ2) < 1`` keeps the
discrete error dynamics monotone (checked by :func:`torch_nnosc.control.specs.stability_products`).
The functions below are the pure steps the controllers' kernels use; the module holds the state
(``z``, ``q̂``, an initialised flag) and the gains in buffers, so they are in ``state_dict()``.
"""

from __future__ import annotations

import torch
from torch import nn

from torch_nnosc._checks import gain_tensor, positive_int
from torch_nnosc.control.specs import ObserverGains

__all__ = [
    "VelocityObserver",
    "observer_initialise",
    "observer_velocity_eq31",
    "joint_velocity_eq112",
    "observer_advance_eq32",
]


def observer_initialise(
    z: torch.Tensor, q_hat: torch.Tensor, initialized: torch.Tensor, q: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(z, q̂)`` with robots that were reset started at the measurement: ``q̂ = q``, ``z = 0``."""
    init = initialized[:, None]
    return torch.where(init, z, torch.zeros_like(z)), torch.where(init, q_hat, q)


def observer_velocity_eq31(
    z: torch.Tensor, x_tilde: torch.Tensor, l_D: torch.Tensor, lambda_2: torch.Tensor, xdot_max: torch.Tensor
) -> torch.Tensor:
    """Eq. (31) with the clamp of section 4.5: ``x̂̇ = sat(z + (lD + Λ2) x̃, ±ẋM) (B, 6)``."""
    return torch.maximum(torch.minimum(z + (l_D + lambda_2) * x_tilde, xdot_max), -xdot_max)


def joint_velocity_eq112(
    J: torch.Tensor,
    J_inv: torch.Tensor,
    xhat_dot: torch.Tensor,
    q: torch.Tensor,
    q_hat: torch.Tensor,
    null_rate: torch.Tensor | None,
) -> torch.Tensor:
    """Eq. (112): ``q̂̇ = J⁻¹ x̂̇ (B, n)``; for n > 6, ``J⁺ x̂̇ + (I − J⁺J)(q − q̂)·null_rate`` (module docstring)."""
    qhat_dot = (J_inv @ xhat_dot.unsqueeze(-1)).squeeze(-1)
    if null_rate is not None:
        dq = q - q_hat
        dq_null = dq - (J_inv @ (J @ dq.unsqueeze(-1))).squeeze(-1)
        qhat_dot = qhat_dot + null_rate[:, None] * dq_null
    return qhat_dot


def observer_advance_eq32(
    z: torch.Tensor,
    q_hat: torch.Tensor,
    xr_ddot: torch.Tensor,
    x_tilde: torch.Tensor,
    qhat_dot: torch.Tensor,
    l_D: torch.Tensor,
    lambda_2: torch.Tensor,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One forward-Euler step of eq. (32) and of ``q̂ = ∫ q̂̇``: ``(z', q̂')``."""
    return z + dt * (xr_ddot + l_D * lambda_2 * x_tilde), q_hat + dt * qhat_dot


class VelocityObserver(nn.Module):
    """State and gains of eqs. (31)-(32) and (112)-(117) for B robots.

    Args:
        n_dof: joints of the arm.
        gains: :class:`~torch_nnosc.control.specs.ObserverGains` (its ``l_D``, ``lambda_2``, ``xdot_max``
            are used here; every gain may be per robot).
        batch_size: B.
    """

    l_D: torch.Tensor  # (B, 6) buffers: the gains lD, Λ2, ẋM ...
    lambda_2: torch.Tensor
    xdot_max: torch.Tensor
    z: torch.Tensor  # (B, 6) ... and the state z, q̂ (B, n), the initialised flag (B,)
    q_hat: torch.Tensor
    initialized: torch.Tensor

    def __init__(
        self,
        n_dof: int,
        gains: ObserverGains,
        batch_size: int = 1,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        B = positive_int(batch_size, "batch_size")
        self.register_buffer("l_D", gain_tensor(gains.l_D, "l_D", B, 6, dtype=dtype, device=device))
        self.register_buffer("lambda_2", gain_tensor(gains.lambda_2, "lambda_2", B, 6, dtype=dtype, device=device))
        self.register_buffer("xdot_max", gain_tensor(gains.xdot_max, "xdot_max", B, 6, dtype=dtype, device=device))
        self.register_buffer("z", torch.zeros(B, 6, dtype=dtype, device=device))
        self.register_buffer("q_hat", torch.zeros(B, positive_int(n_dof, "n_dof"), dtype=dtype, device=device))
        self.register_buffer("initialized", torch.zeros(B, dtype=torch.bool, device=device))

    @property
    def rate(self) -> float:
        """``max(lD + Λ2)`` [1/s], the rate forward Euler must resolve."""
        return float((self.l_D + self.lambda_2).max())

    @torch.no_grad()
    def reset(self) -> None:
        """Forget the estimate; the next measurement initialises ``x̂ = x``, ``x̂̇ = 0``."""
        self.z.zero_()
        self.q_hat.zero_()
        self.initialized.zero_()
