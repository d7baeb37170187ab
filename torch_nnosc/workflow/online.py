"""``nnosc run`` and ``nnosc replay`` as library calls: a checkpoint's controller on a robot, and
the same controller re-run on a recording.

:func:`run_online_checkpoint` checks everything it can before it connects (the outputs, the
checkpoint, that its arm is the robot's arm and agrees on gravity, the trajectory), then plans
the motion from the robot's pose, runs :func:`~torch_nnosc.hardware.loop.run_online` with the
config's safety layer and a flight recorder, and writes ``metrics.json``, the figures and
TensorBoard scalars. :func:`replay` feeds a recording's ``q`` and targets to the checkpoint's
controller and reports the largest difference from the recorded torques (0 on the same
machine, dtype and step path: the step is deterministic).
"""

from __future__ import annotations

import datetime
import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torch_nnosc._io import atomic_write_json, ensure_dir, refuse_replacing_inputs
from torch_nnosc.errors import CheckpointError, ConfigError, OutputError
from torch_nnosc.hardware.connect import connect, parse_url, url_description
from torch_nnosc.hardware.loop import OnlineResult, run_online
from torch_nnosc.hardware.motion import Phase, plan_motion
from torch_nnosc.hardware.recorder import FlightRecorder, read_recording
from torch_nnosc.hardware.safety import SafetyLayer, flag_names
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import RobotDescription
from torch_nnosc.workflow.build import build_trajectory
from torch_nnosc.workflow.checkpoint import check_robot_argument, file_sha256, load_controller
from torch_nnosc.workflow.config import ExperimentConfig, config_to_dict

__all__ = ["OnlineReport", "ReplayReport", "run_online_checkpoint", "replay", "arms_differ"]

_RECORDING = "recording.arrows"


@dataclass
class OnlineReport:
    """What :func:`run_online_checkpoint` did: the loop's result, the metrics written, the files."""

    result: OnlineResult
    metrics: dict[str, Any]
    out_dir: Path
    recording: Path | None
    figures: list[Path] = field(default_factory=list)


def arms_differ(a: RobotDescription, b: RobotDescription, tol: float = 1e-9) -> str | None:
    """Why two descriptions are not the same arm kinematically (joint count, frames, axes, tool), or None."""
    if a.n_dof != b.n_dof:
        return f"{a.n_dof} joints against {b.n_dof}"
    for i, (la, lb) in enumerate(zip(a.links, b.links, strict=True)):
        for name in ("pos", "quat", "axis"):
            if not np.allclose(getattr(la, name), getattr(lb, name), atol=tol, rtol=0):
                return f"joint {i + 1} ({la.joint}): its {name} differs"
    if not (np.allclose(a.ee_pos, b.ee_pos, atol=tol, rtol=0) and np.allclose(a.ee_quat, b.ee_quat, atol=tol, rtol=0)):
        return "the tool frame differs"
    return None


def _trained_with_gravity_compensation(cfg: ExperimentConfig, robot: RobotDescription) -> bool:
    g = cfg.plant.gravity_compensated
    return robot.gravity_compensated if g is None else bool(g)


def _outputs(checkpoint: Path, out_dir: str | os.PathLike | None, record: str | os.PathLike | None):
    """The output folder and recording path, checked before any work: nothing replaced."""
    if out_dir is None:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = checkpoint.parent / f"online-{stamp}"
    else:
        out = Path(out_dir)
    recording = Path(record) if record is not None else out / _RECORDING
    refuse_replacing_inputs(
        {"--checkpoint": checkpoint}, {"metrics.json in --out": out / "metrics.json", "recording": recording}
    )
    if (out / "metrics.json").exists():
        raise OutputError(f"--out {out} holds another run's metrics.json: choose a new folder")
    if recording.exists():
        raise OutputError(f"recording {recording} exists: a recording is never replaced; choose another path")
    return out, recording


