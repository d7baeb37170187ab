"""Filtered backward-difference joint velocity (the comparison controllers' velocity, section 6).

    q̇_bd[k] = (q[k] − q[k−1]) / dt                                   backward difference
    y[k]    = y[k−1] + α (u[k] − y[k−1]),   α = 1 − exp(−2π f_c dt)     per low-pass section

``order`` identical first-order sections are cascaded (order 2 is a critically damped
second-order low-pass with −3 dB at about 0.64 f_c). ``α`` is the exact zero-order-hold
discretisation of ``1 / (1 + s / (2π f_c))``; the cut-off may differ per robot. With the PUMA's
encoders one count per 1 ms is a velocity step of ~0.1 rad/s on joint 1, so the filter's
cut-off trades lag against that noise.

The first sample after :meth:`BackwardDifferenceFilter.reset` initialises the previous reading, so
the estimate starts at zero (the arm starts at rest). :func:`filter_step` is the pure step that
the controllers' kernels use; the module holds the state in buffers.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from torch_nnosc._checks import finite_number, gain_tensor, positive_int
from torch_nnosc.choices import FilterOrder, check_choice
from torch_nnosc.control.specs import GainValue
from torch_nnosc.errors import ConfigError

__all__ = ["BackwardDifferenceFilter", "filter_step", "filter_alpha"]


def filter_alpha(cutoff_hz: torch.Tensor, dt: float) -> torch.Tensor:
    """``α = 1 − exp(−2π f_c dt)`` per robot, ``(B, 1)`` for a cut-off ``(B, 1) [Hz]``."""
    return torch.tensor(
        [[1.0 - math.exp(-2.0 * math.pi * float(f) * dt)] for f in cutoff_hz.flatten()], dtype=torch.float64
    )


def filter_step(
    q: torch.Tensor,
    q_prev: torch.Tensor,
    stages: torch.Tensor,
    initialized: torch.Tensor,
    alpha: torch.Tensor,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One reading ``q (B, n)`` through the filter: ``(q̇ (B, n), q_prev', stages', initialized')``.

    ``stages (order, B, n)`` holds each section's output, ``alpha (B, 1)``.
    """
    prev = torch.where(initialized[:, None], q_prev, q)
    u = (q - prev) / dt
    new = []
    for i in range(stages.shape[0]):
        u = stages[i] + alpha * (u - stages[i])
        new.append(u)
    return u, q.clone(), torch.stack(new), torch.ones_like(initialized)  # a copy: the caller may reuse q


class BackwardDifferenceFilter(nn.Module):
    """Backward difference of ``q (B, n) [rad]`` followed by a low-pass filter; outputs ``[rad/s]``."""

    alpha: torch.Tensor  # (B, 1) buffers: the smoothing factor ...
    q_prev: torch.Tensor  # (B, n) ... and the state: the last reading, each section's output, a flag
    stages: torch.Tensor  # (order, B, n)
    initialized: torch.Tensor  # (B,)

    def __init__(
        self,
        n: int,
        dt: float,
        cutoff_hz: GainValue,
        order: FilterOrder = 2,
        batch_size: int = 1,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        self.dt = finite_number(dt, "dt")
        check_choice(order, FilterOrder, "filter order", ConfigError)
        batch_size = positive_int(batch_size, "batch_size")
        cutoff = gain_tensor(cutoff_hz, "filter cutoff_hz", batch_size, dtype=torch.float64)
        if bool((cutoff >= 0.5 / self.dt).any()):
            raise ConfigError(
                f"filter cutoff_hz must be in (0, {0.5 / self.dt:g}) Hz (Nyquist), got {cutoff.flatten()[:6].tolist()}"
            )
        self.order = int(order)
        self.register_buffer("alpha", filter_alpha(cutoff, self.dt).to(dtype=dtype, device=device))
        self.register_buffer("q_prev", torch.zeros(batch_size, n, dtype=dtype, device=device))
        self.register_buffer("stages", torch.zeros(order, batch_size, n, dtype=dtype, device=device))
        self.register_buffer("initialized", torch.zeros(batch_size, dtype=torch.bool, device=device))

    @torch.no_grad()
    def reset(self) -> None:
        self.q_prev.zero_()
        self.stages.zero_()
        self.initialized.zero_()

    @torch.no_grad()
    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """Feed one reading ``q (B, n)``; return the filtered velocity ``(B, n)``."""
        qd, q_prev, stages, init = filter_step(q, self.q_prev, self.stages, self.initialized, self.alpha, self.dt)
        self.q_prev.copy_(q_prev)
        self.stages.copy_(stages)
        self.initialized.copy_(init)
        return qd
