"""The paper's figures for one run, as PNG files (matplotlib, no display needed).

* ``fig4_path_xy.png``: desired and actual tool path in the base XY plane (paper Fig. 4);
* ``fig5_position_error.png``: ‖e_pos‖ [mm] against time (Fig. 5);
* ``fig6_orientation_error.png``: ‖e_ori‖ [deg] against time (Fig. 6);
* ``fig7_8_weight_norms.png``: ‖Ŵ_p‖ and ‖V̂_p‖ for p = M, B, g, τ against time (Figs. 7-8).

And those of an online run (:func:`save_online_figures`): ``online_error.png``,
``online_torque.png``, ``online_timing.png``.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from torch_nnosc._io import atomic_write
from torch_nnosc.hardware.loop import OnlineResult
from torch_nnosc.hardware.motion import Phase
from torch_nnosc.workflow.experiment import RunRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["save_run_figures", "save_online_figures", "save_replay_figure"]

_TERM_LABELS = {"M": r"$\hat M_x$", "B": r"$\hat B_x$", "g": r"$\hat g_x$", "tau": r"$\hat\tau_x$"}
# ĝx and τ̂x coincide while their hidden layers are still identical (zero initial V): dash one
_TERM_STYLES = {"M": "-", "B": "-", "g": "--", "tau": ":"}


# every figure file a command may write, for the check of its outputs before any work
RUN_FIGURES = ("fig4_path_xy.png", "fig5_position_error.png", "fig6_orientation_error.png", "fig7_8_weight_norms.png")
ONLINE_FIGURES = ("online_error.png", "online_torque.png", "online_timing.png")
REPLAY_FIGURE = "replay_torque.png"


def _pyplot() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_run_figures(record: RunRecord, out_dir: str | Path, title: str) -> list[Path]:
    """Write the figures of ``record`` (robot 0) into ``out_dir``; return their paths."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = int(round(record.metrics.seconds / (record.t[1] - record.t[0]))) if len(record.t) > 1 else 0
    t = record.t[:n]
    paths = []

    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    ax.plot(record.p_desired[:n, 0] * 1e3, record.p_desired[:n, 1] * 1e3, "k--", lw=1.5, label="desired $x_d$")
    ax.plot(
        record.p_actual[:n, 0, 0] * 1e3, record.p_actual[:n, 0, 1] * 1e3, color="tab:blue", lw=0.8, label="actual $x$"
    )
    ax.set_xlabel("base x [mm]")
    ax.set_ylabel("base y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Tool path in the XY plane (cf. paper Fig. 4)\n{title}", fontsize=10)
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "fig4_path_xy.png", plt))

    for key, series, unit, fig_no, name in (
        ("pos", record.e_pos[:n, 0] * 1e3, "mm", 5, "position"),
        ("ori", np.degrees(record.e_ori[:n, 0]), "deg", 6, "orientation"),
    ):
        fig, ax = plt.subplots(figsize=(8.0, 3.6))
        ax.plot(
            t, series, lw=0.8, color="tab:red" if key == "pos" else "tab:purple", label=rf"$\|e_{{\mathrm{{{key}}}}}\|$"
        )
        peak = float(np.max(series)) if len(series) else math.nan
        ax.axhline(peak, color="gray", ls=":", lw=1, label=f"max {peak:.3g} {unit}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(rf"$\|e_{{\mathrm{{{key}}}}}\|$ [{unit}]")
        ax.set_title(f"Tracking error, {name} (cf. paper Fig. {fig_no}) — {title}", fontsize=10)
        ax.set_xlim(0, max(float(t[-1]) if len(t) else 1.0, 1e-3))
        ax.set_ylim(bottom=0)
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
        fname = "fig5_position_error.png" if key == "pos" else "fig6_orientation_error.png"
        paths.append(_save(fig, out / fname, plt))

    if record.weight_norms:
        m = int(np.searchsorted(record.stride_t, record.metrics.seconds, side="left"))
        fig, axes = plt.subplots(1, 2, figsize=(11.0, 3.8), sharex=True)
        for ax, prefix, label in ((axes[0], "W", r"$\|\hat W_p\|$"), (axes[1], "V", r"$\|\hat V_p\|$")):
            for term, tex in _TERM_LABELS.items():
                ax.plot(
                    record.stride_t[:m],
                    record.weight_norms[f"{prefix}_{term}"][:m, 0],
                    lw=1.2,
                    ls=_TERM_STYLES[term],
                    label=f"{tex}",
                )
            ax.set_xlabel("time [s]")
            ax.set_ylabel(f"{label} (Frobenius)")
            ax.set_yscale("symlog", linthresh=1e-3)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right", fontsize=8)
        axes[0].set_title("Output-layer weight norms (cf. paper Figs. 7-8)", fontsize=10)
        axes[1].set_title(f"Hidden-layer weight norms — {title}", fontsize=10)
        paths.append(_save(fig, out / "fig7_8_weight_norms.png", plt))
    return paths


def save_online_figures(result: OnlineResult, out_dir: str | Path, title: str) -> list[Path]:
    """``online_error.png`` (‖e_pos‖ and the phases), ``online_torque.png`` (torques sent) and
    ``online_timing.png`` (per-tick compute and period histograms)."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    paths: list[Path] = []
    if result.ticks == 0:
        return paths
    t = np.arange(result.ticks) / result.rate_hz
    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    ax.plot(t, result.e_pos * 1e3, lw=0.7)
    for phase, color in ((Phase.MOVE, "tab:orange"), (Phase.STOP, "tab:green"), (Phase.FALLBACK, "tab:red")):
        rows = np.flatnonzero(result.phase == phase)
        if len(rows):
            ax.axvspan(t[rows[0]], t[rows[-1]], color=color, alpha=0.12, label=Phase.NAMES[phase])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("‖e_pos‖ [mm]")
    ax.set_title(f"Position error — {title}", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out_dir / "online_error.png", plt))

    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    ax.plot(t, result.tau_sent, lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("torque sent [N m]")
    ax.set_title(f"Joint torques after the safety layer — {title}", fontsize=10)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out_dir / "online_torque.png", plt))

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.4))
    # the recording has no latency column: its replay shows the two parts before the write
    lat = result.compute.get("latency", result.compute["controller"] + result.compute["safety"]) * 1e6
    axes[0].hist(lat, bins=100, log=True)
    axes[0].set_xlabel("read-to-write latency [µs]")
    axes[0].set_ylabel("ticks")
    axes[1].hist(result.period[1:] * 1e3, bins=100, log=True, color="tab:gray")
    axes[1].set_xlabel("period reported by the robot [ms]")
    fig.suptitle(f"Per-tick timing — {title}", fontsize=10)
    paths.append(_save(fig, out_dir / "online_timing.png", plt))
    return paths


def save_replay_figure(cols: dict[str, np.ndarray], replayed: np.ndarray, out: Path, title: str) -> Path:
    """``replay_torque.png``: the recorded torques ``cols["tau_controller"] (N, n)`` and their
    difference from the ``replayed (N, n)`` [N m], against the robot's time."""
    plt = _pyplot()
    t = cols["t"] - cols["t"][0] if len(cols["t"]) else cols["t"]
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    axes[0].plot(t, cols["tau_controller"], lw=0.6)
    axes[0].set_ylabel("recorded τ [N m]")
    axes[1].plot(t, np.abs(replayed - cols["tau_controller"]), lw=0.6)
    axes[1].set_ylabel("|replayed − recorded| [N m]")
    axes[1].set_xlabel("robot time [s]")
    axes[0].set_title(title, fontsize=10)
    return _save(fig, out / "replay_torque.png", plt)


def _save(fig: Figure, path: Path, plt: ModuleType) -> Path:
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=110, format="png"))
    plt.close(fig)
    return path