def run_online_checkpoint(
    checkpoint: str | os.PathLike,
    url: str,
    *,
    robot: str | None = None,
    seconds: float | None = None,
    out_dir: str | os.PathLike | None = None,
    record: str | os.PathLike | None = None,
    adapt: bool = True,
    overrides: list[str] | None = None,
    tensorboard: bool | None = None,
) -> OnlineReport:
    """Run the checkpoint's controller on the robot at ``url`` (``franka://HOST`` or ``sim://``).

    Args:
        robot: ``--robot``: must name the checkpoint's arm (refused otherwise).
        seconds: tracking time (default ``online.seconds``).
        out_dir: where ``metrics.json``, the figures, TensorBoard and (by default) the recording go;
            default ``<checkpoint folder>/online-<UTC time>``.
        record: the recording's path (default ``<out_dir>/recording.arrows``).
        adapt: adapt the weights online (``--no-adapt``: frozen).
        overrides: ``KEY=VALUE`` of the saved config (``safety.*``, ``online.*``, gains).

    Raises (before connecting): :class:`CheckpointError` (a checkpoint of another arm, or trained
    with the other gravity convention), :class:`ConfigError`, :class:`OutputError`,
    :class:`~torch_nnosc.errors.TrajectoryError`; while connecting,
    :class:`~torch_nnosc.errors.RobotError`. Trips, a lost robot and Ctrl-C during the run are
    not raised: the report's ``result.status`` says (the CLI maps it to its exit code).
    """
    ckpt_path = Path(checkpoint)
    parsed = parse_url(url)
    out, recording = _outputs(ckpt_path, out_dir, record)
    loaded = load_controller(ckpt_path, batch_size=1, adapt=adapt, overrides=overrides)
    controller, ckpt, cfg = loaded
    if robot is not None:
        check_robot_argument(ckpt, robot, str(ckpt_path))
    arm = url_description(parsed, controller.robot)
    why = arms_differ(controller.robot, arm)
    if why is not None:
        raise CheckpointError(
            f"{ckpt_path} holds a controller for {controller.robot.name}, the robot at {url} is "
            f"{arm.name}: {why}; train one for it (nnosc train --robot {arm.name})"
        )
    trained_gc = _trained_with_gravity_compensation(cfg, controller.robot)
    robot_gc = True if parsed.scheme == "franka" else trained_gc
    if trained_gc != robot_gc:
        raise CheckpointError(
            f"{ckpt_path} was trained on an arm that {'adds' if trained_gc else 'does not add'} gravity itself; "
            f"the robot at {url} {'does' if robot_gc else 'does not'} (set plant.gravity_compensated and train again)"
        )
    o = cfg.online
    seconds = o.seconds if seconds is None else seconds
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"--seconds must be a positive number, got {seconds!r}")
    kin = Kinematics(controller.robot)
    trajectory, _ = build_trajectory(cfg, kin, seconds)
    safety_spec = cfg.safety_spec()
    ensure_dir(out)
    plant = {k: v for k, v in cfg.plant.plant_kwargs().items() if k not in ("control_period", "nthread")}
    plant["gravity_compensated"] = trained_gc
    with connect(parsed, arm, realtime=o.realtime, rate_hz=1.0 / cfg.plant.control_period, **plant) as bot:
        if abs(bot.period - controller.dt) > 1e-12:
            raise ConfigError(f"the controller steps dt = {controller.dt} s, the robot ticks every {bot.period} s")
        q0 = torch.as_tensor(bot.initial_q(), dtype=torch.float64).unsqueeze(0)
        p0, R0 = kin.forward_kinematics(q0)
        plan = plan_motion(
            (p0[0].numpy(), R0[0].numpy()),
            trajectory,
            seconds=seconds,
            rate_hz=bot.rate_hz,
            hold_seconds=o.hold_seconds,
            move_speed=o.move_speed,
            move_angular_speed=o.move_angular_speed,
            min_move_seconds=o.min_move_seconds,
            stop_seconds=o.stop_seconds,
        )
        margin = safety_spec.workspace_margin
        box = (plan.p.min(axis=0) - margin, plan.p.max(axis=0) + margin)
        layer = SafetyLayer(
            safety_spec,
            torque_limits=bot.torque_limits,
            joint_limits=arm.joint_limits,
            period=bot.period,
            gravity_compensated=bot.gravity_compensated,
            workspace=box,
        )
        meta = _metadata(ckpt_path, url, cfg, controller, adapt, seconds)
        recorder = FlightRecorder(recording, n_joints=bot.n_joints, metadata=meta)
        result = run_online(controller, bot, plan, layer, recorder, cpu=o.cpu, priority=o.priority, spin_us=o.spin_us)
    metrics = _metrics(result, cfg, ckpt_path, url, recording, seconds)
    atomic_write_json(out / "metrics.json", metrics)
    figures = save_online_figures(result, out, f"{cfg.name} on {url}")
    if cfg.logging.tensorboard if tensorboard is None else tensorboard:
        _tensorboard(out / "tb", metrics)
    return OnlineReport(result, metrics, out, recording, figures)


