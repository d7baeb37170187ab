"""The ``nnosc`` command: warm-up training, evaluation from a checkpoint, identification, Table 1 and a
gain search.

    nnosc train   [--robot R] [--config FILE|PRESET] [--out DIR] [--set KEY=VALUE]... [--resume]
    nnosc eval    --checkpoint PATH [--robot R] [--out DIR] [--set KEY=VALUE]... [--no-adapt] [--json PATH]
    nnosc identify --checkpoint PATH [--out PATH] [--paths circle,figure_eight,sweep] [--set KEY=VALUE]...
    nnosc compare [--robot R] [--passes N] [--seconds S] [--json PATH] [--shape ...] [--size M]
                  [--period S] [--offset X Y Z] [--payload KG] [--payload-at S] [--set KEY=VALUE]...
    nnosc tune    [--robot R] [--config FILE|PRESET] [--trials N] [--batch B] [--storage URL|FILE]
                  [--study NAME] [--out DIR] [--params NAME...] [--range NAME=LOW:HIGH]... [--set KEY=VALUE]...

Exit status: 0 on success, 1 when a run diverged or saturated, 2 for bad input (config, checkpoint, model
file, trajectory, an output that cannot be written: one line on stderr, no traceback), 130 when
interrupted (Ctrl-C; the last good checkpoint stays).

Only the standard library is imported at start-up: ``nnosc --help`` does not load torch.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NamedTuple

from torch_nnosc.choices import ControllerType, EmbeddedRobot, TrajectoryShape, options
from torch_nnosc.cli.ignored import say_ignored_sets
from torch_nnosc.errors import CheckpointError, ConfigError, DivergenceError, NNOSCError

if TYPE_CHECKING:  # imported where used: `nnosc --help` loads neither
    from tqdm import tqdm

    from torch_nnosc.control.controllers import TaskSpaceController
    from torch_nnosc.workflow.config import ExperimentConfig
    from torch_nnosc.workflow.experiment import Experiment, RunMetrics, RunRecord
    from torch_nnosc.workflow.logger import RunLogger

__all__ = ["main"]

log = logging.getLogger("torch_nnosc.cli")
EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _Bar:
    """A tqdm bar per pass: pass index, simulated time and the current position error."""

    def __init__(self, enabled: bool, dt: float):
        self.enabled, self.dt = enabled, dt
        self.bar: tqdm[Any] | None = None

    def factory(self, label: str) -> Callable[[int, int], Callable[[int, int, float], None] | None]:
        def make(i: int, n: int) -> Callable[[int, int, float], None] | None:
            if not self.enabled:
                return None
            from tqdm import tqdm

            self.close()
            desc = f"{label} pass {i + 1}/{n}" if i < n else f"{label} measured run"
            self.bar = bar = tqdm(
                total=None, desc=desc, unit="step", leave=True, dynamic_ncols=True, file=sys.stderr, mininterval=0.5
            )
            last = [0]

            def update(done: int, total: int, err_mm: float) -> None:
                if bar.total is None:
                    bar.total = total
                bar.update(done - last[0])
                last[0] = done
                bar.set_postfix_str(f"t={done * self.dt:6.2f}s |e_pos|={err_mm:6.2f}mm", refresh=False)

            return update

        return make

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _hparams(cfg, phase: str) -> dict:
    from torch_nnosc.workflow.config import config_to_dict

    return {
        "name": cfg.name,
        "phase": phase,
        "robot": config_to_dict(cfg.robot),
        "controller": config_to_dict(cfg.controller),
        "networks": config_to_dict(cfg.networks),
        "plant": config_to_dict(cfg.plant),
        "trajectory": config_to_dict(cfg.trajectory),
        "warmup": config_to_dict(cfg.warmup),
    }


def _compile_note(cfg, args, steps: str = "its control step") -> None:
    """The command's first lines, once its inputs are checked: how the control step will run
    (compiled, or eagerly and why; ``steps``: what it compiles) and the ``--set`` keys it does not read."""
    from torch_nnosc.compiled.kernel import availability

    say_ignored_sets(args)
    if not cfg.controller.compile:  # asked for: nothing to say
        return
    ok, why = availability(cfg.run.device)
    if not ok:
        log.warning("the control step runs eagerly (about 70x slower): %s", why)
    else:
        log.info(
            "%s: compiled ahead of time where this machine has no copy for this arm yet (20-60 s each, once; "
            "then cached; --set controller.compile=false to skip)",
            steps,
        )


def _metrics_line(i, m) -> str:
    after = m.max_pos_mm_after_first_period
    after = f"{after:7.2f}" if after == after else "n/a: the pass is shorter than a trajectory period"
    line = (
        f"pass {i + 1}: max |e_pos| {m.max_pos_mm:7.2f} mm (after 1st period {after}), "
        f"max |e_ori| {m.max_ori_deg:6.3f} deg, rms {m.rms_pos_mm:6.2f} mm, "
        f"saturated {100 * m.saturation_fraction:5.2f} %, {m.status}"
    )
    line += "".join(f"; WARNING: {w}" for w in getattr(m, "warnings", []))
    if m.payload:
        rec = m.payload.get("recovery_s")
        line += f", payload recovery {'none' if rec is None else f'{rec:.2f} s'}"
    return line


def _stability_note(exp) -> None:
    """Proposition 4.1's conditions (79)-(80) along the path, as information (issue: not a refusal)."""
    cfg = exp.cfg
    if cfg.controller.type != "nn_observer":
        return
    from torch_nnosc.control.stability import proposition_4_1

    report = proposition_4_1(exp.controller.robot, exp.path.q, cfg.observer_gains(), cfg.run.batch_size)
    log.info(report.summary())


def _model_inputs(robot: str | None) -> dict[str, str | None]:
    """A ``--robot`` model file and its sidecar, as inputs no output may replace."""
    if robot is None:
        return {}
    from torch_nnosc.model.sidecar import sidecar_path

    return {"--robot model file": robot, "--robot's sidecar": str(sidecar_path(Path(robot)))}


def _friction_note(robot, friction: bool) -> None:
    """The joint friction the simulated arm applies (from its file, sidecar and robot facts), or none."""
    if friction:
        log.info("simulated joint friction of %s: %s", robot.name, robot.friction_summary())
    else:
        log.info("simulated joint friction of %s: none (plant.friction = false)", robot.name)


