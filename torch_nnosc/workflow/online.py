"""``nnosc run`` as a library call: a checkpoint's controller on a robot.

:func:`run_online_checkpoint` checks everything it can before it connects (the outputs, the
checkpoint, that its arm is the robot's arm and agrees on gravity, the trajectory, the loop
thread's settings), then plans the motion from the robot's pose, builds the step, runs
:func:`~torch_nnosc.hardware.loop.run_online` with the config's safety layer and a flight
recorder, and writes ``metrics.json``, the figures and TensorBoard scalars. The replay of its
recording is :mod:`torch_nnosc.workflow.replay`.
"""

from __future__ import annotations

import datetime
import importlib.util
import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torch_nnosc._io import atomic_write_json, claim_outputs, ensure_dir, ensure_file_target
from torch_nnosc.control.controllers import TaskSpaceController
from torch_nnosc.control.trajectory import Trajectory
from torch_nnosc.errors import CheckpointError, ConfigError, OutputError
from torch_nnosc.hardware.connect import RobotURL, connect, parse_url, url_description
from torch_nnosc.hardware.interface import RobotInterface
from torch_nnosc.hardware.loop import OnlineResult, check_loop_thread, run_online
from torch_nnosc.hardware.motion import MotionPlan, Phase, plan_motion
from torch_nnosc.hardware.recorder import FlightRecorder
from torch_nnosc.hardware.safety import Flag, SafetyLayer, flag_names
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import RobotDescription
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_trajectory
from torch_nnosc.workflow.checkpoint import LoadedController, file_sha256, load_controller
from torch_nnosc.workflow.config import ExperimentConfig, config_to_dict
from torch_nnosc.workflow.plots import ONLINE_FIGURES, save_online_figures

__all__ = ["OnlineReport", "run_online_checkpoint", "arms_differ"]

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


def _outputs(
    checkpoint: Path, out_dir: str | os.PathLike | None, record: str | os.PathLike | None, overwrite: bool = False
):
    """The output folder and recording path, checked before any work: no input replaced, no earlier
    run's metrics or figures unless ``overwrite``, and never a recording."""
    if out_dir is None:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = checkpoint.parent / f"online-{stamp}"
    else:
        out = Path(out_dir)
    recording = Path(record) if record is not None else out / _RECORDING
    if record is not None:
        ensure_file_target(recording, "--record file")
    writes = {f"{name} in --out": out / name for name in ("metrics.json", *ONLINE_FIGURES)}
    inputs = {"--checkpoint": checkpoint}
    claim_outputs("nnosc run", inputs, writes, overwrite=overwrite)  # an earlier run's metrics and figures
    claim_outputs("nnosc run", inputs, {"recording": recording}, overwrite=True)  # an input, or a recording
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
    overwrite: bool = False,
) -> OnlineReport:
    """Run the checkpoint's controller on the robot at ``url`` (``franka://HOST`` or ``sim://``).

    Args:
        robot: ``--robot``: must name the checkpoint's arm (refused otherwise).
        seconds: tracking time (default ``online.seconds``).
        out_dir: where ``metrics.json``, the figures, TensorBoard and (by default) the recording go;
            default ``<checkpoint folder>/online-<UTC time>``.
        record: the recording's path (default ``<out_dir>/recording.arrows``).
        adapt: adapt the weights online (``--no-adapt``: frozen).
        overrides: ``KEY=VALUE`` of the saved config (``safety.*``, ``online.*``, gains); kept in the
            recording, so that its replay rebuilds the same controller.
        overwrite: replace an earlier run's ``metrics.json`` and figures in ``out_dir`` (a recording
            is never replaced).

    Raises (before connecting): :class:`CheckpointError` (a checkpoint of another arm, or of an
    arm with the other gravity convention), :class:`ConfigError`, :class:`OutputError`,
    :class:`~torch_nnosc.errors.TrajectoryError`; while connecting,
    :class:`~torch_nnosc.errors.RobotError`. Trips, a lost robot and Ctrl-C during the run are
    not raised: the report's ``result.status`` says (the CLI maps it to its exit code).
    """
    ckpt_path = Path(checkpoint)
    parsed = _parsed_url(url)
    out, recording = _outputs(ckpt_path, out_dir, record, overwrite)
    loaded = load_controller(ckpt_path, batch_size=1, adapt=adapt, overrides=overrides, model_file=robot)
    arm = _robot_arm(parsed, url, loaded.controller, ckpt_path)
    cfg = loaded.config
    seconds = _seconds(cfg.online.seconds if seconds is None else seconds)
    kin = Kinematics(loaded.controller.robot)
    trajectory, _ = build_trajectory(cfg, kin, seconds)
    check_loop_thread(cfg.online.cpu, cfg.online.priority)  # tried and undone, before connecting
    ensure_dir(out)
    plant = {k: v for k, v in cfg.plant.plant_kwargs().items() if k not in ("control_period", "nthread")}
    o = cfg.online
    with connect(parsed, arm, realtime=o.realtime, rate_hz=1.0 / cfg.plant.control_period, **plant) as bot:
        plan, layer = _bring_up(bot, loaded.controller, kin, trajectory, cfg, seconds)
        meta = _metadata(ckpt_path, url, loaded, adapt, seconds, overrides)
        recorder = FlightRecorder(recording, n_joints=bot.n_joints, metadata=meta)
        result = run_online(
            loaded.controller, bot, plan, layer, recorder, cpu=o.cpu, priority=o.priority, spin_us=o.spin_us
        )
    metrics = _metrics(result, cfg, ckpt_path, url, recording, seconds)
    atomic_write_json(out / "metrics.json", metrics)
    figures = save_online_figures(result, out, f"{cfg.name} on {url}")
    if cfg.logging.tensorboard if tensorboard is None else tensorboard:
        _tensorboard(out / "tb", metrics)
    return OnlineReport(result, metrics, out, recording, figures)


