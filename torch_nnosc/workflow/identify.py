"""Identification after warm-up: a least-squares refit of ĝx and τ̂x, so frozen weights hold a model.

The Lyapunov laws (71)-(78) drive the tracking error to zero; what they leave in the weights is an
integrator's state, not a model of the arm: with adaptation off, warm-up weights track the circle
~10× worse than adaptive ones. The task-space dynamics (eqs. 1-5) say what a model must satisfy,

    Mx(q) ẍ + Bx(q, q̇) ẋ + gx(q) + τx(q̇) = F,        F = J⁻ᵀ τ_applied             (1)

and the outputs of the ĝx and τ̂x networks (eqs. 38-40) are *linear* in their output layers
``W_g``, ``W_τ``. So after the warm-up, this module runs logged passes (adaptation on, so the
arm tracks well on every path) and refits those two output layers by batch least squares on
everything the controller saw — joint readings, its velocity estimates and the torques applied —
keeping the warm-up's M̂x and B̂x. What makes the refit work (see the README for the figures):

- **new hidden features.** From zero initial weights every hidden node of a network stays
  identical (rank-1 features, :mod:`torch_nnosc.control.networks`), so the refit draws new V's: V_g from
  N(0, s_g²) and, for τ̂x, one steep sigmoid of each joint's velocity estimate q̂̇_j (Coulomb-like
  sign features; the remaining hidden nodes random).
- **the same causal low-pass** (first order, ~10 Hz) on the regressors and on the target, so the
  regression still holds exactly for the linear part while the observer's high-frequency content
  (and ẍ's noise) is filtered out; the first seconds of every pass (filter start, speed ramp) are
  dropped.
- **the target** ``y = J⁺ᵀ τ_applied − M̂x(q) ẍ − B̂x(q, ẋ0) ẋ`` with the warm-up's M̂x, B̂x, ẋ the
  controller's estimate x̂̇ and ẍ its backward difference (J⁺ = J⁻¹ on a square arm). Refitting
  M̂x and B̂x too made the frozen model worse in earlier trials (B̂x's weights blew up): they are kept.
- **ridge** λ on unit-RMS columns (λ = 1e-2 is 1 % of each column's power), and **constraint
  rows** ``τ̂x(q, 0) = 0`` at the logged poses: without them gravity and the constant part of
  friction are the same direction of the regression and mix.

:func:`refit_output_layers` is the pure solve (tested on synthetic data); :func:`identify` runs
the passes from a checkpoint and writes a new one with the fit's residual and conditioning in
its ``identification`` entry. Bad conditioning is reported (``FitReport.warnings``), not hidden.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from scipy.signal import lfilter

from torch_nnosc._checks import check_memory, finite_number
from torch_nnosc._io import ensure_file_target
from torch_nnosc.control.controllers import TaskSpaceController, _NNController
from torch_nnosc.control.networks import joint_features
from torch_nnosc.errors import (
    CheckpointError,
    ConfigError,
    DeviceError,
    DivergenceError,
    NonFiniteError,
    OutputError,
    ShapeError,
)
from torch_nnosc.workflow.checkpoint import load_controller, save_checkpoint
from torch_nnosc.workflow.config import ExperimentConfig, IdentifyConfig, config_from_dict, config_to_dict
from torch_nnosc.workflow.experiment import Experiment, RunMetrics

__all__ = [
    "IdentificationLog",
    "FitReport",
    "IdentifyResult",
    "identification_features",
    "causal_low_pass",
    "regression_rows",
    "refit_output_layers",
    "record_run",
    "identify",
    "save_identified",
    "COND_WARNING",
]

log = logging.getLogger(__name__)

COND_WARNING = 1.0e8  # condition number of the scaled normal matrix (no ridge) above which a fit is flagged


class IdentificationLog(NamedTuple):
    """What the controller saw and did in one logged run; time-first ``(N, B, ...)`` numpy arrays."""

    path: str  # trajectory shape
    dt: float  # control period [s]
    q: np.ndarray  # (N, B, n) joint readings [rad] (the controller's input)
    qhat_dot: np.ndarray  # (N, B, n) joint-velocity estimate [rad/s] (τ̂x's input)
    xhat_dot: np.ndarray  # (N, B, 6) task-velocity estimate x̂̇ [m/s; rad/s]
    x0_dot: np.ndarray  # (N, B, 6) B̂x's velocity input [m/s; rad/s]
    J: np.ndarray  # (N, B, 6, n) geometric Jacobian at the reading
    tau: np.ndarray  # (N, B, n) applied torques (after saturation) [N m]


class FitReport(NamedTuple):
    """The refit's quality, per robot ``(B,)`` arrays (lists in a checkpoint)."""

    residual_rel: np.ndarray  # RMS(y − Φw) / RMS(y) on the data rows, worst of the six outputs
    residual_rel_per_output: np.ndarray  # (B, 6)
    condition: np.ndarray  # condition number of the unit-RMS normal matrix (data + constraint rows), no ridge
    condition_ridge: np.ndarray  # the same with the ridge (what was solved)
    constraint_rms: np.ndarray  # RMS of τ̂x(q, 0) over the constraint rows [N; N m], after the fit
    rows: int  # data rows used
    warnings: list[str]

    def to_dict(self) -> dict:
        return {
            "residual_rel": self.residual_rel.tolist(),
            "residual_rel_per_output": self.residual_rel_per_output.tolist(),
            "condition": self.condition.tolist(),
            "condition_ridge": self.condition_ridge.tolist(),
            "constraint_rms": self.constraint_rms.tolist(),
            "rows": int(self.rows),
            "warnings": list(self.warnings),
        }