# --- train --------------------------------------------------------------------------------------
def cmd_train(args) -> int:
    """``nnosc train``: the warm-up passes of a new run, or of the run saved in ``--out`` (``--resume``),
    with a checkpoint after every good pass."""
    from torch_nnosc._io import ensure_dir
    from torch_nnosc.workflow.experiment import Experiment

    run = _resumed_run(args) if args.resume else _new_run(args)
    cfg, out = run.cfg, run.out
    _compile_note(cfg, args)  # the first line: compiled, or eagerly and why
    ensure_dir(out)
    exp = Experiment(cfg, run.controller)
    if run.rng is not None:
        try:
            exp.plant.set_rng_state(run.rng)
        except ConfigError as exc:
            raise CheckpointError(f"{out / 'last.pt'}: plant_rng: {exc}") from None
    if run.start:
        log.info("resuming %s from %s after pass %d of %d", cfg.name, out / "last.pt", run.start, cfg.warmup.passes)
    _stability_note(exp)
    _friction_note(exp.plant.robot, cfg.plant.friction)
    if args.overwrite and not args.resume:  # only now: every check (trajectory, gains, model) has passed
        _clear_previous_run(out)
    logger = _train_logger(cfg, out, run.start * exp.steps_per_pass if run.start else None)
    bar = _Bar(cfg.logging.progress and not args.quiet, cfg.plant.control_period)
    log.info(
        "training %s '%s' on %s: %d passes x %g s -> %s",
        cfg.controller.type,
        cfg.name,
        exp.plant.robot.name,
        cfg.warmup.passes,
        cfg.warmup.seconds,
        out,
    )
    wall0 = time.perf_counter()
    on_pass = _checkpoint_writer(exp, out, run.history, bar, run.start)
    try:
        _graceful_interrupts(args)  # from here Ctrl-C keeps the last good checkpoint and says which it is
        records = exp.warmup(
            start_pass=run.start, logger=logger, on_pass=on_pass, progress_factory=bar.factory(cfg.name)
        )
    except KeyboardInterrupt:
        bar.close()
        logger.close()
        last = out / "last.pt"
        log.error("interrupted; last good checkpoint: %s", last if last.exists() else "none yet")
        return EXIT_INTERRUPTED
    finally:
        bar.close()
    _close_training(logger, cfg, out, run.history, wall0)
    # a saturated pass (checkpoint saved) is not ok either: exit 1, like a diverged one
    return EXIT_OK if all(r.metrics.status == "ok" for r in records) else EXIT_DIVERGED


class _TrainRun(NamedTuple):
    """Where ``nnosc train`` starts: the config, the output folder, the controller (``None``: a new one),
    the first pass to run, the passes' metrics so far and the plant's random state (``None``: fresh)."""

    cfg: ExperimentConfig
    out: Path
    controller: TaskSpaceController | None
    start: int
    history: list[dict[str, Any]]
    rng: Any


def _new_run(args) -> _TrainRun:
    """A new run of ``--config`` into ``--out`` (default ``runs/<name>``), which must not hold one."""
    from torch_nnosc.workflow.config import load_config

    cfg = load_config(args.config, args.set, robot=args.robot)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    if (out / "last.pt").exists() and not args.overwrite:
        raise ConfigError(
            f"{out / 'last.pt'} exists: use --resume to continue it, --out for a new folder or --overwrite to "
            "start it again"
        )
    if cfg.warmup.passes < 1:
        raise ConfigError(f"warmup.passes: {cfg.warmup.passes}: nothing to train (at least 1)")
    _claim_train_outputs(args, cfg, out, own=())
    return _TrainRun(cfg, out, None, 0, [], None)


def _train_writes(cfg: ExperimentConfig, out: Path) -> dict[str, Path]:
    names = ["last.pt", "metrics.json", *(f"pass_{i + 1:02d}.pt" for i in range(cfg.warmup.passes))]
    return {f"{name} in --out": out / name for name in names}


def _claim_train_outputs(args, cfg: ExperimentConfig, out: Path, own) -> None:
    from torch_nnosc._io import claim_outputs

    inputs = {"--config": args.config, **_model_inputs(args.robot)}
    writes = _train_writes(cfg, out)
    checkpoints = [what for what in writes if what.endswith(".pt in --out")]
    claim_outputs("nnosc train", inputs, writes, overwrite=args.overwrite, own=own, checkpoints=checkpoints)


def _clear_previous_run(out: Path) -> None:
    """``train --overwrite``: the earlier run's checkpoints, metrics and TensorBoard events go, so that
    nothing of it is mixed with the new run (a pass file it had beyond the new run's passes)."""
    events = (out / "tb").glob("events.out.tfevents.*")
    doomed = [p for p in (out / "last.pt", out / "metrics.json", *out.glob("pass_*.pt"), *events) if p.is_file()]
    for path in doomed:
        path.unlink()
    if doomed:
        log.info("--overwrite: removed the earlier run's files in %s", out)


def _resumed_run(args) -> _TrainRun:
    """The run saved in ``--out DIR/last.pt``, from the pass after its last one (``--set`` applied)."""
    from torch_nnosc.workflow.checkpoint import load_controller

    if args.out is None:
        raise ConfigError("--resume needs --out DIR (the folder holding last.pt)")
    out = Path(args.out)
    if args.config is not None:
        log.warning(
            "--resume uses the config saved in %s; --config %s is ignored (use --set to change keys)",
            out / "last.pt",
            args.config,
        )
    if not (out / "last.pt").exists():
        raise ConfigError(
            f"--resume: no checkpoint {out / 'last.pt'} to resume (no pass has finished in {out} yet: "
            "start the run again without --resume)"
        )
    controller, ckpt, cfg = load_controller(out / "last.pt", adapt=None, overrides=args.set, model_file=args.robot)
    start = int(ckpt["pass_index"]) + 1
    if start >= cfg.warmup.passes:
        raise ConfigError(
            f"warmup.passes: {out / 'last.pt'} has done {start} of warmup.passes = {cfg.warmup.passes}: "
            f"nothing to resume (--set warmup.passes=N with N > {start} adds passes)"
        )
    # the run continues in its own folder: its files are its own, those of later passes included
    _claim_train_outputs(args, cfg, out, own=_train_writes(cfg, out).values())
    return _TrainRun(cfg, out, controller, start, list(ckpt.get("metrics") or []), ckpt.get("plant_rng"))


