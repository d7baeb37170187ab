"""The paper's figures for one run, as PNG files (matplotlib, no display needed).

* ``fig4_path_xy.png``: desired and actual tool path in the base XY plane (paper Fig. 4);
* ``fig5_position_error.png``: ‖e_pos‖ [mm] against time (Fig. 5);
* ``fig6_orientation_error.png``: ‖e_ori‖ [deg] against time (Fig. 6);
* ``fig7_8_weight_norms.png``: ‖Ŵ_p‖ and ‖V̂_p‖ for p = M, B, g, τ against time (Figs. 7-8).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from torch_nnosc._io import atomic_write
from torch_nnosc.workflow.experiment import RunRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["save_run_figures"]

_TERM_LABELS = {"M": r"$\hat M_x$", "B": r"$\hat B_x$", "g": r"$\hat g_x$", "tau": r"$\hat\tau_x$"}
# ĝx and τ̂x coincide while their hidden layers are still identical (zero initial V): dash one
_TERM_STYLES = {"M": "-", "B": "-", "g": "--", "tau": ":"}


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


def _save(fig: Figure, path: Path, plt: ModuleType) -> Path:
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=110, format="png"))
    plt.close(fig)
    return path
