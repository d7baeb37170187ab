"""The Lyapunov weight-update laws (eqs. 71-78 and 124-131) and their integration.

Every law is the gradient of ``sᵀ Û(z) y`` (``y = F*`` for M̂, ``y = ẋr`` for B̂) or ``sᵀ û`` (ĝ, τ̂)
with respect to the weights, scaled by the gains, minus a leakage term:

    Ẇ_kij = F_kij ( σ_k s_i y_j − λ W_kij )                                      (71, 73)
    V̇_lk  = G_lk ( z_l σ'_k Σ_ij W_kij s_i y_j − λ V_lk )                        (72, 74)
    ẇ_ki  = F_ki ( σ_k s_i − λ w_ki ),  v̇_lk = G_lk ( z_l σ'_k Σ_i w_ki s_i − λ v_lk )   (75-78)

with ``s = r1 + r2`` and ``λ = κ`` for the observer controller (71-78), and ``s = r`` with the
e-modification ``λ = κ ‖r‖`` for the filtered-velocity controller (124-131).

The laws are pure functions returning ``(Ẇ, V̇)``; :func:`euler_step` is the pure forward-Euler
step ``W ← W + dt Ẇ`` with the norm bounds of eq. (61) — the paper's rule (``"stop"``: no update
while ``‖Ŵ‖ > W_M``, likewise V̂) or a projection onto the ball ``‖Ŵ‖ ≤ W_M`` (``"projection"``) —
and :func:`integrate_weights_` applies it in place to a network. Every gain may differ per robot.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from torch import nn

from torch_nnosc.choices import BoundMode, check_choice
from torch_nnosc.control.networks import NetOutput, ThreeLayerNetwork
from torch_nnosc.control.specs import NetworkGains, resolve_network_gains
from torch_nnosc.errors import ConfigError

__all__ = [
    "AdaptationGains",
    "three_layer_law",
    "inertia_law_eq71_72",
    "coriolis_law_eq73_74",
    "gravity_law_eq75_76",
    "friction_law_eq77_78",
    "observer_laws_eq71_78",
    "filtered_laws_eq124_131",
    "e_modification_leak",
    "euler_step",
    "integrate_weights_",
]


class AdaptationGains(nn.Module):
    """One network's gains and bounds as per-robot buffers: ``F (B, 1, N3[, N4])`` (the row and
    column scalings of :class:`~torch_nnosc.control.specs.NetworkGains` applied), ``G (B, 1, 1)``, ``kappa``,
    ``W_bound``, ``V_bound`` ``(B,)``."""

    F: torch.Tensor  # buffers, from resolve_network_gains
    G: torch.Tensor
    kappa: torch.Tensor
    W_bound: torch.Tensor
    V_bound: torch.Tensor

    def __init__(self, net: ThreeLayerNetwork, gains: NetworkGains, name: str = "network"):
        super().__init__()
        resolved = resolve_network_gains(gains, name, net.batch_size, net.out_shape, net.W.dtype, net.W.device)
        for key, value in resolved.items():
            self.register_buffer(key, value)


def _per_robot(leak: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``λ (B,)`` shaped to broadcast against ``X (B, ...)``."""
    return leak.reshape(-1, *([1] * (X.ndim - 1)))