@dataclass
class IdentifyResult:
    """What :func:`identify` did: the refitted controller, the fit, the logged runs' metrics."""

    controller: TaskSpaceController
    config: ExperimentConfig
    fit: FitReport
    runs: dict[str, RunMetrics]
    out: Path | None
    wall_seconds: float

    def summary(self) -> dict:
        return {
            "paths": list(self.runs),
            "runs": {k: m.to_dict() for k, m in self.runs.items()},
            "fit": self.fit.to_dict(),
            "identify": config_to_dict(self.config.identify),
            "wall_seconds": self.wall_seconds,
        }


# --- features and filters (pure) -------------------------------------------------------------------
def identification_features(
    n_dof: int, n_hidden: int, batch: int, spec: IdentifyConfig, dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor]:
    """New hidden layers ``(V_g (B, 1+2n, N2), V_τ (B, 1+3n, N2))`` for the refit.

    V_g ~ N(0, ``g_init_scale``²). V_τ's first ``min(n, N2)`` columns each see one joint's
    velocity input ``q̂̇_j / qd_scale`` with gain ``sign_gain`` and nothing else (a steep sigmoid
    of q̂̇_j centred at 0: a smooth sign, the Coulomb part of eq. 6); its other columns are
    ~ N(0, ``tau_init_scale``²). Seeded by ``spec.seed``; every robot of a batch gets the same.
    """
    gen = torch.Generator().manual_seed(spec.seed)
    n_g, n_tau = 1 + 2 * n_dof, 1 + 3 * n_dof
    V_g = torch.randn(n_g, n_hidden, generator=gen, dtype=torch.float64) * spec.g_init_scale
    V_tau = torch.randn(n_tau, n_hidden, generator=gen, dtype=torch.float64) * spec.tau_init_scale
    signs = min(n_dof, n_hidden)
    V_tau[:, :signs] = 0.0
    V_tau[1 + 2 * n_dof + torch.arange(signs), torch.arange(signs)] = spec.sign_gain
    return (
        V_g.to(dtype).expand(batch, -1, -1).contiguous(),
        V_tau.to(dtype).expand(batch, -1, -1).contiguous(),
    )


def causal_low_pass(x: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    """First-order causal low-pass along axis 0, started at ``x[0]`` (no start-up step).

    The discrete pole of ``1 / (1 + s/ωc)`` by the matched z-transform, ``y_k = a y_{k−1} + (1 − a) x_k``
    with ``a = exp(−2π fc dt)``: the same linear filter on both sides of a regression keeps it exact.
    """
    a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
    x = np.asarray(x, dtype=np.float64)
    zi = (a * x[:1]).reshape(1, *x.shape[1:])  # the filter's state for a constant input x[0]
    y, _ = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=zi)
    return y


