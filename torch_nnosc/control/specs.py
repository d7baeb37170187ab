"""Typed gain specifications: what a controller's constructor takes instead of long argument lists.

Every gain may be a number (every robot, every axis), a sequence of six numbers (task axes
[x, y, z, rx, ry, rz]) or of n numbers (joints), or one value per robot: a tensor or nested list
shaped ``(B,)`` for scalar gains and ``(B, 6)`` / ``(B, n)`` for vector gains
(:func:`~torch_nnosc._checks.gain_tensor` is the one parser). One batch can therefore run B
different gain sets, each robot with its own weights — what a batched gain search needs.

The forward-Euler products of the discretised laws (``dt·F·κ``, ``dt·G·κ`` per network and
``dt·max(lD + Λ2)`` of the observer) are computed here, once, by :func:`stability_products`, and
checked by :func:`check_stability`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields

import torch

from torch_nnosc._checks import check_gain, finite_number, gain_tensor, positive_int
from torch_nnosc.choices import BoundMode, FilterOrder, InitMode, StabilityPolicy, check_choice
from torch_nnosc.errors import ConfigError, StabilityError

__all__ = [
    "GainValue",
    "NetworkGains",
    "NetworkSpec",
    "ObserverGains",
    "FilteredGains",
    "LagrangianGains",
    "FilterSpec",
    "NullSpaceGains",
    "stability_products",
    "check_stability",
    "ORIENTATION_TENTH",
]

GainValue = float | Sequence[float] | Sequence[Sequence[float]] | torch.Tensor
ORIENTATION_TENTH = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)
MAX_HIDDEN = 4096  # N2: larger networks are refused before anything is allocated


def _check_gains(
    spec: ObserverGains | FilteredGains | LagrangianGains | NullSpaceGains,
    prefix: str,
    allow_zero: tuple[str, ...] = (),
) -> None:
    """Every gain field of a spec finite and positive (``allow_zero``: those that may be 0), at construction."""
    for f in fields(spec):
        value = getattr(spec, f.name)
        if value is not None and not isinstance(value, (FilterSpec, Mapping)):
            check_gain(value, f"{prefix}{f.name}", allow_zero=f.name in allow_zero)


def _max(value: GainValue) -> float:
    return float(torch.as_tensor(value, dtype=torch.float64).max())


@dataclass(frozen=True)
class NetworkGains:
    """Adaptation of one network, eqs. (71)-(78), and its weight bounds, eq. (61).

    ``F`` (output layer) and ``G`` (hidden layer) are the learning rates, ``kappa`` the leakage κ,
    ``W_bound``/``V_bound`` the norm bounds W_M, V_M. ``F_rows`` (six values) scales F per output
    row (task rows mix N and N m), ``F_cols`` (six values, matrix networks only) per column, so
    ``F_ij = F · F_rows[i] · F_cols[j]`` (the paper's per-element gains).
    """

    F: GainValue = 100.0
    G: GainValue = 1.0
    kappa: GainValue = 1e-3
    W_bound: GainValue = 1e4
    V_bound: GainValue = 1e3
    F_rows: Sequence[float] | None = None
    F_cols: Sequence[float] | None = None


def _default_nets() -> dict[str, NetworkGains]:
    return {
        "M": NetworkGains(F=100.0, kappa=0.02, F_rows=ORIENTATION_TENTH, F_cols=ORIENTATION_TENTH),
        "B": NetworkGains(F=20.0, kappa=0.02, F_rows=ORIENTATION_TENTH, F_cols=ORIENTATION_TENTH),
        "g": NetworkGains(F=8000.0, kappa=1e-3, F_rows=ORIENTATION_TENTH),
        "tau": NetworkGains(F=8000.0, kappa=1e-3, F_rows=ORIENTATION_TENTH),
    }


@dataclass(frozen=True)
class NetworkSpec:
    """The four networks of eq. (17): their size, features, initial weights and adaptation.

    ``gains`` maps each network name (``"M"``, ``"B"``, ``"g"``, ``"tau"``) to its
    :class:`NetworkGains`; the defaults are the PUMA 560 preset's.
    """

    hidden: int = 10
    slope: float = 1.0
    init: InitMode = "zero"
    init_scale: float = 0.1
    seed: int = 0
    task_velocity_scale: float = 0.25
    joint_velocity_scale: float = 0.5
    bound_mode: BoundMode = "stop"
    gains: Mapping[str, NetworkGains] = field(default_factory=_default_nets)

    def __post_init__(self) -> None:
        positive_int(self.hidden, "networks.hidden", maximum=MAX_HIDDEN)
        for name in ("slope", "init_scale", "task_velocity_scale", "joint_velocity_scale"):
            finite_number(getattr(self, name), f"networks.{name}")
        positive_int(self.seed, "networks.seed", minimum=0)
        check_choice(self.init, InitMode, "networks.init", ConfigError)
        check_choice(self.bound_mode, BoundMode, "networks.bound_mode", ConfigError)
        if set(self.gains) != {"M", "B", "g", "tau"}:
            raise ConfigError(f"networks.gains must name exactly M, B, g, tau, got {sorted(self.gains)}")


@dataclass(frozen=True)
class ObserverGains:
    """Gains of the observer controller: Λ1 (eqs. 18, 20, 21), Λ2 (19, 31, 32), the observer gain
    lD (31, 32) [1/s] and the clamp ẋM of the estimated velocity [m/s; rad/s] (section 4.5)."""

    lambda_1: GainValue = (30.0, 30.0, 30.0, 10.0, 10.0, 10.0)
    lambda_2: GainValue = 60.0
    l_D: GainValue = 300.0
    xdot_max: GainValue = (1.0, 1.0, 1.0, 3.0, 3.0, 3.0)

    def __post_init__(self) -> None:
        _check_gains(self, "")


@dataclass(frozen=True)
class FilteredGains:
    """Λ of the filtered-velocity controller, eqs. (119)-(122) [1/s]."""

    lam: GainValue = (30.0, 30.0, 30.0, 10.0, 10.0, 10.0)

    def __post_init__(self) -> None:
        _check_gains(self, "")


@dataclass(frozen=True)
class LagrangianGains:
    """Task-space PD gains of the Lagrangian baseline: Kp [1/s²], Kv [1/s]."""

    Kp: GainValue = (900.0, 900.0, 900.0, 100.0, 100.0, 100.0)
    Kv: GainValue = (60.0, 60.0, 60.0, 20.0, 20.0, 20.0)

    def __post_init__(self) -> None:
        _check_gains(self, "")


@dataclass(frozen=True)
class FilterSpec:
    """Backward-difference velocity low-pass: cut-off [Hz] (may be per robot) and order (1-3)."""

    cutoff_hz: GainValue = 100.0
    order: FilterOrder = 1

    def __post_init__(self) -> None:
        check_choice(self.order, FilterOrder, "filter order", ConfigError)
        check_gain(self.cutoff_hz, "filter cutoff_hz")


@dataclass(frozen=True)
class NullSpaceGains:
    """Posture control of a redundant arm (n > 6): ``τ₀ = Kp (q_home − q) − Kv q̇_f`` [N m/rad,
    N m s/rad] on filtered joint velocity, projected into the task's null space. Unused for n = 6."""

    Kp: GainValue = 20.0
    Kv: GainValue = 4.0
    filter: FilterSpec = field(default_factory=lambda: FilterSpec(cutoff_hz=20.0, order=2))

    def __post_init__(self) -> None:
        _check_gains(self, "null_space.", allow_zero=("Kp", "Kv"))


def resolve_network_gains(
    gains: NetworkGains,
    name: str,
    batch: int,
    out_shape: tuple[int, ...],
    dtype: torch.dtype,
    device: torch.device | str | None,
) -> dict[str, torch.Tensor]:
    """Per-robot tensors of one network's gains: ``F (B, 1, N3[, N4])`` (rows and columns applied),
    ``G (B, 1, 1)``, ``kappa``, ``W_bound``, ``V_bound`` ``(B,)``."""
    F = gain_tensor(gains.F, f"networks.{name}.F", batch, dtype=dtype, device=device)
    F = F.view(batch, *([1] * len(out_shape)))
    if gains.F_rows is not None:
        rows = gain_tensor(gains.F_rows, f"networks.{name}.F_rows", 1, out_shape[0], dtype=dtype, device=device)[0]
        F = F * (rows.view(1, -1, 1) if len(out_shape) == 2 else rows.view(1, -1))
    if gains.F_cols is not None:
        if len(out_shape) != 2:
            raise ConfigError(f"networks.{name}.F_cols applies to the matrix networks M and B only")
        cols = gain_tensor(gains.F_cols, f"networks.{name}.F_cols", 1, out_shape[1], dtype=dtype, device=device)[0]
        F = F * cols.view(1, 1, -1)
    F = F.expand(batch, *out_shape).unsqueeze(1).contiguous()  # (B, 1, N3[, N4]): broadcast over N2

    def per_robot(value: GainValue, key: str) -> torch.Tensor:
        return gain_tensor(value, f"networks.{name}.{key}", batch, dtype=dtype, device=device)

    return {
        "F": F,
        "G": per_robot(gains.G, "G").view(batch, 1, 1),
        "kappa": per_robot(gains.kappa, "kappa").view(batch),
        "W_bound": per_robot(gains.W_bound, "W_bound").view(batch),
        "V_bound": per_robot(gains.V_bound, "V_bound").view(batch),
    }


def stability_products(
    dt: float, networks: NetworkSpec | None = None, observer: ObserverGains | None = None, batch: int = 1
) -> dict[str, float]:
    """Products that forward Euler needs below 1 (monotone) and 2 (stable), worst robot of the batch.

    ``dt·max(F_ij)·κ`` and ``dt·G·κ`` per network, and ``dt·max(lD + Λ2)`` of the observer (eqs.
    31-32 and 71-78 integrated over one control period ``dt`` [s]).
    """
    dt = finite_number(dt, "control period")
    out: dict[str, float] = {}
    if networks is not None:
        for name, g in networks.gains.items():
            k = gain_tensor(g.kappa, f"networks.{name}.kappa", batch).view(batch)
            F = gain_tensor(g.F, f"networks.{name}.F", batch).view(batch)
            scale = _max(g.F_rows if g.F_rows is not None else 1.0) * _max(g.F_cols if g.F_cols is not None else 1.0)
            G = gain_tensor(g.G, f"networks.{name}.G", batch).view(batch)
            out[f"dt*F*kappa[{name}]"] = float((dt * F * scale * k).max())
            out[f"dt*G*kappa[{name}]"] = float((dt * G * k).max())
    if observer is not None:
        rate = gain_tensor(observer.l_D, "l_D", batch, 6) + gain_tensor(observer.lambda_2, "lambda_2", batch, 6)
        out["dt*(lD+Lambda2)"] = float(dt * rate.max())
    return out


def check_stability(products: Mapping[str, float], policy: StabilityPolicy = "raise", limit: float = 1.0) -> None:
    """Warn (``policy="warn"``) or raise :class:`StabilityError` (``"raise"``) for products ≥ ``limit``."""
    check_choice(policy, StabilityPolicy, "stability policy", ConfigError)
    bad = {k: v for k, v in products.items() if v >= limit}
    if not bad or policy == "ignore":
        return
    text = ", ".join(f"{k} = {v:.3g}" for k, v in bad.items())
    msg = (
        f"forward-Euler products at or above {limit:g}: {text} (a discrete law with dt*gain > 2 "
        "diverges; lower the gain or the control period)"
    )
    if policy == "raise":
        raise StabilityError(msg)
    warnings.warn(msg, RuntimeWarning, stacklevel=2)