def _metadata(ckpt_path: Path, url: str, cfg: ExperimentConfig, controller, adapt: bool, seconds: float) -> dict:
    from torch_nnosc import __version__

    return {
        "checkpoint": str(ckpt_path),
        "checkpoint_sha256": file_sha256(ckpt_path),
        "url": url,
        "robot": controller.robot.name,
        "controller_type": controller.CONTROLLER_TYPE,
        "dtype": str(controller.dtype).removeprefix("torch."),
        "compiled": bool(controller.compiled),
        "adapt": bool(adapt),
        "seconds": seconds,
        "config": config_to_dict(cfg),
        "torch_nnosc": __version__,
        "torch": torch.__version__,
        "machine": platform.node(),
        "started_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def _metrics(result: OnlineResult, cfg: ExperimentConfig, ckpt: Path, url: str, recording: Path, seconds: float):
    measured = min(cfg.online.measure_seconds, seconds)
    trip = result.trip
    flags = np.bitwise_or.reduce(result.flags) if result.ticks else 0
    out: dict[str, Any] = {
        "status": result.status,
        "url": url,
        "checkpoint": str(ckpt),
        "recording": str(recording),
        "ticks": result.ticks,
        "seconds_tracked": float(np.count_nonzero(result.phase == Phase.TRACK) / result.rate_hz),
        "tracking_last_seconds": measured,
        "tracking": result.tracking(measured),
        "timing_us": result.timing(),
        "late_ticks": int(np.count_nonzero(result.period[1:] > 1.5 / result.rate_hz)),
        "safety_flags_seen": flag_names(int(flags)),
        "rate_limited_share": float(np.mean((result.flags & 2) != 0)) if result.ticks else 0.0,
        "clamped_share": float(np.mean((result.flags & 1) != 0)) if result.ticks else 0.0,
        "trip": None
        if trip is None
        else {"rule": trip.rule, "tick": trip.tick, "message": str(trip), "values": trip.values},
        "error": None if result.error is None else f"{type(result.error).__name__}: {result.error}",
    }
    return out


def _tensorboard(folder: Path, metrics: dict) -> None:
    from torch_nnosc.workflow.logger import TensorBoardLogger

    logger = TensorBoardLogger(folder)
    try:
        values = {}
        for part, stats in metrics["timing_us"].items():
            for key, v in stats.items():
                if key.endswith("_us") and math.isfinite(v):
                    values[f"online/timing/{part}_{key}"] = v
        for key, v in metrics["tracking"].items():
            if math.isfinite(v):
                values[f"online/tracking/{key}"] = v
        logger.scalars(values, 0)
    finally:
        logger.close()


def save_online_figures(result: OnlineResult, out_dir: Path, title: str) -> list[Path]:
    """``online_error.png`` (‖e_pos‖ and the phases), ``online_torque.png`` (torques sent) and
    ``online_timing.png`` (per-tick compute and period histograms)."""
    from torch_nnosc.workflow.plots import _pyplot, _save

    plt = _pyplot()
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
    lat = result.compute["latency"] * 1e6
    axes[0].hist(lat, bins=100, log=True)
    axes[0].set_xlabel("read-to-write latency [µs]")
    axes[0].set_ylabel("ticks")
    axes[1].hist(result.period[1:] * 1e3, bins=100, log=True, color="tab:gray")
    axes[1].set_xlabel("period reported by the robot [ms]")
    fig.suptitle(f"Per-tick timing — {title}", fontsize=10)
    paths.append(_save(fig, out_dir / "online_timing.png", plt))
    return paths


# --- replay ------------------------------------------------------------------------------------
@dataclass
class ReplayReport:
    """``max_abs_diff [N m]``: the largest |τ_replayed − τ_recorded| over the ticks the controller ran."""

    max_abs_diff: float
    ticks: int
    ticks_compared: int
    complete: bool
    metadata: dict[str, Any]
    figures: list[Path] = field(default_factory=list)


def replay(
    recording: str | os.PathLike, checkpoint: str | os.PathLike, *, out_dir: str | os.PathLike | None = None
) -> ReplayReport:
    """Re-run the checkpoint's controller on a recording's ``q`` and targets, tick by tick, with the
    recorded adaptation setting and step path; compare its torques with the recorded ones.

    Raises :class:`CheckpointError` when the checkpoint is not the one recorded (its SHA-256).
    """
    rec = read_recording(recording)
    meta = rec.metadata
    ckpt_path = Path(checkpoint)
    digest = file_sha256(ckpt_path) if ckpt_path.is_file() else None
    if digest is not None and digest != meta.get("checkpoint_sha256"):
        raise CheckpointError(
            f"{ckpt_path} is not the checkpoint {recording} was recorded with "
            f"(sha256 {digest[:12]} against {str(meta.get('checkpoint_sha256'))[:12]})"
        )
    if out_dir is not None:
        refuse_replacing_inputs({"recording": recording, "--checkpoint": ckpt_path}, {"figures": Path(out_dir)})
    loaded = load_controller(ckpt_path, batch_size=1, adapt=bool(meta.get("adapt", True)), compile=meta.get("compiled"))
    controller = loaded.controller
    cols = rec.columns
    ran = np.isfinite(cols["tau_controller"]).all(axis=1)
    dtype = controller.dtype
    q_all = torch.as_tensor(cols["q"], dtype=dtype)
    targets = [
        torch.as_tensor(cols["p_d"], dtype=dtype),
        torch.as_tensor(cols["R_d"], dtype=dtype).reshape(-1, 3, 3),
        torch.as_tensor(cols["xd_dot"], dtype=dtype),
        torch.as_tensor(cols["xd_ddot"], dtype=dtype),
    ]
    from torch_nnosc.model.targets import TaskTarget

    replayed = np.full_like(cols["tau_controller"], math.nan)
    for k in np.flatnonzero(ran):
        target = TaskTarget(*(x[k : k + 1].contiguous() for x in targets))
        tau = controller.step_tensor(q_all[k : k + 1].contiguous(), target)
        replayed[k] = tau.double().numpy()[0]
    diff = np.abs(replayed[ran] - cols["tau_controller"][ran])
    report = ReplayReport(
        max_abs_diff=float(diff.max()) if diff.size else 0.0,
        ticks=rec.n_rows,
        ticks_compared=int(np.count_nonzero(ran)),
        complete=rec.complete,
        metadata=meta,
    )
    if out_dir is not None:
        out = ensure_dir(out_dir)
        report.figures = _replay_figures(cols, replayed, out, f"replay of {Path(recording).name}")
    return report


def _replay_figures(cols: dict[str, np.ndarray], replayed: np.ndarray, out: Path, title: str) -> list[Path]:
    from torch_nnosc.workflow.plots import _pyplot, _save

    plt = _pyplot()
    t = cols["t"] - cols["t"][0] if len(cols["t"]) else cols["t"]
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    axes[0].plot(t, cols["tau_controller"], lw=0.6)
    axes[0].set_ylabel("recorded τ [N m]")
    axes[1].plot(t, np.abs(replayed - cols["tau_controller"]), lw=0.6)
    axes[1].set_ylabel("|replayed − recorded| [N m]")
    axes[1].set_xlabel("robot time [s]")
    axes[0].set_title(title, fontsize=10)
    return [_save(fig, out / "replay_torque.png", plt)]