def _low_pass_batch_first(x: torch.Tensor, dt: float, cutoff_hz: float) -> torch.Tensor:
    """:func:`causal_low_pass` along the time axis 1 of ``x (B, N, ...)``."""
    return torch.from_numpy(causal_low_pass(x.transpose(0, 1).numpy(), dt, cutoff_hz)).transpose(0, 1)


def _hidden(z: torch.Tensor, V: torch.Tensor, slope: float) -> torch.Tensor:
    """σ(a Vᵀz) for ``z (B, N, N1)`` and ``V (B, N1, N2)``: ``(B, N, N2)`` (eq. 38)."""
    return torch.sigmoid(slope * (z @ V))


def regression_rows(
    logs: list[IdentificationLog],
    kept: dict[str, torch.Tensor],
    V_g: torch.Tensor,
    V_tau: torch.Tensor,
    *,
    slope: float,
    task_velocity_scale: float,
    joint_velocity_scale: float,
    spec: IdentifyConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The regression of the output layers from logged runs.

    Args:
        logs: the logged runs (each filtered on its own, its first ``spec.drop_seconds`` dropped).
        kept: the warm-up's ``W_M, V_M, W_B, V_B`` ``(B, ...)`` (M̂x and B̂x stay as they are).
        V_g, V_tau: the new hidden layers (:func:`identification_features`).

    Returns:
        ``(Φ_g (B, N, N2), Φ_τ (B, N, N2), Y (B, N, 6), Φ_τ0 (B, N, N2))``: low-passed features and
        target ``y = J⁺ᵀ τ − M̂x ẍ − B̂x ẋ`` [N; N m] of every kept row, and τ̂x's features at the
        same poses with ``q̂̇ = 0`` (the constraint rows, unfiltered: an algebraic condition).
    """
    dtype = V_g.dtype
    out: list[list[torch.Tensor]] = [[], [], [], []]
    for lg in logs:
        drop = int(round(spec.drop_seconds / lg.dt))
        if drop >= len(lg.q) - 1:
            raise ConfigError(
                f"identify.drop_seconds: {spec.drop_seconds:g} s leaves no rows of the {lg.path} run "
                f"({len(lg.q) * lg.dt:g} s)"
            )

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(np.swapaxes(a, 0, 1))).to(dtype)  # (B, N, ...)

        q, qd, xd, x0d, J, tau = t(lg.q), t(lg.qhat_dot), t(lg.xhat_dot), t(lg.x0_dot), t(lg.J), t(lg.tau)
        zq = joint_features(q)
        z_tau = torch.cat([zq, qd / joint_velocity_scale], dim=-1)
        z_B = torch.cat([zq, x0d / task_velocity_scale], dim=-1)
        M = torch.einsum("bnk,bkij->bnij", _hidden(zq, kept["V_M"], slope), kept["W_M"])  # (B, N, 6, 6)
        Bx = torch.einsum("bnk,bkij->bnij", _hidden(z_B, kept["V_B"], slope), kept["W_B"])
        xdd = torch.zeros_like(xd)
        # backward difference (half a sample behind the torque, small beside the observer's own lag and
        # the 10 Hz low-pass below, which smooths it)
        xdd[:, 1:] = (xd[:, 1:] - xd[:, :-1]) / lg.dt
        # F = J⁻ᵀ τ, the task force of the torques, for a square arm; for a redundant one J⁺ᵀ τ = (J Jᵀ)⁻¹ J τ
        # (the commanded F: the kinematic null-space torque drops out, its dynamic effect stays in the fit)
        F = torch.linalg.solve(J @ J.transpose(-1, -2), (J @ tau.unsqueeze(-1))).squeeze(-1)
        y = F - (M @ xdd.unsqueeze(-1)).squeeze(-1) - (Bx @ xd.unsqueeze(-1)).squeeze(-1)
        phi_g = _hidden(zq, V_g, slope)
        phi_tau = _hidden(z_tau, V_tau, slope)
        z_tau0 = torch.cat([zq, torch.zeros_like(qd)], dim=-1)
        phi_tau0 = _hidden(z_tau0, V_tau, slope)

        rows = slice(drop + 1, None, spec.decimate)  # +1: the first backward difference has no predecessor
        for i, x in enumerate((phi_g, phi_tau, y)):
            out[i].append(_low_pass_batch_first(x, lg.dt, spec.cutoff_hz)[:, rows].to(dtype))
        out[3].append(phi_tau0[:, rows])
    Phi_g, Phi_tau, Y, Phi_tau0 = (torch.cat(parts, dim=1) for parts in out)
    return Phi_g, Phi_tau, Y, Phi_tau0


def _check_regressor(x: object, name: str) -> None:
    """One array of :func:`refit_output_layers`: a dense, real floating-point CPU tensor (the solve
    and its report run in float64 on the CPU, with numpy)."""
    where = f"refit_output_layers: {name}"
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f"{where} must be a torch.Tensor (B, N, k), got {type(x).__name__}")
    if x.layout != torch.strided:
        raise ShapeError(f"{where} must be a dense tensor, got layout {x.layout}")
    if x.dtype not in (torch.float32, torch.float64):
        raise ShapeError(f"{where} must be torch.float32 or torch.float64, got {x.dtype}")
    if x.device.type != "cpu":
        raise DeviceError(f"{where} must be on the CPU, got a tensor on {x.device}")


def refit_output_layers(
    Phi_g: torch.Tensor,
    Phi_tau: torch.Tensor,
    Y: torch.Tensor,
    Phi_tau0: torch.Tensor | None = None,
    *,
    ridge: float = 1.0e-2,
    constraint_weight: float = 1.0,
    cond_warning: float = COND_WARNING,
) -> tuple[torch.Tensor, torch.Tensor, FitReport]:
    """Ridge least squares for ``W_g``, ``W_τ`` in ``ĝx + τ̂x = W_gᵀ φ_g + W_τᵀ φ_τ ≈ y`` (eqs. 38-40).

    Minimises, per robot and jointly for the six outputs,
    ``‖Φ w − Y‖²/N + ρ ‖[0 Φ_τ0] w‖²/N_c + λ ‖S w‖²``, where ``Φ = [Φ_g Φ_τ]`` and ``S`` scales each
    column to unit RMS over the data rows (so λ is relative to each column's power) and ρ is
    ``constraint_weight``.

    Args:
        Phi_g: ``(B, N, N2g)`` ĝx's hidden activations at the data rows.
        Phi_tau: ``(B, N, N2t)`` τ̂x's hidden activations.
        Y: ``(B, N, m)`` target [N; N m].
        Phi_tau0: ``(B, Nc, N2t)`` τ̂x's activations with ``q̂̇ = 0`` (rows forcing ``τ̂x(q, 0) = 0``),
            or ``None`` for no constraint.
        ridge: λ ≥ 0. constraint_weight: ρ ≥ 0.

    Returns:
        ``(W_g (B, N2g, m), W_τ (B, N2t, m), report)``.

    Raises:
        ShapeError: an argument that is not a dense float32/float64 tensor, inconsistent shapes, or
        nothing to fit (no robots, rows, features or outputs). DeviceError: a tensor not on the CPU.
        NonFiniteError: NaN or Inf in the input. ConfigError: a ridge, weight or ``cond_warning``
        that is not a finite number (>= 0; ``cond_warning`` > 0), or a regression singular even with
        the ridge. A poorly conditioned fit does not raise: ``report.condition`` and ``report.warnings``
        say so.
    """
    for name, x in (("Phi_g", Phi_g), ("Phi_tau", Phi_tau), ("Y", Y), ("Phi_tau0", Phi_tau0)):
        if x is not None or name != "Phi_tau0":
            _check_regressor(x, name)
    ridge = finite_number(ridge, "refit_output_layers: ridge", allow_zero=True)
    constraint_weight = finite_number(constraint_weight, "refit_output_layers: constraint_weight", allow_zero=True)
    cond_warning = finite_number(cond_warning, "refit_output_layers: cond_warning")
    if Phi_g.ndim != 3 or Phi_tau.ndim != 3 or Y.ndim != 3:
        raise ShapeError("refit_output_layers: Phi_g, Phi_tau and Y must be (B, N, k) tensors")
    B, N, kg = Phi_g.shape
    if Phi_tau.shape[:2] != (B, N) or Y.shape[:2] != (B, N):
        raise ShapeError(
            f"refit_output_layers: rows do not match: Phi_g {tuple(Phi_g.shape)}, Phi_tau {tuple(Phi_tau.shape)}, "
            f"Y {tuple(Y.shape)}"
        )
    if Phi_tau0 is not None and (Phi_tau0.ndim != 3 or Phi_tau0.shape[0] != B or Phi_tau0.shape[2] != Phi_tau.shape[2]):
        raise ShapeError(
            f"refit_output_layers: Phi_tau0 {tuple(Phi_tau0.shape)} does not fit Phi_tau {tuple(Phi_tau.shape)}"
        )
    if N == 0 or B == 0 or Phi_g.shape[2] + Phi_tau.shape[2] == 0 or Y.shape[2] == 0:
        raise ShapeError(
            f"refit_output_layers: nothing to fit: Phi_g {tuple(Phi_g.shape)}, Phi_tau {tuple(Phi_tau.shape)}, "
            f"Y {tuple(Y.shape)} (no robots, rows, features or outputs)"
        )
    for name, x in (("Phi_g", Phi_g), ("Phi_tau", Phi_tau), ("Y", Y), ("Phi_tau0", Phi_tau0)):
        if x is not None and not bool(torch.isfinite(x).all()):
            raise NonFiniteError(f"refit_output_layers: {name} holds NaN or Inf")
    Phi = torch.cat([Phi_g, Phi_tau], dim=-1).double()  # (B, N, k)
    k = Phi.shape[-1]
    Yd = Y.double()
    scale = Phi.pow(2).mean(dim=1).sqrt().clamp_min(1e-12)  # (B, k): unit-RMS columns
    Ps = Phi / scale[:, None, :]
    A = Ps.transpose(1, 2) @ Ps / N  # (B, k, k)
    rhs = Ps.transpose(1, 2) @ Yd / N  # (B, k, m)
    if Phi_tau0 is not None and constraint_weight > 0 and Phi_tau0.shape[1] > 0:
        C = torch.cat([torch.zeros(B, Phi_tau0.shape[1], kg, dtype=torch.float64), Phi_tau0.double()], dim=-1)
        Cs = C / scale[:, None, :]
        A = A + constraint_weight * (Cs.transpose(1, 2) @ Cs) / C.shape[1]

    def condition(matrix: torch.Tensor) -> np.ndarray:
        eig = torch.linalg.eigvalsh(matrix)
        return (eig[:, -1] / eig[:, 0].clamp_min(torch.finfo(torch.float64).tiny)).numpy()

    cond = condition(A)  # data and constraint rows: what the paths and the constraint determine
    A = A + ridge * torch.eye(k, dtype=torch.float64)
    cond_r = condition(A)
    if not np.all(cond_r < 1e14):
        raise ConfigError(
            f"refit_output_layers: singular regression (condition number {float(np.nanmax(cond_r)):.3g} with ridge "
            f"{ridge:g}): some features never vary on the logged paths; set identify.ridge > 0 or add paths"
        )
    ws = torch.linalg.solve(A, rhs)  # (B, k, m)
    w = ws / scale[:, :, None]
    resid = Yd - Phi @ w
    rms_y = Yd.pow(2).mean(dim=1).sqrt().clamp_min(1e-12)  # (B, m)
    rel = (resid.pow(2).mean(dim=1).sqrt() / rms_y).numpy()
    if Phi_tau0 is not None and Phi_tau0.shape[1] > 0:
        tau0 = Phi_tau0.double() @ w[:, kg:]
        c_rms = tau0.pow(2).mean(dim=(1, 2)).sqrt().numpy()
    else:
        c_rms = np.full(B, math.nan)
    warnings = []
    bad = np.flatnonzero(~(cond <= cond_warning))
    if len(bad):
        warnings.append(
            f"ill-conditioned regression (condition number {float(np.nanmax(cond)):.3g} > {cond_warning:.0e} "
            f"for robots {bad[:8].tolist()}, constraint rows included): the logged paths do not tell some "
            f"features apart; the ridge (lambda {ridge:g}) sets those directions, so the model holds less "
            "off the logged paths (add paths that move other joints)"
        )
    report = FitReport(rel.max(axis=1), rel, cond, cond_r, c_rms, N, warnings)
    return w[:, :kg].to(Phi_g.dtype), w[:, kg:].to(Phi_g.dtype), report


# --- logged runs and the command -------------------------------------------------------------------
def record_run(
    exp: Experiment, seconds: float, path: str = "", progress: Callable[[int, int, float], None] | None = None
) -> tuple[RunMetrics, IdentificationLog]:
    """One closed-loop run of ``exp`` recording what :func:`regression_rows` needs at every step."""
    ctrl, plant = exp.controller, exp.plant
    dt = plant.control_period
    n = int(round(seconds / dt))
    B, nq = plant.batch_size, plant.robot.n_dof
    arrays = {
        "q": np.zeros((n, B, nq)),
        "qhat_dot": np.zeros((n, B, nq)),
        "xhat_dot": np.zeros((n, B, 6)),
        "x0_dot": np.zeros((n, B, 6)),
        "J": np.zeros((n, B, 6, nq)),
        "tau": np.zeros((n, B, nq)),
    }
    source = {k: k for k in ("qhat_dot", "xhat_dot", "J")}
    source["x0_dot"] = "x0_dot" if "x0_dot" in ctrl.SIGNALS else "xhat_dot"  # filtered: B̂x sees x̂̇
    done = [0]

    def on_step(k: int, q: torch.Tensor) -> None:
        last = ctrl.last
        arrays["q"][k] = q.cpu().numpy()
        for key, name in source.items():
            arrays[key][k] = last[name].cpu().numpy()
        plant.applied_torque_into(arrays["tau"][k])
        done[0] = k + 1

    rec = exp.run(seconds, progress=progress, on_step=on_step)
    m = done[0]
    return rec.metrics, IdentificationLog(path, dt, **{k: v[:m] for k, v in arrays.items()})


def identify(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    paths: list[str] | None = None,
    overrides: list[str] | None = None,
    progress_factory: Callable[[str, int, int], Callable | None] | None = None,
    report: Callable[[str], None] | None = log.info,
    on_ready: Callable[[ExperimentConfig], None] | None = None,
) -> IdentifyResult:
    """Identify ĝx and τ̂x from logged runs after a warm-up and (with ``out``) save the new checkpoint.

    Loads ``checkpoint`` (adaptation on), runs ``identify.seconds`` on each of ``paths`` (default
    ``identify.paths``; every run starts from the checkpoint's weights, at rest), refits the
    output layers (:func:`refit_output_layers`) on new hidden features and writes the controller
    with M̂x, B̂x of the checkpoint and the refitted ĝx, τ̂x to ``out`` (atomic; loadable with
    ``weights_only=True``), its fit report under the checkpoint's ``identification`` key. The
    overrides are part of the new checkpoint's config. Everything that can be checked is checked
    before the first run (the output, every path's trajectory, the memory of the logs); then
    ``on_ready(config)`` is called.

    Raises:
        CheckpointError: a checkpoint that cannot be loaded, or one of the model-based controller.
        ConfigError: a bad override or path list. TrajectoryError: a path the arm cannot follow.
        OutputError: ``out`` cannot be written or is the checkpoint itself.
        DivergenceError: a logged run diverged (nothing is written).
    """
    wall0 = time.perf_counter()
    target = _identified_target(checkpoint, out)
    controller, ckpt, cfg = _load_networks(checkpoint, paths, overrides)
    experiments = _logged_experiments(controller, cfg)
    spec = cfg.identify
    if report:
        report(
            f"identify: {checkpoint}: {len(spec.paths)} logged runs of {spec.seconds:g} s with adaptation on "
            f"({', '.join(spec.paths)}), then a least-squares refit of g_hat and tau_hat's output layers"
        )
    if on_ready is not None:
        on_ready(cfg)
    nets = controller.networks.nets  # the warm-up's M̂x and B̂x, which the refit keeps
    kept = {f"{p}_{t}": nets[t].get_buffer(p).detach().clone() for t in ("M", "B") for p in ("W", "V")}
    logs, runs = _logged_runs(controller, spec, experiments, progress_factory, report)
    layers, fit = _refit(controller, cfg, logs, kept)
    _bound_warnings(fit, cfg, layers, controller.batch_size)
    _install(controller, layers)
    if report:
        report(
            f"identify: refit of W_g, W_tau on {fit.rows} rows: residual (share of the target's RMS) "
            f"{100 * float(fit.residual_rel_per_output[:, :3].max()):.0f} % on the force rows, "
            f"{100 * float(fit.residual_rel_per_output[:, 3:].max()):.0f} % on the moment rows; "
            f"condition number {float(fit.condition.max()):.3g} "
            f"({float(fit.condition_ridge.max()):.3g} with the ridge)"
        )
    for w in fit.warnings:
        log.warning("identify: WARNING: %s", w)
    result = IdentifyResult(controller, cfg, fit, runs, None, time.perf_counter() - wall0)
    if target is not None:
        result.out = save_identified(target, result, ckpt)
    return result


def _identified_target(checkpoint: str | os.PathLike, out: str | os.PathLike | None) -> Path | None:
    """``out`` checked writable and not the checkpoint itself (``None``: nothing is written)."""
    if out is None:
        return None
    target = ensure_file_target(out, "identified checkpoint")
    if Path(target).resolve() == Path(checkpoint).resolve():
        raise OutputError(f"{target}: the identified checkpoint must not replace its source {checkpoint}")
    return target


def _load_networks(
    checkpoint: str | os.PathLike, paths: list[str] | None, overrides: list[str] | None
) -> tuple[_NNController, dict, ExperimentConfig]:
    """The checkpoint's learning controller (adaptation on), the checkpoint and its config with
    ``overrides`` and, if given, ``paths`` as ``identify.paths``."""
    controller, ckpt, cfg = load_controller(checkpoint, adapt=True, overrides=overrides)
    if cfg.controller.type == "lagrangian":
        raise CheckpointError(f"{checkpoint}: a lagrangian controller has no networks to identify")
    assert isinstance(controller, _NNController)  # built from cfg: not lagrangian, so one with networks
    if paths is not None:
        data = config_to_dict(cfg)
        data["identify"]["paths"] = list(paths)
        cfg = config_from_dict(data, f"{checkpoint} with --paths")
    return controller, ckpt, cfg


def _logged_experiments(controller: _NNController, cfg: ExperimentConfig) -> list[Experiment]:
    """One experiment per path of ``identify.paths``, each path validated (IK, limits, singularities),
    after the memory of the logs is checked: everything before the first run."""
    spec = cfg.identify
    B, n, N2 = controller.batch_size, controller.n_dof, controller.networks.n_hidden
    steps = int(round(spec.seconds / cfg.plant.control_period)) * len(spec.paths)
    check_memory(  # the logs, then their torch copies with M̂x, B̂x per row (~3x)
        4 * steps * B * (4 * n + 12 + 6 * n + 72 + 4 * N2) * 8,
        f"identify: {len(spec.paths)} logged runs of {spec.seconds:g} s for {B} robots",
    )
    experiments = []
    for shape in spec.paths:  # every path validated (IK, limits, singularities) before any run
        run_cfg = copy.deepcopy(cfg)
        run_cfg.trajectory.shape = shape
        run_cfg.warmup.seconds = spec.seconds
        experiments.append(Experiment(run_cfg, controller))
    return experiments


def _logged_runs(
    controller: _NNController,
    spec: IdentifyConfig,
    experiments: list[Experiment],
    progress_factory: Callable[[str, int, int], Callable | None] | None,
    report: Callable[[str], None] | None,
) -> tuple[list[IdentificationLog], dict[str, RunMetrics]]:
    """The logged run of each path, every one from the warm-up's weights (restored after the last);
    a run that diverges is a :class:`DivergenceError`."""
    saved = {k: v.clone() for k, v in controller.state_dict().items()}
    logs: list[IdentificationLog] = []
    runs: dict[str, RunMetrics] = {}
    for i, (shape, exp) in enumerate(zip(spec.paths, experiments, strict=True)):
        controller.load_state_dict(saved)  # every logged run starts from the warm-up's weights
        progress = progress_factory(shape, i, len(spec.paths)) if progress_factory else None
        metrics, lg = record_run(exp, spec.seconds, shape, progress)
        runs[shape] = metrics
        if report:
            report(
                f"identify: logged {shape}: {spec.seconds:g} s, max |e_pos| {metrics.max_pos_mm:.2f} mm, "
                f"saturated {100 * metrics.saturation_fraction:.2f} %, {metrics.status}"
            )
        if metrics.status != "ok":
            raise DivergenceError(f"the logged {shape} run {metrics.status}: {metrics.message} (nothing written)")
        logs.append(lg)
    controller.load_state_dict(saved)
    return logs, runs


_Layers = dict[str, tuple[torch.Tensor, torch.Tensor]]  # network ("g", "tau") -> (W, V)


def _refit(
    controller: _NNController, cfg: ExperimentConfig, logs: list[IdentificationLog], kept: dict[str, torch.Tensor]
) -> tuple[_Layers, FitReport]:
    """New hidden layers for ĝx and τ̂x and their output layers fitted to the logs, with the warm-up's
    M̂x and B̂x ``kept``: ``({"g": (W_g, V_g), "tau": (W_τ, V_τ)}, report)``."""
    spec = cfg.identify
    B, n, N2 = controller.batch_size, controller.n_dof, controller.networks.n_hidden
    V_g, V_tau = identification_features(n, N2, B, spec, torch.float64)
    terms = controller.networks
    Phi_g, Phi_tau, Y, Phi_tau0 = regression_rows(
        logs,
        {k: v.double().cpu() for k, v in kept.items()},
        V_g,
        V_tau,
        slope=terms.slope,
        task_velocity_scale=terms.task_velocity_scale,
        joint_velocity_scale=terms.joint_velocity_scale,
        spec=spec,
    )
    W_g, W_tau, fit = refit_output_layers(
        Phi_g, Phi_tau, Y, Phi_tau0, ridge=spec.ridge, constraint_weight=spec.constraint_weight
    )
    return {"g": (W_g, V_g), "tau": (W_tau, V_tau)}, fit


def _bound_warnings(fit: FitReport, cfg: ExperimentConfig, layers: _Layers, B: int) -> None:
    """A warning in ``fit`` for each refitted layer whose norm exceeds its bound of eq. (61)."""
    gains = cfg.network_spec().gains
    for t, (W, V) in layers.items():
        for name, X, bound in (("W", W, gains[t].W_bound), ("V", V, gains[t].V_bound)):
            limit = torch.as_tensor(bound, dtype=torch.float64).expand(B)
            over = torch.nonzero(X.flatten(1).norm(dim=1) > limit).flatten().tolist()
            if over:
                fit.warnings.append(
                    f"|{name}_{t}| of the identified network exceeds networks.{t}.{name}_bound for robots "
                    f"{over[:8]}: adapting from these weights, eq. (61) stops (or, with bound_mode projection, "
                    f"rescales) {name}_{t} at once (raise the bound, or identify.ridge)"
                )


def _install(controller: _NNController, layers: _Layers) -> None:
    """The refitted layers into the controller's ĝx and τ̂x networks; the controller reset."""
    with torch.no_grad():
        for t, (W, V) in layers.items():
            net = controller.networks.net(t)
            net.V.copy_(V.to(net.V))
            net.W.copy_(W.to(net.W))
    controller.reset()


def save_identified(out: str | os.PathLike, result: IdentifyResult, source_ckpt: dict) -> Path:
    """Write the identified controller as a checkpoint (atomic), with its fit under ``identification``."""
    ident = {**result.summary(), "source_pass_index": int(source_ckpt["pass_index"])}
    return save_checkpoint(
        out,
        result.controller,
        result.config,
        int(source_ckpt["pass_index"]),
        int(source_ckpt.get("passes") or source_ckpt["pass_index"] + 1),
        list(source_ckpt.get("metrics") or []),
        source_ckpt.get("plant_rng"),
        identification=ident,  # plain data: RunMetrics.to_dict, FitReport.to_dict, config_to_dict
    )