def three_layer_law(
    out: NetOutput,
    W: torch.Tensor,
    V: torch.Tensor,
    E: torch.Tensor,
    F: torch.Tensor,
    G: torch.Tensor,
    leak: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Ẇ, V̇)`` of the gradient law for ``L = Σ_ij E_ij U_ij`` (or ``Σ_i E_i u_i``).

    Args:
        out: the network's forward pass at this step.
        W: ``(B, N2, N3[, N4])``; V: ``(B, N1, N2)``.
        E: ``(B, N3[, N4])``, ``∂L/∂U``: ``s yᵀ`` for a matrix network, ``s`` for a vector one.
        F, G: gains broadcastable to ``W`` and ``V`` (``(B, 1, N3[, N4])``, ``(B, 1, 1)``).
        leak: ``λ (B,)`` per robot.
    """
    E_flat = E.flatten(1)
    outer = (out.sigma.unsqueeze(-1) * E_flat.unsqueeze(1)).view(W.shape)  # σ_k E_ij
    back = (W.flatten(2) @ E_flat.unsqueeze(-1)).squeeze(-1)  # Σ_ij W_kij E_ij
    W_dot = F * (outer - _per_robot(leak, W) * W)
    V_dot = G * (out.z[:, :, None] * (out.sigma_prime * back)[:, None, :] - _per_robot(leak, V) * V)
    return W_dot, V_dot


LawOut = tuple[torch.Tensor, torch.Tensor]  # (Ẇ, V̇)


def inertia_law_eq71_72(
    out: NetOutput,
    W: torch.Tensor,
    V: torch.Tensor,
    s: torch.Tensor,
    F_star: torch.Tensor,
    F: torch.Tensor,
    G: torch.Tensor,
    leak: torch.Tensor,
) -> LawOut:
    """Eqs. (71)-(72) for M̂x: ``E = s F*ᵀ`` (``s, F*: (B, 6)``)."""
    return three_layer_law(out, W, V, s[:, :, None] * F_star[:, None, :], F, G, leak)


def coriolis_law_eq73_74(
    out: NetOutput,
    W: torch.Tensor,
    V: torch.Tensor,
    s: torch.Tensor,
    xr_dot: torch.Tensor,
    F: torch.Tensor,
    G: torch.Tensor,
    leak: torch.Tensor,
) -> LawOut:
    """Eqs. (73)-(74) for B̂x: ``E = s ẋrᵀ``."""
    return three_layer_law(out, W, V, s[:, :, None] * xr_dot[:, None, :], F, G, leak)


def gravity_law_eq75_76(
    out: NetOutput,
    W: torch.Tensor,
    V: torch.Tensor,
    s: torch.Tensor,
    F: torch.Tensor,
    G: torch.Tensor,
    leak: torch.Tensor,
) -> LawOut:
    """Eqs. (75)-(76) for ĝx: ``E = s``."""
    return three_layer_law(out, W, V, s, F, G, leak)


def friction_law_eq77_78(
    out: NetOutput,
    W: torch.Tensor,
    V: torch.Tensor,
    s: torch.Tensor,
    F: torch.Tensor,
    G: torch.Tensor,
    leak: torch.Tensor,
) -> LawOut:
    """Eqs. (77)-(78) for τ̂x: ``E = s``."""
    return three_layer_law(out, W, V, s, F, G, leak)


Weights = Mapping[str, tuple[torch.Tensor, torch.Tensor]]  # network -> (W, V)
Gains = Mapping[str, Mapping[str, torch.Tensor]]  # network -> {"F", "G", "kappa", ...}


def _term_laws(
    outs: Mapping[str, NetOutput],
    weights: Weights,
    gains: Gains,
    s: torch.Tensor,
    F_star: torch.Tensor,
    xr_dot: torch.Tensor,
    leak_of: Callable[[torch.Tensor], torch.Tensor],
) -> dict[str, LawOut]:
    def args(t: str) -> tuple[NetOutput, torch.Tensor, torch.Tensor]:
        return (outs[t], *weights[t])

    def fg(t: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return gains[t]["F"], gains[t]["G"], leak_of(gains[t]["kappa"])

    return {
        "M": inertia_law_eq71_72(*args("M"), s, F_star, *fg("M")),
        "B": coriolis_law_eq73_74(*args("B"), s, xr_dot, *fg("B")),
        "g": gravity_law_eq75_76(*args("g"), s, *fg("g")),
        "tau": friction_law_eq77_78(*args("tau"), s, *fg("tau")),
    }


def observer_laws_eq71_78(
    outs: Mapping[str, NetOutput],
    weights: Weights,
    gains: Gains,
    s: torch.Tensor,
    F_star: torch.Tensor,
    xr_dot: torch.Tensor,
) -> dict[str, LawOut]:
    """All eight updates of the observer controller, eqs. (71)-(78): ``s = r1 + r2``, leakage κ.

    Returns ``{"M": (Ẇ, V̇), "B": ..., "g": ..., "tau": ...}``.
    """
    return _term_laws(outs, weights, gains, s, F_star, xr_dot, lambda kappa: kappa)


def e_modification_leak(kappa: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """``κ ‖r‖ (B,)``: the leakage of eqs. (124)-(131)."""
    return kappa * torch.linalg.norm(r, dim=-1)


def filtered_laws_eq124_131(
    outs: Mapping[str, NetOutput],
    weights: Weights,
    gains: Gains,
    r: torch.Tensor,
    F_star: torch.Tensor,
    xr_dot: torch.Tensor,
) -> dict[str, LawOut]:
    """All eight updates of the filtered-velocity controller, eqs. (124)-(131): ``s = r``, leakage κ‖r‖."""
    return _term_laws(outs, weights, gains, r, F_star, xr_dot, lambda kappa: e_modification_leak(kappa, r))


def euler_step(
    X: torch.Tensor, X_dot: torch.Tensor, dt: float, bound: torch.Tensor, mode: BoundMode = "stop"
) -> torch.Tensor:
    """One forward-Euler step ``X + dt Ẋ`` of a weight tensor ``X (B, ...)`` under eq. (61).

    ``mode="stop"`` (the paper): a robot whose ``‖X‖ > bound`` gets ``Ẋ = 0``, so a norm exceeds its
    bound by at most one step's increment. ``mode="projection"``: take the step, then scale back
    onto ``‖X‖ ≤ bound``; the bound is never exceeded. ``bound``: ``(B,)``.
    """
    shape = (-1,) + (1,) * (X.ndim - 1)
    if mode == "stop":
        active = (X.flatten(1).norm(dim=1) <= bound).to(X.dtype).view(shape)
        return X + dt * active * X_dot
    if mode == "projection":
        stepped = X + dt * X_dot
        norm = stepped.flatten(1).norm(dim=1).view(shape)
        return stepped * torch.clamp(bound.view(shape) / norm.clamp_min(torch.finfo(X.dtype).tiny), max=1.0)
    raise ConfigError(f"bound mode must be 'stop' or 'projection', got {mode!r}")


@torch.no_grad()
def integrate_weights_(
    net: ThreeLayerNetwork,
    W_dot: torch.Tensor,
    V_dot: torch.Tensor,
    dt: float,
    W_bound: torch.Tensor,
    V_bound: torch.Tensor,
    mode: BoundMode = "stop",
) -> None:
    """Apply :func:`euler_step` to a network's weights, in place."""
    check_choice(mode, BoundMode, "bound mode", ConfigError)
    net.W.copy_(euler_step(net.W, W_dot, dt, W_bound, mode))
    net.V.copy_(euler_step(net.V, V_dot, dt, V_bound, mode))