def _train_logger(cfg: ExperimentConfig, out: Path, purge_step: int | None) -> RunLogger:
    """TensorBoard in ``out/tb`` (a resumed run drops the events from ``purge_step`` on), or none."""
    from torch_nnosc.workflow.logger import NullLogger, TensorBoardLogger

    return TensorBoardLogger(out / "tb", purge_step=purge_step) if cfg.logging.tensorboard else NullLogger()


def _checkpoint_writer(
    exp: Experiment, out: Path, history: list[dict[str, Any]], bar: _Bar, start: int
) -> Callable[[int, RunRecord], None]:
    """``on_pass(i, record)`` of the warm-up: the pass's line and ``metrics.json``, and for a finite pass
    (ok or saturated) ``last.pt`` and ``pass_XX.pt`` (a diverged pass's weights are not saved), written
    before ``metrics.json``, whose ``last_pt_pass`` names the pass ``last.pt`` holds; a pass that is
    not ok gets one error line with its reason."""
    from torch_nnosc._io import atomic_write_json
    from torch_nnosc._machine import describe
    from torch_nnosc.workflow.checkpoint import save_checkpoint
    from torch_nnosc.workflow.config import config_to_dict

    cfg = exp.cfg
    machine = describe()  # the passes' maxima depend on the CPU (README, "On the printed digits")

    saved: dict[str, int | None] = {"pass": start or None}  # the pass last.pt holds (1-based)

    def on_pass(i: int, rec: RunRecord) -> None:
        bar.close()
        history.append(rec.metrics.to_dict())
        log.info(_metrics_line(i, rec.metrics))
        if rec.metrics.status != "diverged":  # a saturated pass is finite: its weights are kept (--resume)
            rng_state = exp.plant.rng_state()
            # last.pt first: whenever any checkpoint of this pass exists, last.pt (what --resume reads)
            # holds it; metrics.json last, so that it never lists a good pass last.pt does not hold
            save_checkpoint(out / "last.pt", exp.controller, cfg, i, cfg.warmup.passes, history, rng_state)
            save_checkpoint(out / f"pass_{i + 1:02d}.pt", exp.controller, cfg, i, cfg.warmup.passes, history, rng_state)
            saved["pass"] = i + 1
        summary = {"config": config_to_dict(cfg), "passes": history, "last_pt_pass": saved["pass"], "machine": machine}
        atomic_write_json(out / "metrics.json", summary)
        if rec.metrics.status == "saturated":  # not ok (exit 1), but its weights are saved
            log.error(
                "pass %d saturated: %s; the warm-up stops here, its weights are in %s",
                i + 1,
                rec.metrics.message,
                out / "last.pt",
            )
        elif rec.metrics.status != "ok":  # keep the last good checkpoint; the diverged weights are not saved
            log.error(
                "pass %d %s: %s; last good checkpoint: %s",
                i + 1,
                rec.metrics.status,
                rec.metrics.message,
                out / "last.pt" if (out / "last.pt").exists() else "none",
            )

    return on_pass


def _close_training(
    logger: RunLogger, cfg: ExperimentConfig, out: Path, history: list[dict[str, Any]], wall0: float
) -> None:
    """The last pass's metrics as TensorBoard hparams, the logger closed, and where everything is."""
    from torch_nnosc.workflow.experiment import RunMetrics

    if history:
        m = RunMetrics.from_dict(history[-1])
        logger.hparams(
            _hparams(cfg, "train"),
            {"max_pos_mm": m.max_pos_mm, "max_ori_deg": m.max_ori_deg, "rms_pos_mm": m.rms_pos_mm},
        )
    logger.close()
    wall = time.perf_counter() - wall0
    log.info(
        "done in %.0f s wall; checkpoints in %s (last.pt, pass_XX.pt), metrics in %s%s",
        wall,
        out,
        out / "metrics.json",
        f", TensorBoard: tensorboard --logdir {out}" if cfg.logging.tensorboard else "",
    )


# --- eval ---------------------------------------------------------------------------------------
def _model_line(label: str, e: dict) -> None:
    log.info(
        "%snetworks vs model along the run: |g_hat - gx|/|gx| mean %.3f (max %.3f), |M_hat - Mx|/|Mx| mean "
        "%.3f (max %.3f), |(g_hat + tau_hat) - (gx + tau_x)|/|gx + tau_x| mean %.3f",
        label,
        e["g_rel_mean"],
        e["g_rel_max"],
        e["M_rel_mean"],
        e["M_rel_max"],
        e["g_plus_tau_rel_mean"],
    )


def _claim_eval_outputs(args, ckpt_path: Path, out: Path, json_path: Path | None) -> None:
    """Nothing eval writes replaces its checkpoint, another command's results or (without
    ``--overwrite``) an earlier eval's."""
    from torch_nnosc._io import claim_outputs
    from torch_nnosc.workflow.plots import RUN_FIGURES

    writes = {f"{name} in --out": out / name for name in ("metrics.json", *RUN_FIGURES)}
    if json_path is not None:
        writes["--json file"] = json_path
    inputs = {"--checkpoint": ckpt_path, **_model_inputs(args.robot)}
    claim_outputs("nnosc eval", inputs, writes, overwrite=args.overwrite)


