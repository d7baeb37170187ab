"""Joint friction of eq. (6), shared by the simulated plant and the model-based terms.

    τ_fric(q̇) = τ_vis q̇ + [τ_cou + τ_sti exp(−τ_dec q̇²)] sgn(q̇)            (6)

element-wise, with an asymmetric Coulomb level: ``τ_cou = coulomb_pos`` for ``q̇ > 0`` and
``coulomb_neg`` for ``q̇ < 0`` (Robotics Toolbox's Tc+ |G| and |Tc−| |G|). ``τ_fric`` is the
torque friction takes away, so the plant feels ``−τ_fric`` (sign convention of eq. 1).

Works on numpy arrays (the plant, per physics substep) and torch tensors alike.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

__all__ = ["friction_torque"]

_Array = TypeVar("_Array", np.ndarray, torch.Tensor)


def friction_torque(
    qd: _Array,
    viscous: _Array,
    coulomb_pos: _Array,
    coulomb_neg: _Array,
    stiction: _Array,
    stribeck_decay: _Array,
    smoothing_velocity: float = 0.0,
) -> _Array:
    """Eq. (6): friction torque ``(..., n) [N m]`` at joint velocities ``qd (..., n) [rad/s]``.

    Args:
        viscous: ``(n,) [N m s/rad]`` τ_vis (B G²).
        coulomb_pos, coulomb_neg: ``(n,) [N m]`` Coulomb magnitudes for positive / negative q̇.
        stiction: ``(n,) [N m]`` τ_sti, the extra breakaway torque at zero speed.
        stribeck_decay: ``(n,) [s²/rad²]`` τ_dec.
        smoothing_velocity: ``0`` for the exact ``sgn`` of eq. (6). ``v > 0`` replaces ``sgn(q̇)``
            by ``clip(q̇/v, −1, 1)``: identical to eq. (6) for ``|q̇| ≥ v`` and a linear ramp through
            zero below it, which an explicit time step can integrate without chattering.
    """
    xp = np if isinstance(qd, np.ndarray) else torch
    direction = xp.clip(qd / smoothing_velocity, -1.0, 1.0) if smoothing_velocity > 0.0 else xp.sign(qd)
    coulomb = xp.where(qd >= 0, coulomb_pos, coulomb_neg)
    return viscous * qd + (coulomb + stiction * xp.exp(-stribeck_decay * qd * qd)) * direction