def _parsed_url(url: str) -> RobotURL:
    parsed = parse_url(url)
    if parsed.scheme == "franka" and importlib.util.find_spec("pylibfranka") is None:
        raise ConfigError(f"{url}: driving a Franka needs pylibfranka: pip install torch-nnosc[franka]")
    return parsed


def _seconds(seconds: object) -> float:
    if (
        isinstance(seconds, bool)
        or not isinstance(seconds, (int, float))
        or not (math.isfinite(seconds) and seconds > 0)
    ):
        raise ConfigError(f"--seconds must be a positive number, got {seconds!r}")
    return float(seconds)


def _robot_arm(parsed: RobotURL, url: str, controller: TaskSpaceController, ckpt_path: Path) -> RobotDescription:
    """The robot's arm, which must be the checkpoint's: the same kinematics, the same gravity convention."""
    arm = url_description(parsed, controller.robot)
    why = arms_differ(controller.robot, arm)
    if why is not None:
        raise CheckpointError(
            f"{ckpt_path} holds a controller for {controller.robot.name}, the robot at {url} is "
            f"{arm.name}: {why}; train one for it (nnosc train --robot {arm.name})"
        )
    if controller.robot.gravity_compensated != arm.gravity_compensated:  # the model fact: one source
        says = {True: "adds gravity itself", False: "does not add gravity itself"}
        raise CheckpointError(
            f"{ckpt_path} holds a controller for an arm that {says[controller.robot.gravity_compensated]} "
            f"(its model's gravity_compensated fact); the robot at {url} {says[arm.gravity_compensated]}: "
            "train on a model that says what the robot does"
        )
    return arm


def _bring_up(
    bot: RobotInterface,
    controller: TaskSpaceController,
    kin: Kinematics,
    trajectory: Trajectory,
    cfg: ExperimentConfig,
    seconds: float,
) -> tuple[MotionPlan, SafetyLayer]:
    """Plan the motion from the robot's pose, build the safety layer, build the step (so that the
    recording says which step path ran)."""
    if abs(bot.period - controller.dt) > 1e-12:
        raise ConfigError(f"the controller steps dt = {controller.dt} s, the robot ticks every {bot.period} s")
    o, spec = cfg.online, cfg.safety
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
    box = (plan.p.min(axis=0) - spec.workspace_margin, plan.p.max(axis=0) + spec.workspace_margin)
    layer = SafetyLayer(
        spec,
        torque_limits=bot.torque_limits,
        joint_limits=bot.description.joint_limits,
        period=bot.period,
        gravity_compensated=bot.gravity_compensated,
        workspace=box,
    )
    first = TaskTarget(*(torch.as_tensor(x[:1]) for x in (plan.p, plan.R, plan.xd_dot, plan.xd_ddot)))
    controller.prepare(q0, first)
    return plan, layer


def _metadata(
    ckpt_path: Path, url: str, loaded: LoadedController, adapt: bool, seconds: float, overrides: list[str] | None
) -> dict:
    """What the recording carries of its run: enough to rebuild the same controller (replay)."""
    from torch_nnosc import __version__

    controller, cfg = loaded.controller, loaded.config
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
        "overrides": list(overrides or []),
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
        "late_ticks": int(np.count_nonzero(result.period[1:] > cfg.safety.late_factor / result.rate_hz)),
        "client_late_ticks": result.client_late_ticks,
        "safety_flags_seen": flag_names(int(flags)),
        "rate_limited_share": float(np.mean((result.flags & Flag.RATE_LIMITED) != 0)) if result.ticks else 0.0,
        "clamped_share": float(np.mean((result.flags & Flag.CLAMPED) != 0)) if result.ticks else 0.0,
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