def cmd_eval(args) -> int:
    """``nnosc eval``: a measured run of a checkpoint's controller (with ``--no-adapt`` frozen, beside an
    adaptive run of the same weights): the table, ``metrics.json`` and the figures."""
    from torch_nnosc._io import atomic_write_json, ensure_dir, ensure_file_target
    from torch_nnosc.workflow.experiment import Experiment
    from torch_nnosc.workflow.logger import NullLogger, TensorBoardLogger
    from torch_nnosc.workflow.plots import save_run_figures

    ckpt_path = Path(args.checkpoint)
    out = Path(args.out) if args.out else ckpt_path.parent / "eval"
    json_path = ensure_file_target(args.json, "--json file") if args.json else None
    _claim_eval_outputs(args, ckpt_path, out, json_path)
    controller, live, ckpt, cfg = _eval_controllers(args, ckpt_path)
    ensure_dir(out)
    beside = live is not None
    _compile_note(cfg, args, "2 control steps (frozen, then adaptive)" if beside else "its control step")
    exp = Experiment(cfg, controller)
    exp_live = Experiment(cfg, live) if live is not None else None
    _friction_note(exp.plant.robot, cfg.plant.friction)
    logger = TensorBoardLogger(out / "tb") if cfg.logging.tensorboard else NullLogger()
    bar = _Bar(cfg.logging.progress and not args.quiet, cfg.plant.control_period)
    log.info(
        "evaluating %s (%s on %s, after warm-up pass %d%s): %g s, adaptation %s",
        ckpt_path,
        ckpt["controller_type"],
        exp.plant.robot.name,
        ckpt["pass_index"] + 1,
        ", identified" if ckpt.get("identification") else "",
        cfg.warmup.seconds,
        "off (then on, for comparison)" if beside else ("off" if args.no_adapt else "on"),
    )
    adaptive = None
    try:
        _graceful_interrupts(args)
        rec = exp.run(logger=logger, progress=bar.factory(cfg.name + (" frozen" if beside else ""))(0, 0))
        m = rec.metrics
        logger.hparams(
            _hparams(cfg, f"eval of {ckpt_path.name}"),
            {"max_pos_mm": m.max_pos_mm, "max_ori_deg": m.max_ori_deg, "rms_pos_mm": m.rms_pos_mm},
        )
        if exp_live is not None:
            adaptive = exp_live.run(progress=bar.factory(cfg.name + " adaptive")(0, 0)).metrics
    finally:
        bar.close()
        logger.close()
    compared = _eval_report(cfg, exp.plant.robot.name, m, adaptive, beside)
    metrics = _eval_summary(args, ckpt_path, ckpt, cfg, m, adaptive, compared)
    atomic_write_json(out / "metrics.json", metrics)
    if json_path is not None:
        atomic_write_json(json_path, metrics)
    figures = save_run_figures(rec, out, f"{cfg.name}, measured run" + (" (frozen weights)" if args.no_adapt else ""))
    log.info("wrote %s and %s in %s", out / "metrics.json", ", ".join(p.name for p in figures), out)
    # a saturated run is not ok (exit 1); the comparison run's failure is logged above, not counted
    return EXIT_OK if m.status == "ok" else EXIT_DIVERGED


def _eval_controllers(
    args, ckpt_path: Path
) -> tuple[TaskSpaceController, TaskSpaceController | None, dict, ExperimentConfig]:
    """The checkpoint's controller (adaptive, or frozen with ``--no-adapt``), the adaptive one reported
    beside a frozen learning controller (else ``None``), the checkpoint and its config."""
    from torch_nnosc.workflow.checkpoint import load_controller

    controller, ckpt, cfg = load_controller(
        ckpt_path, adapt=not args.no_adapt, overrides=args.set, model_file=args.robot
    )
    # frozen weights are reported beside an adaptive run of the same weights (what freezing costs),
    # loaded now so that both runs see the same file
    beside = args.no_adapt and cfg.controller.type != "lagrangian"
    live = load_controller(ckpt_path, adapt=True, overrides=args.set, model_file=args.robot)[0] if beside else None
    return controller, live, ckpt, cfg


def _eval_report(cfg: ExperimentConfig, robot: str, m: RunMetrics, adaptive: RunMetrics | None, beside: bool) -> bool:
    """The table of the run (and of the adaptive run beside it), the frozen / adaptive ratio, and each
    run's failure, warnings and model comparison; whether the ratio could be taken."""
    from torch_nnosc.workflow.experiment import format_table1, table_row

    def row(metrics, label=None):
        entry = {
            **table_row(cfg.controller.type, robot, metrics),
            "measured": {"warnings": metrics.warnings, "saturation_fraction": metrics.saturation_fraction},
        }
        return {**entry, "label": label} if label else entry

    rows = {cfg.name: row(m, "frozen weights" if beside else None)}
    if adaptive is not None:
        rows[f"{cfg.name} adaptive"] = row(adaptive, "adaptive (same weights)")
    print(format_table1({"controllers": rows}))
    compared = adaptive is not None and adaptive.status == "ok" and adaptive.max_pos_mm > 0
    if compared and adaptive is not None:
        log.info(
            "frozen / adaptive max |e_pos|: %.2f (%.2f mm / %.2f mm)",
            m.max_pos_mm / adaptive.max_pos_mm,
            m.max_pos_mm,
            adaptive.max_pos_mm,
        )
    for name, run_metrics in (("", m), ("adaptive run: ", adaptive)):
        if run_metrics is None:
            continue
        if run_metrics.status != "ok":
            log.error("%srun %s: %s", name, run_metrics.status, run_metrics.message)
        for warning in run_metrics.warnings:
            log.warning("%sWARNING: %s", name, warning)
        if run_metrics.model_error:
            _model_line("frozen run: " if (beside and not name) else name, run_metrics.model_error)
    return compared


def _eval_summary(
    args, ckpt_path: Path, ckpt: dict, cfg: ExperimentConfig, m: RunMetrics, adaptive: RunMetrics | None, compared: bool
) -> dict[str, Any]:
    """What ``metrics.json`` (and ``--json``) hold: the run's metrics (and the adaptive run's), the
    config, the machine and the checkpoint's identification."""
    from torch_nnosc._machine import describe
    from torch_nnosc.workflow.config import config_to_dict

    metrics = {
        "checkpoint": str(ckpt_path),
        "adapt": not args.no_adapt,
        "metrics": m.to_dict(),
        "config": config_to_dict(cfg),
        "machine": describe(),
    }
    if adaptive is not None:
        metrics["adaptive_metrics"] = adaptive.to_dict()
        metrics["frozen_over_adaptive"] = m.max_pos_mm / adaptive.max_pos_mm if compared else None
    if ckpt.get("identification"):
        metrics["identification"] = ckpt["identification"]
    return metrics


