"""``nnosc replay`` as a library call: a checkpoint's controller re-run on a flight recording.

The recording holds, for every tick, the joint positions the controller was given, the target, and
the torque it computed (NaN where it was not called: after a trip). :func:`replay` rebuilds the
same controller — the recorded checkpoint (by SHA-256), the recorded overrides, adaptation setting
and step path, so the same configuration to the key — feeds it the recorded inputs in order and
compares its torques with the recorded ones: the step is deterministic, so on the same machine,
dtype and step path the largest difference is 0. It writes the run's figures from the recording.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torch_nnosc._io import claim_outputs, ensure_dir
from torch_nnosc.errors import CheckpointError
from torch_nnosc.hardware.loop import OnlineResult
from torch_nnosc.hardware.recorder import Recording, read_recording
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.checkpoint import file_sha256, load_controller
from torch_nnosc.workflow.config import config_to_dict
from torch_nnosc.workflow.plots import ONLINE_FIGURES, REPLAY_FIGURE, save_online_figures, save_replay_figure

__all__ = ["ReplayReport", "replay"]


@dataclass
class ReplayReport:
    """``max_abs_diff [N m]``: the largest |τ_replayed − τ_recorded| over the ticks the controller ran."""

    max_abs_diff: float
    ticks: int
    ticks_compared: int
    complete: bool
    metadata: dict[str, Any]
    out_dir: Path | None = None
    figures: list[Path] = field(default_factory=list)


def _check_checkpoint(recording: str | os.PathLike, ckpt_path: Path, meta: dict) -> None:
    digest = file_sha256(ckpt_path) if ckpt_path.is_file() else None
    if digest is not None and digest != meta.get("checkpoint_sha256"):
        raise CheckpointError(
            f"{ckpt_path} is not the checkpoint {recording} was recorded with "
            f"(sha256 {digest[:12]} against {str(meta.get('checkpoint_sha256'))[:12]})"
        )


def _out_folder(recording: Path, ckpt_path: Path, out_dir: str | os.PathLike | None, overwrite: bool) -> Path:
    """``out_dir``, else ``<recording>-replay`` beside it; an earlier replay's figures there are
    replaced only with ``overwrite``, the recording and the checkpoint never."""
    out = Path(out_dir) if out_dir is not None else recording.with_name(recording.stem + "-replay")
    writes = {f"{name} in --out": out / name for name in (*ONLINE_FIGURES, REPLAY_FIGURE)}
    claim_outputs("nnosc replay", {"recording": recording, "--checkpoint": ckpt_path}, writes, overwrite=overwrite)
    return out


def _replayed_torques(controller, cols: dict[str, np.ndarray], ran: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The controller's torques ``(N, n)`` and tool positions ``(N, 3)`` on the recorded inputs
    (NaN where it did not run), in the recorded order."""
    dtype = controller.dtype
    q_all = torch.as_tensor(cols["q"], dtype=dtype)
    targets = [
        torch.as_tensor(cols["p_d"], dtype=dtype),
        torch.as_tensor(cols["R_d"], dtype=dtype).reshape(-1, 3, 3),
        torch.as_tensor(cols["xd_dot"], dtype=dtype),
        torch.as_tensor(cols["xd_ddot"], dtype=dtype),
    ]
    p_cols = controller.signal_columns("p")
    tau = np.full_like(cols["tau_controller"], math.nan)
    p = np.full((len(ran), 3), math.nan)
    for k in np.flatnonzero(ran):
        target = TaskTarget(*(x[k : k + 1].contiguous() for x in targets))
        tau[k] = controller.step_tensor(q_all[k : k + 1].contiguous(), target).double().numpy()[0]
        p[k] = controller.last_packed.double().numpy()[0, p_cols]
    return tau, p


def _as_result(rec: Recording, p: np.ndarray) -> OnlineResult:
    """The recording as the loop's result, for the run's figures."""
    c = rec.columns
    rate = 1.0 / float(np.median(c["period"][1:])) if rec.n_rows > 2 else 1000.0
    return OnlineResult(
        status="replayed",
        ticks=rec.n_rows,
        rate_hz=rate,
        trip=None,
        error=None,
        phase=c["phase"],
        t=c["t"],
        p=p,
        p_d=c["p_d"],
        tau_sent=c["tau_sent"],
        flags=c["safety_flags"],
        period=c["period"],
        compute={
            "controller": c["compute_controller"],
            "safety": c["compute_safety"],
            "recorder": c["compute_recorder"],
        },
    )


def replay(
    recording: str | os.PathLike,
    checkpoint: str | os.PathLike,
    *,
    out_dir: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> ReplayReport:
    """Re-run the checkpoint's controller on a recording's ``q`` and targets, tick by tick; compare
    its torques with the recorded ones; write the run's figures and ``replay_torque.png`` into
    ``out_dir`` (default ``<recording>-replay`` beside the recording; an earlier replay's figures
    there are replaced only with ``overwrite``).

    Raises :class:`CheckpointError` when the checkpoint is not the recorded one (its SHA-256), or
    rebuilds another configuration than the recorded one.
    """
    rec = read_recording(recording)
    meta = rec.metadata
    ckpt_path = Path(checkpoint)
    _check_checkpoint(recording, ckpt_path, meta)
    out = _out_folder(Path(recording), ckpt_path, out_dir, overwrite)
    loaded = load_controller(
        ckpt_path,
        batch_size=1,
        adapt=bool(meta.get("adapt", True)),
        compile=meta.get("compiled"),
        overrides=list(meta.get("overrides") or []),
    )
    if "config" in meta and config_to_dict(loaded.config) != meta["config"]:
        raise CheckpointError(f"{ckpt_path} with the recorded overrides does not give the config {recording} ran")
    cols = rec.columns
    ran = np.isfinite(cols["tau_controller"]).all(axis=1)
    replayed, p = _replayed_torques(loaded.controller, cols, ran)
    diff = np.abs(replayed[ran] - cols["tau_controller"][ran])
    report = ReplayReport(
        max_abs_diff=float(diff.max()) if diff.size else 0.0,
        ticks=rec.n_rows,
        ticks_compared=int(np.count_nonzero(ran)),
        complete=rec.complete,
        metadata=meta,
        out_dir=ensure_dir(out),
    )
    title = f"replay of {Path(recording).name}"
    report.figures = save_online_figures(_as_result(rec, p), out, title)
    report.figures.append(save_replay_figure(cols, replayed, out, title))
    return report