# --- identify -----------------------------------------------------------------------------------
def cmd_identify(args) -> int:
    from torch_nnosc._io import atomic_write_json, claim_outputs, ensure_file_target
    from torch_nnosc.workflow.checkpoint import load_checkpoint
    from torch_nnosc.workflow.identify import identify

    ckpt_path = Path(args.checkpoint)
    out = ensure_file_target(args.out or ckpt_path.parent / "identified.pt", "--out checkpoint")
    json_path = ensure_file_target(args.json, "--json file") if args.json else None
    if json_path is not None and json_path.resolve() in (out.resolve(), ckpt_path.resolve()):
        raise ConfigError(
            f"--json {json_path}: would replace {'--out' if json_path.resolve() == out.resolve() else '--checkpoint'}"
        )
    claim_outputs(
        "nnosc identify",
        {"--checkpoint": ckpt_path, **_model_inputs(args.robot)},
        {"--out checkpoint": out, **({"--json file": json_path} if json_path else {})},
        overwrite=args.overwrite,
        checkpoints=["--out checkpoint"],
    )
    if args.robot is not None:
        from torch_nnosc.workflow.checkpoint import check_robot_argument

        check_robot_argument(load_checkpoint(ckpt_path), args.robot, str(ckpt_path))
    bar = _Bar(False, 1e-3)

    def ready(cfg) -> None:  # everything is checked: from here Ctrl-C stops cleanly, writing nothing
        bar.enabled, bar.dt = cfg.logging.progress and not args.quiet, cfg.plant.control_period
        _compile_note(cfg, args)
        _graceful_interrupts(args)

    try:
        result = identify(
            ckpt_path,
            out,
            paths=args.paths,
            overrides=args.set,
            progress_factory=lambda shape, i, n: bar.factory(f"identify {shape}")(i, n),
            on_ready=ready,
        )
    except KeyboardInterrupt:
        bar.close()
        log.error("interrupted; nothing written (%s is unchanged)", out)
        return EXIT_INTERRUPTED
    except DivergenceError as exc:
        bar.close()
        log.error("%s", exc)
        return EXIT_DIVERGED
    finally:
        bar.close()
    if json_path is not None:
        atomic_write_json(json_path, result.summary())
    log.info(
        "wrote %s in %.0f s wall; evaluate it frozen with: nnosc eval --checkpoint %s --no-adapt",
        out,
        result.wall_seconds,
        out,
    )
    return EXIT_OK


# --- compare ------------------------------------------------------------------------------------
def cmd_compare(args) -> int:
    from torch_nnosc._io import atomic_write_json, ensure_file_target
    from torch_nnosc.workflow.config import PRESETS, load_config
    from torch_nnosc.workflow.experiment import format_table1, run_table1

    json_path = ensure_file_target(args.json, "--json file") if args.json else None
    if json_path is not None:
        from torch_nnosc._io import claim_outputs

        inputs = {f"--config {path}": path for path in args.config or []}
        claim_outputs(
            "nnosc compare",
            {**inputs, **_model_inputs(args.robot)},
            {"--json file": json_path},
            overwrite=args.overwrite,
        )
    shortcuts = (
        ("passes", "warmup.passes"),
        ("seconds", "warmup.seconds"),
        ("shape", "trajectory.shape"),
        ("size", "trajectory.size"),
        ("period", "trajectory.period"),
        ("offset", "trajectory.center_offset"),
        ("payload", "plant.payload_mass"),
        ("payload_at", "plant.payload_at"),
    )
    overrides = list(args.set or [])
    for attr, key in shortcuts:
        value = getattr(args, attr)
        if value is not None:
            overrides.append(f"{key}={list(value) if isinstance(value, list) else value}")
    files, paths = {}, {}  # controller type -> a config file that replaces that type's preset, and its path
    for path in args.config or []:
        cfg = load_config(path, overrides, robot=args.robot)
        if cfg.controller.type in files:
            raise ConfigError(f"--config {path}: a second {cfg.controller.type} config (one per controller type)")
        files[cfg.controller.type], paths[cfg.controller.type] = cfg, path
    if args.all and not files:
        log.warning("--all without --config: all three presets run anyway; it has no effect")
    names = args.controllers or (list(files) if files and not args.all else list(PRESETS))
    for kind in set(files) - set(names):
        log.warning(
            "--config %s is a %s config, which --controllers %s does not run; it has no effect",
            paths[kind],
            kind,
            " ".join(names),
        )
    configs = {}
    for name in names:
        cfg = files.get(name) or load_config(name, overrides, robot=args.robot)
        cfg.logging.tensorboard = False
        configs[name] = cfg
    steps = f"{len(names)} control steps, one per controller" if len(names) > 1 else "its control step"
    _compile_note(configs[names[0]], args, steps)  # the first line: compiled, or eagerly and why
    bar = _Bar(not args.quiet, configs[names[0]].plant.control_period)
    wall0 = time.perf_counter()

    def report(line: str) -> None:
        bar.close()
        log.info(line)

    try:
        result = run_table1(configs, progress_factory=lambda name, i, n: bar.factory(name)(i, n), report=report)
    finally:
        bar.close()
    result["command"] = "nnosc compare " + " ".join(args.argv)
    result["wall_seconds"] = time.perf_counter() - wall0
    print()
    print(format_table1(result))
    print(f"\nwall time {result['wall_seconds']:.0f} s")
    if json_path is not None:
        atomic_write_json(json_path, result)
        log.info("wrote %s", json_path)
    failed = {name: r for name, r in result["controllers"].items() if r["status"] != "ok"}
    for name, r in failed.items():  # the reason under the table: a row that is not ok is exit 1
        k = r.get("failed_pass")
        where = f"warm-up pass {k} {r['status']} (no measured run)" if k else f"the measured run {r['status']}"
        log.error("%s: %s: %s", name, where, r.get("message") or "no message")
    return EXIT_DIVERGED if failed else EXIT_OK


# --- tune ---------------------------------------------------------------------------------------
_TUNE_WARMUP = (("warmup.passes", 2), ("warmup.seconds", 10.0))  # each candidate's evaluation, unless --set


def cmd_tune(args) -> int:
    from torch_nnosc.workflow.config import load_config
    from torch_nnosc.workflow.tune import TuneSettings, parse_range, tune

    cfg = load_config(args.config, args.set, robot=args.robot)
    given = {item.split("=", 1)[0].strip() for item in args.set or []}
    (passes_key, passes_default), (seconds_key, seconds_default) = _TUNE_WARMUP
    passes = None if passes_key in given else passes_default
    seconds = None if seconds_key in given else seconds_default
    ranges = dict(parse_range(item) for item in args.range or [])
    settings = TuneSettings(
        trials=args.trials,
        batch=args.batch,
        passes=passes,
        seconds=seconds,
        seed=args.seed,
        params=args.params,
        ranges=ranges,
        confirm_seconds=args.confirm_seconds,
    )
    out = Path(args.out) if args.out else Path("runs") / f"tune_{cfg.name}"
    _claim_tune_outputs(args, cfg, out)
    _compile_note(cfg, args, "2 control steps (a batch of candidates, then one robot to confirm the best)")
    from torch_nnosc.workflow import experiment  # noqa: F401 - the imports done, a Ctrl-C from here on is handled by tune()
    from torch_nnosc.workflow.tune import _optuna

    _optuna()
    _graceful_interrupts(args)
    try:
        result = tune(
            cfg,
            settings,
            out,
            storage=args.storage,
            study_name=args.study,
            progress=cfg.logging.progress and not args.quiet,
            report=log.info,
        )
    except KeyboardInterrupt:
        log.error(
            "interrupted: the running batch is lost (its trials are marked failed), the finished trials stay in "
            "the study; rerun the same command to continue"
        )
        return EXIT_INTERRUPTED
    if result.best_number is None:
        log.error("no trial has completed yet in study %r (%s)", result.study_name, result.storage)
        return EXIT_DIVERGED
    log.info(
        "done in %.0f s wall: %d trials added (%d ok, %d failed, %d rejected before simulation); "
        "best trial %d: %.3f mm; %s",
        result.wall_seconds,
        result.trials_added,
        result.completed,
        result.failed,
        result.rejected,
        result.best_number,
        result.best_value,
        ", ".join(f"{k} = {v:.4g}" for k, v in result.best_params.items()),
    )
    conf = result.confirmation
    if result.handed_over is not None and result.handed_over != result.best_number:
        log.info("best.yaml holds trial %d: the best trial whose confirmation is ok", result.handed_over)
    log.info("wrote %s in %s; rerun the same command to add trials", ", ".join(p.name for p in result.files), out)
    if conf.get("status") == "none confirmed":  # nothing handed over: the search's result is not usable as is
        log.error(
            "no trial handed over: re-run at %d warm-up passes + the measured run of %g s, %s; best.yaml %s; "
            "the runs are in %s",
            conf["passes"],
            conf["seconds"],
            ", ".join(f"trial {r['trial']} {r['status']}" for r in conf["runs"]),
            conf.get("best_yaml", "not written"),
            out / "best.json",
        )
        return EXIT_DIVERGED
    return EXIT_OK if result.completed else EXIT_DIVERGED


def _claim_tune_outputs(args, cfg: ExperimentConfig, out: Path) -> None:
    """tune's outputs: never its inputs; an earlier search's files replaced only when they are this
    study's (it goes on) or with ``--overwrite``."""
    from torch_nnosc._io import claim_outputs
    from torch_nnosc.workflow.tune import OUTPUT_FILES

    writes = {f"{n} in --out": out / n for n in OUTPUT_FILES}
    inputs = {"--config": args.config, **_model_inputs(args.robot), "--storage": _storage_file(args.storage)}
    storage = _storage_file(args.storage)
    if storage is not None and any(Path(storage).resolve() == Path(w).resolve() for w in writes.values()):
        raise ConfigError(f"--storage {args.storage}: it is one of the outputs in --out {out}; choose another file")
    own = writes.values() if _same_study(out, args.study or cfg.name, args.storage) else ()
    claim_outputs("nnosc tune", inputs, writes, overwrite=args.overwrite, own=own)


def _storage_file(storage: str | None) -> str | None:
    """The file an Optuna storage URL or journal path names (``None`` for a server or none)."""
    if storage is None:
        return None
    if storage.startswith("sqlite:///"):
        return storage[len("sqlite:///") :]
    return None if "://" in storage else storage


def _same_study(out: Path, study: str, storage: str | None) -> bool:
    """Whether the outputs in ``out`` are those of the study this search continues: ``best.json``
    names it and its storage, or (no trial completed yet) the default storage ``out/study.db`` holds them."""
    import json

    from torch_nnosc.workflow.tune import storage_description

    try:
        best = json.loads((out / "best.json").read_text())
        saved = best.get("storage")
        return best.get("study") == study and (saved is None or saved == storage_description(storage, out))
    except FileNotFoundError:
        return storage is None and (out / "study.db").is_file()
    except (OSError, ValueError, AttributeError):
        return False


def _paths(text: str) -> list[str]:
    shapes = [p.strip() for p in text.split(",")]
    bad = [p for p in shapes if p not in options(TrajectoryShape)]
    if bad or not shapes:
        raise argparse.ArgumentTypeError(
            f"{bad[0] if bad else text!r} is not a trajectory shape (one or more of "
            f"{', '.join(options(TrajectoryShape))}, comma-separated)"
        )
    return shapes


def _non_negative_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _finite_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse with the library's exit status for bad usage (2) and a one-line message."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    """The ``nnosc`` command line: the global options, then one sub-command parser each."""
    p = _Parser(
        prog="nnosc",
        description="NN adaptive operational-space control of a simulated arm "
        "(Soewandito, Oetomo & Ang 2010): PUMA 560, UR5e, Panda or your own MJCF/URDF.",
        epilog="exit status: 0 ok, 1 a run diverged or saturated (replay: torques differ), 2 bad input, "
        "3 internal error (a bug), "
        "4 a safety rule tripped (run), 5 the robot was lost or refused (run), 130 interrupted",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    common = _common_options()
    for add in (_add_train, _add_eval, _add_identify, _add_compare, _add_tune, _add_run, _add_replay):
        add(sub, common)

    doc = sub.add_parser(
        "doctor", help="what a bug report needs: versions, CPU, compiled step and C helper here, the cache"
    )
    doc.add_argument("--json", action="store_true", help="print the report as JSON")
    doc.set_defaults(func=cmd_doctor)
    return p


def _common_options() -> _Parser:
    """The options every sub-command takes: ``--set``, ``--robot``, ``--quiet``."""
    robots = options(EmbeddedRobot)
    common = _Parser(add_help=False)
    common.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="override a config key (dotted, YAML value), e.g. --set warmup.passes=3; repeatable",
    )
    common.add_argument(
        "--robot",
        metavar="ROBOT",
        help=f"{' | '.join(robots)} | path/to/model.xml|.urdf (default: the config's, puma560)",
    )
    common.add_argument("--quiet", action="store_true", help="no progress bars")
    common.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the outputs of an earlier run at the same paths (default: refused; inputs are never replaced)",
    )
    return common


def _add_train(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc train``: the warm-up passes and their checkpoints."""
    t = sub.add_parser("train", parents=[common], help="run the warm-up passes and save checkpoints")
    t.add_argument(
        "--config",
        help=f"YAML file or preset name ({', '.join(options(ControllerType))}); "
        "default: the robot's nn_observer preset",
    )
    t.add_argument("--out", help="output folder (default runs/<name>)")
    t.add_argument("--resume", action="store_true", help="continue the run saved in --out DIR/last.pt")
    t.set_defaults(func=cmd_train)


def _add_eval(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc eval``: a measured run from a checkpoint."""
    e = sub.add_parser("eval", parents=[common], help="measured run with saved weights; metrics and figures")
    e.add_argument("--checkpoint", required=True, help="a checkpoint written by nnosc train")
    e.add_argument("--out", help="output folder (default: <checkpoint folder>/eval)")
    e.add_argument(
        "--no-adapt",
        action="store_true",
        help="freeze the weights during the run (an adaptive run of the same weights is reported beside it)",
    )
    e.add_argument("--json", help="also write the metrics to this JSON file")
    e.set_defaults(func=cmd_eval)


def _add_run(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc run``: a checkpoint's controller on a robot, through the safety layer, recorded."""
    r = sub.add_parser(
        "run",
        parents=[common],
        help="run a checkpoint's controller on a robot (franka://HOST or sim://), safety layer on, recorded",
        description="Connect to the robot, hold the measured pose, move smoothly to the trajectory's start, track "
        "it for --seconds, ramp down to a hold (also on Ctrl-C). Every command passes the safety layer (safety.* "
        "keys); every tick is recorded. Exit status 4: a safety rule tripped; 5: the robot was lost.",
    )
    r.add_argument("--checkpoint", required=True, help="a checkpoint written by nnosc train")
    r.add_argument("--connect", required=True, metavar="URL", help="franka://HOST, or sim:// (the simulated arm)")
    r.add_argument("--seconds", type=float, help="tracking time [s] (default: online.seconds, 60)")
    r.add_argument("--out", help="output folder (default: <checkpoint folder>/online-<UTC time>)")
    r.add_argument("--record", help="the recording's path (default: <out>/recording.arrows)")
    r.add_argument("--no-adapt", action="store_true", help="freeze the weights (no online adaptation)")
    r.set_defaults(func=cmd_run)


def _add_replay(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc replay``: the controller re-run on a recording."""
    r = sub.add_parser(
        "replay",
        help="re-run a checkpoint's controller on a recording; the largest torque difference (0: exact)",
        description="The recorded checkpoint, overrides, adaptation setting and step path are used: replay "
        "takes no --set or --robot of its own.",
    )
    r.add_argument("file", help="a recording written by nnosc run")
    r.add_argument("--checkpoint", required=True, help="the checkpoint the recording was made with")
    r.add_argument("--out", help="folder for the run's figures and replay_torque.png (default: <recording>-replay)")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--overwrite", action="store_true", help="replace an earlier replay's figures in --out")
    r.set_defaults(func=cmd_replay)


def cmd_run(args) -> int:
    from torch_nnosc.cli.online import cmd_run as run

    return run(args)


def cmd_replay(args) -> int:
    from torch_nnosc.cli.online import cmd_replay as run

    return run(args)


def _add_identify(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc identify``: the refit of ĝx and τ̂x from a checkpoint."""
    d = sub.add_parser(
        "identify",
        parents=[common],
        help="refit the ghat_x and tauhat_x output layers after warm-up, so frozen weights hold a model",
        description="Run logged runs (adaptation on) from a checkpoint on each path, refit the output layers of "
        "the gravity and friction networks by ridge least squares (identify.* keys of the config) and write a "
        "new checkpoint; evaluate it with nnosc eval --no-adapt.",
    )
    d.add_argument("--checkpoint", required=True, help="a checkpoint of nnosc train (or of nnosc identify)")
    d.add_argument("--out", help="the new checkpoint (default: <checkpoint folder>/identified.pt)")
    d.add_argument(
        "--paths",
        type=_paths,
        metavar="SHAPE[,SHAPE...]",
        help=f"trajectories of the logged runs, from {', '.join(options(TrajectoryShape))} "
        "(default: the config's identify.paths, circle,figure_eight,sweep)",
    )
    d.add_argument("--json", help="also write the fit report and the logged runs' metrics to this JSON file")
    d.set_defaults(func=cmd_identify)


def _add_compare(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc compare``: Table 1."""
    c = sub.add_parser("compare", parents=[common], help="Table 1: all three controllers beside the paper")
    c.add_argument("--passes", type=_positive_int, help="warm-up passes (default 5)")
    c.add_argument("--seconds", type=_positive_float, help="length of each pass and of the measured run (default 60)")
    c.add_argument("--json", help="write the results to this JSON file")
    c.add_argument("--shape", choices=options(TrajectoryShape), help="trajectory shape")
    c.add_argument("--size", type=_positive_float, help="circle radius / figure-eight size [m]")
    c.add_argument("--period", type=_positive_float, help="trajectory period [s]")
    c.add_argument("--offset", type=_finite_float, nargs=3, metavar=("X", "Y", "Z"), help="start/centre offset [m]")
    c.add_argument(
        "--payload", type=_non_negative_float, metavar="KG", help="payload at the tool, unknown to the controllers"
    )
    c.add_argument(
        "--payload-at",
        type=_non_negative_float,
        metavar="S",
        help="time of each run at which the payload is picked up (default 0: from the start)",
    )
    c.add_argument(
        "--controllers", nargs="+", choices=options(ControllerType), help="subset of controllers (default: all three)"
    )
    c.add_argument(
        "--config",
        action="append",
        metavar="FILE",
        help="a config (e.g. nnosc tune's best.yaml) that replaces its controller type's preset; repeatable; "
        "with --config only those controllers run unless --all",
    )
    c.add_argument("--all", action="store_true", help="with --config: also run the other controllers' presets")
    c.set_defaults(func=cmd_compare)


def _add_tune(sub: argparse._SubParsersAction[_Parser], common: _Parser) -> None:
    """``nnosc tune``: the gain search."""
    u = sub.add_parser(
        "tune",
        parents=[common],
        help="search the gains with Optuna, B candidates simulated as one batch",
        description="Search the controller's gains with Optuna: each batch of B candidates runs as one batch of "
        "B robots (warm-up passes, then the measured run; default 2 passes of 10 s, change with --set "
        "warmup.passes=N --set warmup.seconds=S); a candidate that violates the forward-Euler stability "
        "products is never simulated. The study persists in --storage: rerun the same command to add trials. "
        "best.yaml is written after the search, for the best trial whose re-run at the base config's own lengths "
        "(or --confirm-seconds) is ok.",
    )
    u.add_argument(
        "--config",
        help=f"base config: YAML file or preset name ({', '.join(options(ControllerType))}); "
        "default: the robot's nn_observer preset",
    )
    u.add_argument("--trials", type=_positive_int, default=32, help="trials to add (simulated candidates; default 32)")
    u.add_argument("--batch", type=_positive_int, default=8, help="candidates simulated together (default 8)")
    u.add_argument(
        "--storage",
        metavar="URL|FILE",
        help="Optuna storage: an SQLAlchemy URL (sqlite:///study.db, postgresql://...) or a journal file path "
        "(default: sqlite:///DIR/study.db)",
    )
    u.add_argument("--study", metavar="NAME", help="study name (default: the config's name)")
    u.add_argument("--out", metavar="DIR", help="output folder (default runs/tune_<name>)")
    u.add_argument(
        "--params",
        nargs="+",
        metavar="NAME",
        help="search only these parameters (default: all of the controller's, and for a redundant arm the "
        "posture gains' factors posture_Kp_scale, posture_Kv_scale)",
    )
    u.add_argument(
        "--range",
        action="append",
        metavar="NAME=LOW:HIGH",
        default=[],
        help="change a parameter's search range; repeatable",
    )

    def seed(text: str) -> int:
        """``--seed``: an integer in the sampler's range, by the library's own rule (``check_seed``)."""
        from torch_nnosc.errors import TuneError
        from torch_nnosc.workflow.tune import check_seed

        try:
            return check_seed(int(text))
        except ValueError as exc:  # int() of a non-number, or TuneError (a ValueError) out of range
            message = str(exc) if isinstance(exc, TuneError) else f"expected an integer, got {text!r}"
            raise argparse.ArgumentTypeError(message.removeprefix("--seed ")) from None

    u.add_argument("--seed", type=seed, default=0, help="sampler seed, 0 to 2**32 - 1 (default 0)")
    u.add_argument(
        "--confirm-seconds",
        type=_non_negative_float,
        metavar="S",
        help="before best.yaml is written, re-run the best trial (up to 3, best first, until one is ok) with "
        "warm-up passes and a measured run of S s each (default: the base config's warm-up, as nnosc train + "
        "nnosc eval of best.yaml run it; 0: no re-run)",
    )
    u.set_defaults(func=cmd_tune)


def cmd_doctor(args) -> int:
    from torch_nnosc.cli.doctor import run

    return run(args.json)


def _configure_logging(verbose: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("torch_nnosc")
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    root.propagate = False


_STARTUP_COMMANDS = ("train", "eval", "identify", "compare", "tune", "run", "replay")


class _Interrupts:
    """Ctrl-C during start-up (imports, the model and kernel compilation, the trajectory check) ends the
    command at once with one line and exit 130: a KeyboardInterrupt raised inside an import or a C++
    callback leaves half-imported modules behind (later errors and tracebacks) or aborts the process, and
    nothing has been written yet. A command switches to ordinary KeyboardInterrupts
    (:func:`_graceful_interrupts`) where it has something to clean up: the training loop, the runs.
    Only in the main thread, and only where SIGINT has Python's default handler (not when ignored)."""

    def __init__(self, prog: str):
        self.line = f"{prog}: interrupted\n".encode()
        self.previous: Callable[[int, FrameType | None], Any] | int | None = None

    def __enter__(self):
        main_thread = threading.current_thread() is threading.main_thread()
        if main_thread and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self.previous = signal.signal(signal.SIGINT, self._exit_now)
        return self

    def _exit_now(self, signum: int, frame: FrameType | None) -> None:
        try:
            sys.stderr.flush()
            os.write(2, self.line)
        finally:
            os._exit(EXIT_INTERRUPTED)

    def graceful(self) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)

    def __exit__(self, *exc: object) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            self.previous = None


def _graceful_interrupts(args) -> None:
    interrupts = getattr(args, "interrupts", None)
    if interrupts is not None:
        interrupts.graceful()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # the command renders nothing with MuJoCo: no OpenGL probe (GLFW's starts a Python child process,
    # which a Ctrl-C at start-up would make print its own traceback)
    os.environ.setdefault("MUJOCO_GL", "disable")
    with warnings.catch_warnings():
        # the logger says it in one line; the same RuntimeWarning is for library users
        warnings.filterwarnings("ignore", message="the control step runs eagerly", category=RuntimeWarning)
        warnings.showwarning = _warning_as_log_line  # any other warning: one log line, not Python's two
        return _main(argv)


def _warning_as_log_line(message, category, filename, lineno, file=None, line=None) -> None:
    log.warning("WARNING: %s", message)


def _main(argv: list[str]) -> int:
    with _Interrupts("nnosc"):
        parser = _parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # said as the sub-command's own errors are: "nnosc replay: error: ... (see nnosc replay --help)"
            prog = f"nnosc {args.command}"
            _Parser(prog=prog).error(f"unrecognized arguments: {' '.join(extra)}")
    args.argv = argv
    _configure_logging(args.verbose)
    try:
        if args.command not in _STARTUP_COMMANDS:
            return args.func(args)
        with _Interrupts(f"nnosc {args.command}") as args.interrupts:
            return args.func(args)
    except DivergenceError as exc:  # a run that diverged is not bad input
        print(f"nnosc {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except NNOSCError as exc:
        print(f"nnosc {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # disk full, permission denied, ...: the last good output stays
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"nnosc {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"nnosc {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug of the library: one line here, the traceback in a file
        where = _crash_log(args.command, exc)
        first = (str(exc).splitlines() or [""])[0][:200]
        print(
            f"nnosc {args.command}: internal error: {type(exc).__name__}: {first} "
            f"(traceback in {where}; please report it with the output of `nnosc doctor`)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


def _crash_log(command: str, exc: BaseException) -> str:
    """Write ``exc``'s traceback to a new file in the temporary folder; its path (or why there is none)."""
    import tempfile
    import traceback

    try:
        fd, path = tempfile.mkstemp(prefix=f"nnosc-{command}-", suffix=".log")
        with os.fdopen(fd, "w") as fh:
            fh.write("".join(traceback.format_exception(exc)))
        return path
    except OSError as err:
        return f"nowhere: {err.strerror or err}"


if __name__ == "__main__":
    raise SystemExit(main())
