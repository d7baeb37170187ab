"""Gain search with Optuna: B candidate gain sets simulated as one batch of B robots.

The search space is a small typed table per controller type (:data:`SEARCH_SPACES`): each
:class:`SearchParam` names one config key (a whole gain, or the translation or rotation half of a
six-vector gain), its range and whether it is sampled log-uniformly. Optuna's sampler (TPE, with a
constant liar for the trials of a batch that are still running) proposes the values; this module
writes no search algorithm.

One batch: ``study.ask()`` B candidates; a candidate whose forward-Euler products
(:func:`torch_nnosc.control.specs.stability_products`, checked as a config is on load) reach 1, or that
the config would refuse otherwise, is told to Optuna as *pruned* and never simulated, and another
is asked in its place. The B admitted candidates become ONE config with ``run.batch_size = B``
and every tuned gain as ``{per_robot: [...]}``; :func:`evaluate_batch` runs the warm-up passes
and the measured run of that one batch (each robot its own gains and weights; a robot that
diverges is held, the others go on) and each candidate gets its own robot's result.

Objective (minimised, in mm; :class:`Objective`): the robot's max ‖e_pos‖ over the measured run,
plus a chatter penalty for the largest torque step beyond ``step_free`` of a joint's torque limit
and a saturation penalty; a robot that diverged in any pass is a *failed* trial.

For a redundant arm (n > 6) the space also scales the posture gains (:data:`POSTURE_SPACE`: factors on
the base config's ``controller.null_space.Kp`` / ``Kv``, whose per-joint shape ``load_config`` fitted
to the arm's inertia).

Hand-over: after the search the best completed trials are re-run alone, best first, at the lengths
``best.yaml`` will run (the base config's warm-up, or ``confirm_seconds``); ``best.yaml`` is written
only for the first whose run is "ok" (not diverged, not saturated), and ``best.json`` records the
runs (:func:`tune`).

Persistence: the study lives in Optuna storage (an SQLite file by default, any SQLAlchemy URL, or
an Optuna journal file), so rerunning the command resumes it and two processes on one storage
share it. A study is one experiment: it keeps a fingerprint of everything that changes a score
(:func:`_fingerprint`), and a rerun with another one, or a study nnosc tune did not make, is refused
before any simulation; a resumed run re-queues the trials a killed process of this host left running
and a start trial lost to Ctrl-C (:func:`_recover`). The outputs (``best.json``, ``trials.csv``,
``history.png``, ``importances.png``) are rewritten atomically after every batch, ``best.yaml`` by the
hand-over.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import logging
import math
import os
import re
import socket
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import yaml

from torch_nnosc._io import atomic_write, atomic_write_json, atomic_write_text, ensure_dir, ensure_file_target
from torch_nnosc.errors import ConfigError, NNOSCError, TuneError
from torch_nnosc.workflow.config import ExperimentConfig, PerRobot, config_stability_products, config_to_dict
from torch_nnosc.workflow.experiment import Experiment

__all__ = [
    "SearchParam",
    "SEARCH_SPACES",
    "POSTURE_SPACE",
    "search_space",
    "parse_range",
    "Objective",
    "RobotResult",
    "TuneSettings",
    "TuneResult",
    "with_gains",
    "candidate_problem",
    "evaluate_batch",
    "open_storage",
    "check_seed",
    "tune",
    "best_config",
    "write_outputs",
    "OUTPUT_FILES",
]

log = logging.getLogger(__name__)

Part = Literal["all", "translation", "rotation"]
_PARTS = {"all": slice(0, 6), "translation": slice(0, 3), "rotation": slice(3, 6)}
OUTPUT_FILES = ("best.yaml", "best.json", "trials.csv", "history.png", "importances.png")


@dataclass(frozen=True)
class SearchParam:
    """One searched gain: Optuna parameter ``name``, config ``key`` (dotted), range ``[low, high]``,
    log-uniform or uniform, and which task axes of a six-vector gain it sets (``part``). With ``scale``
    the value is a factor on the base config's value (a scalar or a per-joint list, whose shape is
    kept) instead of the gain itself."""

    name: str
    key: str
    low: float
    high: float
    log: bool = True
    part: Part = "all"
    unit: str = ""
    scale: bool = False

    def __post_init__(self):
        for bound in ("low", "high"):
            value = getattr(self, bound)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TuneError(f"search parameter {self.name}: {bound} must be a finite number, got {value!r}")
        if self.low <= 0:
            raise TuneError(f"search parameter {self.name}: low must be > 0 (gains are positive), got {self.low:g}")
        if not self.low < self.high:
            raise TuneError(
                f"search parameter {self.name}: empty range [{self.low:g}, {self.high:g}] (low must be < high; "
                "to fix a gain, leave it out of --params and set it with --set)"
            )
        if self.part not in _PARTS:
            raise TuneError(f"search parameter {self.name}: part must be one of {', '.join(_PARTS)}, got {self.part!r}")
        if self.scale and self.part != "all":
            raise TuneError(f"search parameter {self.name}: a scale factor sets the whole gain (part 'all')")

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        if not self.scale:  # the fingerprint of a study made before scale factors existed stays the same
            del out["scale"]
        return out


P = SearchParam
_NETS_OBSERVER = (
    P("F_M", "networks.M.F", 1.0, 3000.0, unit="learning rate of M̂x"),
    P("F_B", "networks.B.F", 0.2, 1000.0, unit="learning rate of B̂x"),
    P("F_g", "networks.g.F", 100.0, 1.0e5, unit="learning rate of ĝx"),
    P("F_tau", "networks.tau.F", 100.0, 1.0e5, unit="learning rate of τ̂x"),
    P("kappa_M", "networks.M.kappa", 1.0e-3, 1.0, unit="leakage of M̂x"),
    P("kappa_B", "networks.B.kappa", 1.0e-3, 1.0, unit="leakage of B̂x"),
    P("kappa_g", "networks.g.kappa", 1.0e-4, 0.1, unit="leakage of ĝx"),
    P("kappa_tau", "networks.tau.kappa", 1.0e-4, 0.1, unit="leakage of τ̂x"),
)
_NETS_FILTERED = (
    P("F_M", "networks.M.F", 0.5, 1000.0, unit="learning rate of M̂x"),
    P("F_B", "networks.B.F", 0.2, 1000.0, unit="learning rate of B̂x"),
    P("F_g", "networks.g.F", 100.0, 1.0e5, unit="learning rate of ĝx"),
    P("F_tau", "networks.tau.F", 100.0, 1.0e5, unit="learning rate of τ̂x"),
    P("kappa_M", "networks.M.kappa", 1.0e-2, 10.0, unit="e-modification leakage of M̂x"),
    P("kappa_B", "networks.B.kappa", 1.0e-2, 10.0, unit="e-modification leakage of B̂x"),
    P("kappa_g", "networks.g.kappa", 1.0e-3, 1.0, unit="e-modification leakage of ĝx"),
    P("kappa_tau", "networks.tau.kappa", 1.0e-3, 1.0, unit="e-modification leakage of τ̂x"),
)
#: The default search space of each controller type (``nnosc tune --params`` picks a subset,
#: ``--range NAME=LOW:HIGH`` changes a range).
SEARCH_SPACES: dict[str, tuple[SearchParam, ...]] = {
    "nn_observer": (
        P("lambda_1_trans", "controller.lambda_1", 5.0, 80.0, part="translation", unit="Λ1 x, y, z [1/s]"),
        P("lambda_1_rot", "controller.lambda_1", 2.0, 40.0, part="rotation", unit="Λ1 rx, ry, rz [1/s]"),
        P("lambda_2", "controller.lambda_2", 10.0, 300.0, unit="Λ2 [1/s]"),
        P("l_D", "controller.l_D", 50.0, 900.0, unit="observer gain lD [1/s]"),
        *_NETS_OBSERVER,
    ),
    "nn_filtered": (
        P("lam_trans", "controller.lam", 5.0, 80.0, part="translation", unit="Λ x, y, z [1/s]"),
        P("lam_rot", "controller.lam", 2.0, 40.0, part="rotation", unit="Λ rx, ry, rz [1/s]"),
        P("filter_cutoff_hz", "controller.filter_cutoff_hz", 20.0, 400.0, unit="velocity filter cut-off [Hz]"),
        *_NETS_FILTERED,
    ),
    "lagrangian": (
        P("Kp_trans", "controller.Kp", 100.0, 1.0e4, part="translation", unit="Kp x, y, z [1/s²]"),
        P("Kp_rot", "controller.Kp", 10.0, 1.0e3, part="rotation", unit="Kp rx, ry, rz [1/s²]"),
        P("Kv_trans", "controller.Kv", 5.0, 300.0, part="translation", unit="Kv x, y, z [1/s]"),
        P("Kv_rot", "controller.Kv", 2.0, 100.0, part="rotation", unit="Kv rx, ry, rz [1/s]"),
        P("filter_cutoff_hz", "controller.filter_cutoff_hz", 5.0, 200.0, unit="velocity filter cut-off [Hz]"),
    ),
}
#: Added to every controller's space for a redundant arm (n > 6): factors on the base config's posture
#: gains, so that the per-joint shape the arm's inertia gave them (``load_config``) is kept.
POSTURE_SPACE: tuple[SearchParam, ...] = (
    P("posture_Kp_scale", "controller.null_space.Kp", 0.05, 5.0, scale=True, unit="factor on the posture Kp"),
    P("posture_Kv_scale", "controller.null_space.Kv", 0.05, 5.0, scale=True, unit="factor on the posture Kv"),
)
del P


def search_space(
    controller_type: str,
    params: Sequence[str] | None = None,
    ranges: dict[str, tuple[float, float]] | None = None,
    redundant: bool = False,
) -> tuple[SearchParam, ...]:
    """The search space of ``controller_type`` (with :data:`POSTURE_SPACE` for a ``redundant`` arm):
    all its parameters, or the named ones (in table order), with ranges replaced by ``ranges``. An
    unknown name, a name given twice, an empty selection or an empty range is a :class:`TuneError`."""
    if controller_type not in SEARCH_SPACES:
        raise TuneError(f"no search space for controller type {controller_type!r} (known: {', '.join(SEARCH_SPACES)})")
    table = SEARCH_SPACES[controller_type] + (POSTURE_SPACE if redundant else ())
    known = [p.name for p in table]
    ranges = dict(ranges or {})
    for name in [*(params or []), *ranges]:
        if name in known:
            continue
        if name in {p.name for p in POSTURE_SPACE}:
            raise TuneError(f"search parameter {name!r}: the posture gains act on a redundant arm (n > 6) only")
        raise TuneError(f"unknown search parameter {name!r} for {controller_type} (known: {', '.join(known)})")
    if params is not None:
        if len(set(params)) != len(params):
            twice = sorted({n for n in params if list(params).count(n) > 1})
            raise TuneError(f"search parameter given twice: {', '.join(twice)}")
        if not params:
            raise TuneError("the search space is empty: name at least one parameter")
        unsearched = sorted(set(ranges) - set(params))
        if unsearched:
            raise TuneError(
                f"--range {unsearched[0]}: not searched (--params {' '.join(params)}); it would have no effect"
            )
        table = tuple(p for p in table if p.name in params)
    out = []
    for p in table:
        if p.name in ranges:
            low, high = ranges[p.name]
            p = dataclasses.replace(p, low=low, high=high)  # validated again in __post_init__
        out.append(p)
    return tuple(out)


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``"NAME=LOW:HIGH"`` as ``(name, (low, high))``; a malformed item is a :class:`TuneError`."""
    name, sep, rest = text.partition("=")
    low_text, sep2, high_text = rest.partition(":")
    if not sep or not sep2 or not name.strip():
        raise TuneError(f"--range: expected NAME=LOW:HIGH, got {text!r}")
    try:
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise TuneError(f"--range {name.strip()}: LOW and HIGH must be numbers, got {rest!r}") from None
    return name.strip(), (low, high)


# --- candidates as configs --------------------------------------------------------------------
def _parent(cfg, key: str):
    obj = cfg
    parts = key.split(".")
    for part in parts[:-1]:
        obj = getattr(obj, part)
    if not hasattr(obj, parts[-1]):
        raise TuneError(f"search parameter key {key!r} is not a key of the {cfg.controller.type} config")
    return obj, parts[-1]


def _base(cfg, key: str):
    """The base config's value of ``key`` (a network's ``kappa: null`` is the shared ``networks.kappa``)."""
    obj, leaf = _parent(cfg, key)
    value = getattr(obj, leaf)
    if value is None and key.startswith("networks.") and leaf == "kappa":
        value = cfg.networks.kappa
    if isinstance(value, PerRobot):
        raise TuneError(f"{key} is a per-robot gain in the base config: the search starts from one gain set")
    return value


def _keys(space: Sequence[SearchParam]) -> dict[str, list[SearchParam]]:
    keys: dict[str, list[SearchParam]] = {}
    for p in space:
        keys.setdefault(p.key, []).append(p)
    return keys


def _value(base, params: list[SearchParam], values: dict[str, float]):
    """One robot's value of a config key from the base value and the searched parameters."""
    if any(p.scale for p in params):
        if len(params) > 1:
            raise TuneError(f"{params[0].key}: a scale factor must be the only search parameter of its key")
        factor = float(values[params[0].name])
        return [float(v) * factor for v in base] if isinstance(base, list) else float(base) * factor
    if all(p.part == "all" for p in params):
        return float(values[params[-1].name])
    vec = [float(v) for v in (base if isinstance(base, list) else [base] * 6)]
    for p in params:
        part = _PARTS[p.part]
        vec[part] = [float(values[p.name])] * (part.stop - part.start)
    return vec


def with_gains(
    cfg: ExperimentConfig,
    space: Sequence[SearchParam],
    values: dict[str, float] | list[dict[str, float]] | tuple[dict[str, float], ...],
) -> ExperimentConfig:
    """A copy of ``cfg`` with the searched gains set: one candidate (a dict: plain values, the
    batch size kept) or B candidates (a list: ``{per_robot: [...]}`` and ``run.batch_size = B``).
    Not validated (see :func:`candidate_problem`)."""
    out = copy.deepcopy(cfg)
    if isinstance(values, (list, tuple)):
        batch, rows = True, list(values)
    else:
        batch, rows = False, [values]
    for key, params in _keys(space).items():
        base = _base(cfg, key)
        per_robot = [_value(base, params, row) for row in rows]
        obj, leaf = _parent(out, key)
        setattr(obj, leaf, PerRobot(per_robot=per_robot) if batch else per_robot[0])
    if batch:
        out.run.batch_size = len(rows)
    return out


def candidate_problem(cfg: ExperimentConfig, space: Sequence[SearchParam], values: dict[str, float]) -> str | None:
    """Why one candidate must not be simulated (forward-Euler products at or above 1, or any other
    check the config does on load), or ``None`` when it may be."""
    cand = with_gains(cfg, space, values)
    cand.run.batch_size = 1
    cand.run.stability_policy = "raise"
    try:
        cand.validate("candidate")
    except ConfigError as exc:  # StabilityError is one
        return str(exc).removeprefix("candidate: ")
    return None


# --- evaluation -------------------------------------------------------------------------------
@dataclass
class RobotResult:
    """One robot of an evaluated batch: its measured run (or why it failed)."""

    diverged: bool
    max_pos_mm: float = math.nan
    saturation_fraction: float = 0.0
    max_torque_step: float = 0.0  # [N m]
    torque_step_ratio: float = 0.0  # max over joints of |Δτ_j| / τ_max,j
    message: str = ""
    status: str = "ok"  # the run's verdict for this robot, as train/eval give it: "ok", "saturated" or "diverged"


@dataclass(frozen=True)
class Objective:
    """Score of a robot's measured run, in mm (lower is better)::

        max ‖e_pos‖ + step_mm · max(0, step_ratio − step_free) + saturation_mm · saturation_fraction

    ``step_ratio`` is the largest commanded torque step between two control periods (after the
    first trajectory period) relative to that joint's torque limit; well-tuned presets stay at
    0.03-0.2, torque chatter swings between the limits (ratio up to 2). ``saturation_fraction``
    is the share of steps with a commanded torque beyond a limit (0 for a good measured run).
    """

    step_free: float = 0.5
    step_mm: float = 200.0
    saturation_mm: float = 1000.0

    def score(self, r: RobotResult) -> float:
        return (
            r.max_pos_mm
            + self.step_mm * max(0.0, r.torque_step_ratio - self.step_free)
            + self.saturation_mm * r.saturation_fraction
        )


def evaluate_batch(cfg: ExperimentConfig, progress: Callable[[str, int, int], None] | None = None) -> list[RobotResult]:
    """Warm up and measure ``cfg`` (``run.batch_size`` robots, each its own gains) as one batch:
    ``warmup.passes`` passes (none for the Lagrangian baseline, as in Table 1), then the measured
    run, each ``warmup.seconds`` from the start pose.

    A robot that crosses the divergence bound (or whose step fails) in any pass is marked
    diverged; the others go on. ``progress(phase, steps_done, steps_total)`` during the runs.
    A robot whose run is "saturated" in any pass (:mod:`torch_nnosc.workflow.experiment`'s rule, per
    robot) gets ``status = "saturated"`` and goes on too: the objective scores saturation itself.
    """
    exp = Experiment(cfg)
    B = exp.controller.batch_size
    failed = [""] * B
    saturated = [""] * B
    passes = _passes(cfg)
    metrics = None
    for i in range(passes + 1):
        phase = f"warm-up pass {i + 1}/{passes}" if i < passes else "the measured run"
        cb = (lambda done, total, _err, _phase=phase: progress(_phase, done, total)) if progress else None
        metrics = exp.run(progress=cb).metrics
        for b, diverged in enumerate(metrics.per_robot_diverged or [True] * B):
            if diverged and not failed[b]:
                failed[b] = f"diverged in {phase}: {metrics.message}"
            elif not saturated[b] and _robot_saturated(metrics, b, B):
                saturated[b] = f"saturated in {phase}: {metrics.message}"
        if all(failed):
            break
    assert metrics is not None  # the loop ran at least once (the measured run)
    out = []
    for b in range(B):
        if failed[b]:
            out.append(RobotResult(True, message=failed[b], status="diverged"))
            continue
        out.append(
            RobotResult(
                False,
                max_pos_mm=float(metrics.per_robot_max_pos_mm[b]),
                saturation_fraction=float(metrics.per_robot_saturation_fraction[b]),
                max_torque_step=float(metrics.per_robot_max_torque_step[b]),
                torque_step_ratio=float(metrics.per_robot_torque_step_ratio[b]),
                message=saturated[b],
                status="saturated" if saturated[b] else "ok",
            )
        )
    return out


def _passes(cfg: ExperimentConfig) -> int:
    """The warm-up passes an evaluation runs: none for the Lagrangian baseline (nothing to learn)."""
    return 0 if cfg.controller.type == "lagrangian" else cfg.warmup.passes


def _robot_saturated(metrics, b: int, B: int) -> bool:
    """Whether robot ``b`` of a run is what makes it "saturated": the run's status for one robot, else
    the run's rule (share over ``saturation_limit`` for ``SATURATION_GRACE_S`` or more) on its own share."""
    from torch_nnosc.workflow.experiment import SATURATION_GRACE_S

    if metrics.status != "saturated":
        return False
    if B == 1:
        return True
    share = float(metrics.per_robot_saturation_fraction[b])
    return share > metrics.saturation_limit and share * metrics.seconds >= SATURATION_GRACE_S - 1e-9


# --- storage ----------------------------------------------------------------------------------
def _optuna():
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200]}" if text else type(exc).__name__


def _rdb_storage(optuna, url: str, engine_kwargs: dict, attempts: int = 5):
    """``RDBStorage(url)``; a database error is retried a few times, since two processes that open a
    new database at once race to create its tables (one of them sees a UNIQUE constraint fail)."""
    from sqlalchemy.exc import DBAPIError

    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs)
        except DBAPIError:
            if attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")


def storage_description(url: str | None, out: Path) -> str:
    """How :func:`open_storage` names a storage (``best.json``'s ``storage``: which study its outputs are of)."""
    if url is None:
        return f"sqlite:///{(out / 'study.db').resolve()}"
    return url if "://" in url else f"journal file {Path(url)}"


def open_storage(url: str | None, out: Path):
    """The Optuna storage: ``None`` → ``sqlite:///OUT/study.db``; a URL with ``://`` → an RDB
    storage (SQLAlchemy); anything else → an Optuna journal file at that path. Returns
    ``(storage, description)``; a storage that cannot be opened is a :class:`TuneError`."""
    optuna = _optuna()
    if url is None:
        url = storage_description(None, out)
    try:
        if "://" in url:
            kwargs = {}
            if url.startswith("sqlite:"):
                path = url.split(":///", 1)[1] if ":///" in url else ""
                if path and path != ":memory:":
                    ensure_file_target(Path(path), "study database")
                kwargs = {"connect_args": {"timeout": 60}}  # two processes on one file: wait for the lock
            return _rdb_storage(optuna, url, kwargs), url
        journal = Path(url)
        ensure_file_target(journal, "study journal")
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(str(journal))), storage_description(url, out)
    except NNOSCError as exc:
        raise TuneError(f"--storage {url}: {exc}") from None
    except Exception as exc:  # SQLAlchemy / Optuna: an unknown dialect, a bad URL, a locked or corrupt file
        raise TuneError(f"--storage {url}: cannot open the study storage ({_first_line(exc)})") from None


# --- the search -------------------------------------------------------------------------------
@dataclass
class TuneSettings:
    """What a search does: ``trials`` simulated candidates (rejected ones not counted) in batches
    of ``batch``, each with ``passes`` warm-up passes of ``seconds`` (``None``: the config's) and a
    measured run of the same length; the sampler ``seed`` (0 to 2**32 - 1); the space and the objective.

    Then the hand-over (:func:`tune`): the best completed trials, best first and at most
    ``confirm_tries``, are re-run one at a time at the base config's own ``warmup.passes`` and
    ``warmup.seconds`` (what ``nnosc train`` + ``nnosc eval`` of ``best.yaml`` do), or with passes and a
    measured run of ``confirm_seconds`` each; ``confirm_seconds = 0`` hands the search's best over unchecked."""

    trials: int = 32
    batch: int = 8
    passes: int | None = 2
    seconds: float | None = 10.0
    seed: int = 0
    params: Sequence[str] | None = None
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    objective: Objective = field(default_factory=Objective)
    max_rejections: int = 50  # consecutive rejected candidates per batch slot before giving up
    confirm_seconds: float | None = None  # None: the base config's lengths; 0: no confirmation
    confirm_tries: int = 3  # trials re-run before none is handed over


@dataclass
class TuneResult:
    study_name: str
    storage: str
    out: Path
    trials_added: int
    completed: int
    failed: int
    rejected: int
    best_number: int | None
    best_value: float | None
    best_params: dict
    wall_seconds: float
    files: list[Path]
    handed_over: int | None = None  # the trial this run wrote to best.yaml (None: best.yaml not written)
    confirmation: dict = field(default_factory=dict)  # best.json's "confirmation" (status, lengths, runs)


#: The fingerprint's layout; a study whose fingerprint has another was made by another nnosc version.
_FINGERPRINT_FORMAT = 2
#: Config keys that cannot change a trial's score: names, logging and progress, the sections other
#: commands read (identify, run on hardware, the safety layer of a real robot), and settings of speed
#: alone (threads: each robot's simulation is independent of them; the batch size is the tuner's own).
_SCORE_FREE = (
    "name",
    "logging",
    "identify",
    "online",
    "safety",
    "plant.threads",
    "run.threads",
    "run.batch_size",
    "run.stability_policy",  # a candidate is checked with "raise" whatever the config says
    "run.saturation_limit",  # only a run's status reads it; the score penalises saturation itself
)


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one dict of dotted keys (lists are values)."""
    if not isinstance(data, dict):
        return {prefix: data}
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _library_version() -> str:
    """The part of the library's version within which scores are comparable: the major version, or
    ``major.minor`` for 0.x (whose minors may change a score)."""
    from torch_nnosc import __version__

    parts = __version__.split("+")[0].split(".")[:2]
    return parts[0] if parts[0] != "0" or len(parts) < 2 else f"0.{parts[1]}"


def _robot_digest(model: str) -> str:
    """SHA-256 of the robot's model file (an embedded robot's asset, or a user's file, as checkpoints
    record it: a moved file with the same bytes is the same robot) and of its sidecar, if any."""
    from torch_nnosc.model.robot import robot_path
    from torch_nnosc.model.sidecar import sidecar_path
    from torch_nnosc.workflow.checkpoint import file_sha256

    path = robot_path(model)
    side = sidecar_path(path)  # what the file lacks is part of the arm: a changed sidecar is another robot
    return f"sha256:{file_sha256(path)}" + (f"+sidecar:{file_sha256(side)}" if side.is_file() else "")


def _fingerprint(cfg, space, settings: TuneSettings) -> dict:
    """What must match for trials of one study to be comparable: the library version, the space, the
    objective and every key of the evaluation config that can change a score (``config``, dotted
    keys), the robot as its model file's content. The searched keys are left out (the trials vary
    them), except the axes of a six-vector gain that the space does not set and the base of a scale
    factor (the posture gains: a trial's factor multiplies it)."""
    config = _flatten(config_to_dict(cfg))
    for key in list(config):
        if any(key == k or key.startswith(f"{k}.") for k in _SCORE_FREE):
            del config[key]
    config["robot.model"] = _robot_digest(cfg.robot.model)
    for key, params in _keys(space).items():
        if any(p.scale for p in params):
            continue  # a factor's trials vary the gain, but their values mean base x factor: the base stays
        base = config.pop(key, None)
        if all(p.part == "all" for p in params):
            continue
        kept: list = list(base) if isinstance(base, list) else [base] * 6
        for p in params:
            part = _PARTS[p.part]
            kept[part] = [None] * (part.stop - part.start)
        if any(v is not None for v in kept):
            config[key] = kept
    return json.loads(
        json.dumps(
            {
                "format": _FINGERPRINT_FORMAT,
                "version": _library_version(),
                "space": [p.as_dict() for p in space],
                "objective": dataclasses.asdict(settings.objective),
                "config": config,
            }
        )
    )


def _fingerprint_problem(saved: Any, fingerprint: dict, limit: int = 8) -> str | None:
    """Why a study's saved fingerprint does not match this search's (``None`` when it does)."""
    if not isinstance(saved, dict) or saved.get("format") != _FINGERPRINT_FORMAT:
        return "was made by another version of nnosc tune (its fingerprint has another format)"
    if saved.get("version") != fingerprint["version"]:
        return f"was made by nnosc {saved.get('version')} (this is {fingerprint['version']}): its scores may differ"
    if saved == fingerprint:
        return None
    old, new = saved.get("config") or {}, fingerprint["config"]
    differ = [k for k in ("space", "objective") if saved.get(k) != fingerprint[k]]
    differ += [k for k in [*new, *(k for k in old if k not in new)] if old.get(k, ...) != new.get(k, ...)]

    def shown(key: str) -> str:
        if key in ("space", "objective"):
            return key
        values = (old.get(key, "unset"), new.get(key, "unset"))
        return f"{key} ({' here, '.join(_short(v) for v in values[::-1])} in the study)"

    names = ", ".join(shown(k) for k in differ[:limit])
    more = f" and {len(differ) - limit} more" if len(differ) > limit else ""
    return f"was created with another {names}{more}"


def _short(value: Any, width: int = 40) -> str:
    text = json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _evaluation_config(cfg, settings: TuneSettings):
    ev = copy.deepcopy(cfg)
    if settings.passes is not None:
        ev.warmup.passes = settings.passes
    if settings.seconds is not None:
        ev.warmup.seconds = settings.seconds
    ev.logging.tensorboard = False
    ev.logging.model_stride = 0  # the networks-vs-model comparison only costs time here
    ev.run.batch_size = 1
    return ev.validate("tune evaluation config")


def _start_values(cfg, space) -> dict[str, float]:
    """The base config's gains as a candidate (the mean over the axes a parameter sets; a factor 1),
    clipped into the search ranges."""
    out = {}
    for p in space:
        if p.scale:
            out[p.name] = min(max(1.0, p.low), p.high)
            continue
        base = _base(cfg, p.key)
        axes = base[_PARTS[p.part]] if isinstance(base, list) else [base]
        out[p.name] = min(max(sum(axes) / len(axes), p.low), p.high)
    return out


def tune(
    cfg: ExperimentConfig,
    settings: TuneSettings,
    out: str | Path,
    storage: str | None = None,
    study_name: str | None = None,
    evaluate: Callable | None = None,
    progress: bool = False,
    report: Callable[[str], None] | None = log.info,
) -> TuneResult:
    """Run ``settings.trials`` more trials of the study ``study_name`` (default ``cfg.name``) in
    ``storage`` (default ``sqlite:///OUT/study.db``), write the outputs into ``out``.

    ``cfg`` is the base config (validated, one gain set); its warm-up lengths are replaced by
    ``settings.passes`` / ``settings.seconds`` for the evaluation only (``best.yaml`` keeps them).
    ``evaluate(batch_config, progress)`` defaults to :func:`evaluate_batch`; it runs the hand-over's
    confirmations too (batches of one robot).

    ``best.yaml`` is written once, after the search, for the first of the best trials whose
    confirmation is "ok" (:class:`TuneSettings`); when none is, no ``best.yaml`` is written (one from
    an earlier run is left as it was) and ``result.handed_over`` is ``None``. ``best.json`` records
    the confirmation runs.
    """
    optuna = _optuna()
    wall0 = time.perf_counter()
    evaluate = evaluate or evaluate_batch
    space, ev_cfg, conf_cfg, out, prepared = _prepare(cfg, settings, out)
    store, where = open_storage(storage, out)
    study_name = study_name or cfg.name
    study, existing, notes = _open_study(optuna, store, where, study_name, cfg, ev_cfg, space, settings)
    if study.user_attrs.get("nnosc_storage") != where:  # best.json names it: whose outputs --out holds
        study.set_user_attr("nnosc_storage", where)
    notes = [*prepared, *notes]
    if report:
        report(
            f"tuning {cfg.controller.type} on {cfg.robot.model}: {settings.trials} trials in batches of "
            f"{settings.batch}, {ev_cfg.warmup.passes} warm-up passes + 1 measured run of {ev_cfg.warmup.seconds:g} s "
            f"each; {len(space)} parameters; study {study_name!r} in {where} ({existing} trials so far) -> {out}"
        )
        if conf_cfg is not None:
            report(
                f"then up to {settings.confirm_tries} of the best trials are re-run alone at {_passes(conf_cfg)} "
                f"warm-up passes + the measured run of {conf_cfg.warmup.seconds:g} s each, and the first that is ok "
                "is written to best.yaml"
            )
        for line in notes:
            report(line)
    view = _SearchProgress(study, settings.trials, progress, report)
    counts = _Counts()
    files: list[Path] = []
    try:
        while counts.added < settings.trials:
            size = min(settings.batch, settings.trials - counts.added)
            _run_batch(study, ev_cfg, space, settings, size, evaluate, view.phase, counts)
            files = write_outputs(study, cfg, space, out)
            view.batch_done(size, f"{counts.added}/{settings.trials} trials ({counts})")
        handed, confirmation = _hand_over(study, conf_cfg, space, settings, evaluate, view)
    finally:
        view.close()
    best = _best(study)
    if best is not None:
        if handed is None:  # said by the caller (nnosc tune: in its error line)
            confirmation["best_yaml"] = _earlier_best_yaml(out / "best.yaml")
        else:
            confirmation["best_yaml"] = f"written: trial {handed.number}"
        written = _write_best(study, handed, cfg, space, out, confirmation)
        files = [*files, *(f for f in written if f not in files)]
    return TuneResult(
        study_name,
        where,
        out,
        counts.added,
        counts.completed,
        counts.failed,
        counts.rejected,
        best.number if best else None,
        best.value if best else None,
        dict(best.params) if best else {},
        time.perf_counter() - wall0,
        files,
        handed.number if handed is not None else None,
        confirmation,
    )


def _hand_over(
    study,
    conf_cfg: ExperimentConfig | None,
    space: tuple[SearchParam, ...],
    settings: TuneSettings,
    evaluate: Callable,
    view: _SearchProgress,
):
    """The trial ``best.yaml`` is written for and best.json's ``confirmation``: the best completed
    trials re-run one at a time at ``conf_cfg``'s lengths until one is "ok" (at most
    ``settings.confirm_tries``; ``(None, ...)`` when none is), or the search's best unchecked when
    ``conf_cfg`` is ``None``. One line per run through ``view``."""
    from optuna.trial import TrialState

    best = _best(study)
    if best is None:
        return None, {}
    if conf_cfg is None:
        view.say(
            f"confirmation skipped (confirm seconds 0): best.yaml gets the search's best, trial {best.number}, "
            "unchecked at the lengths it will run"
        )
        return best, {"status": "skipped", "trial": best.number, "runs": []}
    passes, seconds = _passes(conf_cfg), conf_cfg.warmup.seconds
    lengths = f"{passes} warm-up passes of {seconds:g} s + the measured run of {seconds:g} s"
    done = sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: (t.value, t.number))
    confirmation: dict[str, Any] = {"status": "none confirmed", "trial": None, "passes": passes, "seconds": seconds}
    runs: list[dict] = []
    confirmation["runs"] = runs
    for trial in done[: settings.confirm_tries]:
        run = _confirm(trial, conf_cfg, space, evaluate, view)
        runs.append(run)
        shown = f"max |e_pos| {run['max_pos_mm']:.3f} mm" if run["max_pos_mm"] is not None else run["message"][:200]
        view.say(
            f"confirmation of trial {trial.number} (search score {trial.value:.3f} mm) at {lengths}: "
            f"{run['status']}, {shown} ({run['wall_s']:.1f} s wall)"
        )
        if run["status"] == "ok":
            confirmation.update(status="confirmed", trial=trial.number)
            return trial, confirmation
    return None, confirmation


def _confirm(trial, conf_cfg: ExperimentConfig, space: tuple[SearchParam, ...], evaluate: Callable, view) -> dict:
    """One trial's gains run alone at ``conf_cfg``'s lengths: best.json's record of it."""
    record: dict[str, Any] = {
        "trial": trial.number,
        "status": "ok",
        "max_pos_mm": None,
        "passes": _passes(conf_cfg),
        "seconds": conf_cfg.warmup.seconds,
        "wall_s": 0.0,
        "message": "",
    }
    try:
        cand = with_gains(conf_cfg, space, {p.name: trial.params[p.name] for p in space})
        cand.validate(f"confirmation of trial {trial.number}")
    except ConfigError as exc:  # e.g. a check of the longer run's lengths the search never met
        record.update(status="refused", message=str(exc)[:500])
        return record
    t0 = time.perf_counter()
    results = evaluate(cand, lambda text, done, total: view.phase(f"confirming #{trial.number}: {text}", done, total))
    record["wall_s"] = round(time.perf_counter() - t0, 2)
    if len(results) != 1:
        raise TuneError(f"the confirmation's evaluation returned {len(results)} results for one robot")
    (r,) = results
    record["message"] = r.message[:500]
    if r.diverged:
        record["status"] = "diverged"
    elif not math.isfinite(r.max_pos_mm):
        record.update(status="no result", message=r.message[:500] or "the measured run gave no error")
    else:
        record.update(status=r.status, max_pos_mm=float(r.max_pos_mm))
    return record


_HEADER = re.compile(r"^# Tuned by nnosc tune: study (?P<study>.+?), (?:best of \d+ trials: )?trial (?P<trial>\d+)")


def _earlier_best_yaml(path: Path) -> str:
    """What a ``best.yaml`` this run leaves as it was holds (``"not written"`` when there is none)."""
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            head = [fh.readline() for _ in range(12)]
    except FileNotFoundError:
        return "not written"
    except OSError as exc:
        return f"not written; the file there is left as it was ({_first_line(exc)})"
    match = _HEADER.match(head[0])
    if match is None:
        return "not written; the file there is not nnosc tune's and is left as it was"
    confirmed = "confirmed then" if any(line.startswith("# Confirmed:") for line in head) else "not confirmed"
    return (
        f"not written; the file there is from earlier (trial {match['trial']} of study {match['study']}, "
        f"{confirmed}) and is left as it was"
    )


@dataclass
class _Counts:
    """The trials of this call: simulated (``added``: ``completed`` + ``failed``) and ``rejected``."""

    added: int = 0
    completed: int = 0
    failed: int = 0
    rejected: int = 0

    def __str__(self) -> str:
        return f"{self.completed} ok, {self.failed} failed, {self.rejected} rejected"


def _prepare(
    cfg: ExperimentConfig, settings: TuneSettings, out: str | Path
) -> tuple[tuple[SearchParam, ...], ExperimentConfig, ExperimentConfig | None, Path, list[str]]:
    """Everything checked before the study is opened: the settings, the search space against the base
    config, the evaluation and confirmation configs and the output files; ``(space, evaluation config,
    confirmation config or None, out, lines to report)``."""
    from torch_nnosc.model.robot import load_robot

    if settings.trials < 1 or settings.batch < 1:
        raise TuneError(f"--trials and --batch must be >= 1, got {settings.trials} and {settings.batch}")
    check_seed(settings.seed)
    robot = load_robot(cfg.robot.model, cfg.robot.ee_site)
    space = search_space(cfg.controller.type, settings.params, settings.ranges, redundant=robot.is_redundant)
    for p in space:
        _base(cfg, p.key)
    ev_cfg = _evaluation_config(cfg, settings)
    notes = []
    posture = [p for p in space if p.scale]
    problem = _posture_problem(ev_cfg, posture, robot.n_dof) if posture else None
    if problem:
        named = sorted({p.name for p in posture} & {*(settings.params or ()), *settings.ranges})
        if named:
            raise TuneError(f"{', '.join(named)}: {problem}")
        space = tuple(p for p in space if not p.scale)
        notes.append(f"the posture gains are not searched: {problem}")
    conf_cfg = _confirmation_config(cfg, settings)  # a length the config refuses fails here, not after the search
    out_dir = ensure_dir(Path(out))
    for name in OUTPUT_FILES:
        ensure_file_target(out_dir / name)
    return space, ev_cfg, conf_cfg, out_dir, notes


def _posture_problem(ev_cfg: ExperimentConfig, posture: Sequence[SearchParam], n_dof: int) -> str | None:
    """Why a batch config cannot give each robot its own per-joint posture gains, or ``None``: the
    config's per-robot ``controller.null_space`` gains are read back as the controller reads them,
    for 2 robots and for ``n_dof`` robots (where one value per robot could pass for one per joint)."""
    from torch_nnosc._checks import gain_tensor

    for B in sorted({2, n_dof}):
        rows = [{p.name: float(b + 1) for p in posture} for b in range(B)]
        try:
            got = with_gains(ev_cfg, posture, rows).null_space_gains(n_dof)
            for p in posture:
                leaf = p.key.rsplit(".", 1)[1]
                base = [float(v) for v in np.broadcast_to(np.asarray(_base(ev_cfg, p.key), dtype=float), (n_dof,))]
                want = torch.tensor([[v * (b + 1) for v in base] for b in range(B)], dtype=torch.float64)
                value = gain_tensor(getattr(got, leaf), p.key, B, n_dof, allow_zero=True)
                if value.shape != want.shape or not torch.allclose(value, want):
                    raise ConfigError(f"{p.key}: robot b gets {value[1].tolist()}, not its own {want[1].tolist()}")
        except ConfigError as exc:
            return (
                f"this build cannot give each robot of a batch its own per-joint controller.null_space gains "
                f"({_first_line(exc)}); leave them out of --params"
            )
    return None


def _confirmation_config(cfg: ExperimentConfig, settings: TuneSettings) -> ExperimentConfig | None:
    """The base config at the hand-over's lengths (one robot, no TensorBoard), or ``None`` when
    ``settings.confirm_seconds`` is 0."""
    seconds, tries = settings.confirm_seconds, settings.confirm_tries
    if seconds is not None and (
        isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) or seconds < 0
    ):
        raise TuneError(f"--confirm-seconds must be a finite number >= 0, got {seconds!r}")
    if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
        raise TuneError(f"confirm_tries must be an integer >= 1, got {tries!r}")
    if seconds == 0:
        return None
    conf = copy.deepcopy(cfg)
    if seconds is not None:
        conf.warmup.seconds = float(seconds)
    conf.logging.tensorboard = False
    conf.logging.model_stride = 0
    conf.run.batch_size = 1
    return conf.validate("tune confirmation config")


def _open_study(
    optuna,
    store,
    where: str,
    study_name: str,
    cfg: ExperimentConfig,
    ev_cfg: ExperimentConfig,
    space: tuple[SearchParam, ...],
    settings: TuneSettings,
):
    """Create or load the study, check that it is nnosc tune's and that its trials are comparable with
    this search's (both before anything is written to it), recover the trials a killed or interrupted
    run lost (:func:`_recover`) and set its sampler (a new study starts with the base config's gains);
    ``(study, trials it held, lines to report)``."""
    try:
        study = optuna.create_study(storage=store, study_name=study_name, direction="minimize", load_if_exists=True)
    except Exception as exc:
        raise TuneError(f"study {study_name!r} in {where}: {_first_line(exc)}") from None
    if study.directions != [optuna.study.StudyDirection.MINIMIZE]:
        raise TuneError(f"study {study_name!r} in {where} is not a minimisation of one value, as nnosc tune's is")
    fingerprint = _fingerprint(ev_cfg, space, settings)
    # trials before attributes: a study another nnosc tune has just created gets its fingerprint before
    # its first trial, so seen in this order it never looks foreign
    had_trials = bool(study.get_trials(deepcopy=False))
    attrs = study.user_attrs
    if "nnosc_tune" not in attrs:
        if had_trials or attrs:
            raise TuneError(
                f"study {study_name!r} in {where} was not made by nnosc tune (it has "
                f"{'trials' if had_trials else 'attributes'} but no nnosc_tune fingerprint): use --study NAME "
                "or another --storage"
            )
        study.set_user_attr("nnosc_tune", fingerprint)
        study.set_user_attr("base_config", json.loads(json.dumps(config_to_dict(cfg))))
        attrs = study.user_attrs  # read back: another process may have set its own at the same time
    problem = _fingerprint_problem(attrs.get("nnosc_tune"), fingerprint)
    if problem:
        raise TuneError(
            f"study {study_name!r} in {where} {problem}: trials of one study must be comparable "
            "(use --study NAME or another --storage for a new search)"
        )
    existing = len(study.trials)
    notes = _recover(study)
    study.sampler = optuna.samplers.TPESampler(
        seed=_sampler_seed(settings.seed, existing), multivariate=True, constant_liar=True
    )
    if existing == 0:
        study.enqueue_trial(_start_values(cfg, space), user_attrs={"start": True}, skip_if_exists=True)
    return study, existing, notes


_SEED_MAX = 2**32 - 1  # numpy's, which Optuna's samplers seed


def check_seed(seed: Any) -> int:
    """``seed`` if it is an integer in ``[0, 2**32 - 1]``, else a :class:`TuneError`."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= _SEED_MAX:
        raise TuneError(f"--seed must be an integer from 0 to {_SEED_MAX}, got {seed!r}")
    return seed


def _sampler_seed(seed: int, existing: int) -> int:
    """The sampler's seed for a run that finds ``existing`` trials: another one for each resumed run
    (a resumed run must not repeat the first run's proposals), wrapped into the seed range."""
    return (seed + 1_000_003 * existing) % (_SEED_MAX + 1)


# --- trials a killed process left running -----------------------------------------------------
def _owner() -> dict:
    """Who runs a trial: this process's pid, the host name and the pid namespace (two containers with
    one host name have their own pids)."""
    try:
        namespace = os.readlink("/proc/self/ns/pid")
    except OSError:  # not Linux
        namespace = ""
    return {"host": socket.gethostname(), "ns": namespace, "pid": os.getpid()}


def _owner_alive(owner: Any) -> bool | None:
    """Whether the process that owns a trial still runs: ``None`` when this process cannot tell (no
    owner recorded, another host or pid namespace, or a platform without ``kill(pid, 0)``)."""
    here = _owner()
    if not isinstance(owner, dict) or not isinstance(owner.get("pid"), int) or os.name == "nt":
        return None
    if (owner.get("host"), owner.get("ns")) != (here["host"], here["ns"]):
        return None
    if owner["pid"] == here["pid"]:
        return True
    try:
        os.kill(owner["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    except OSError:
        return None
    return True


def _requeue(study, trial) -> None:
    """Enqueue ``trial``'s gains again (a start trial stays the start trial)."""
    user_attrs: dict[str, Any] = {"requeued_from": trial.number}
    if trial.user_attrs.get("start"):
        user_attrs["start"] = True
    study.enqueue_trial(dict(trial.params), user_attrs=user_attrs)


def _recover(study) -> list[str]:
    """Fail and re-queue the trials a killed process left RUNNING on this host (their owner is not
    alive), leave the others alone (they may be another live process's), and re-queue the start
    trial when an interruption lost it; returns what to report, one line each."""
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import Trial, TrialState

    notes: list[str] = []
    trials = study.get_trials(deepcopy=False)
    requeued, unknown = [], []
    for t in trials:
        if t.state != TrialState.RUNNING:
            continue
        owner = t.user_attrs.get("owner")
        if _owner_alive(owner) is not False:  # perhaps a live process's: never taken from it
            unknown.append(t.number)
            continue
        try:  # told failed here only while still RUNNING: of two resuming processes, one re-queues it
            Trial(study, t._trial_id).set_user_attr(
                "failure", f"abandoned: process {owner['pid']} on {owner['host']} ended without finishing it"
            )
            study.tell(t.number, state=TrialState.FAIL)
        except (UpdateFinishedTrialError, ValueError):  # another resuming process has just finished it
            continue
        if t.params:  # asked, but not one gain suggested yet: nothing to evaluate again
            _requeue(study, t)
            requeued.append(t.number)
    if requeued:
        notes.append(f"re-queued {len(requeued)} trials left running by a process that ended: {_numbers(requeued)}")
    if unknown:
        notes.append(
            f"{len(unknown)} trials are running in another process, on another host or without an owner; left "
            f"alone: {_numbers(unknown)}"
        )
    starts = [t for t in study.get_trials(deepcopy=False) if t.user_attrs.get("start")]
    lost = all(t.state == TrialState.FAIL and t.user_attrs.get("failure") == "interrupted" for t in starts)
    if starts and lost and starts[-1].params:
        _requeue(study, starts[-1])  # an interruption is no verdict on the base config's gains
        notes.append(f"re-queued the start trial (the base config's gains), interrupted in trial {starts[-1].number}")
    return notes


def _numbers(numbers: list[int], limit: int = 8) -> str:
    more = f" and {len(numbers) - limit} more" if len(numbers) > limit else ""
    return ", ".join(f"#{n}" for n in numbers[:limit]) + more


def _run_batch(
    study,
    ev_cfg: ExperimentConfig,
    space: tuple[SearchParam, ...],
    settings: TuneSettings,
    size: int,
    evaluate: Callable,
    phase: Callable[[str, int, int], None],
    counts: _Counts,
) -> None:
    """Ask ``size`` admissible candidates, simulate them as one batch and tell Optuna each robot's result.
    On any error (Ctrl-C included) the batch's trials are told failed and the error goes on."""
    from optuna.trial import TrialState

    pending: list = []  # (trial, values) of the batch, until told
    try:
        _ask_candidates(study, ev_cfg, space, settings, size, pending, counts)
        batch_cfg = with_gains(ev_cfg, space, [v for _, v in pending]).validate("tune batch config")
        products = config_stability_products(batch_cfg)
        t0 = time.perf_counter()
        results = evaluate(batch_cfg, phase)
        seconds = time.perf_counter() - t0
        if len(results) != len(pending):
            raise TuneError(f"the evaluation returned {len(results)} results for {len(pending)} candidates")
        _tell_results(study, pending, results, seconds, settings.objective, counts)
        pending = []
        counts.added += size
        log.debug("batch of %d in %.1f s, worst-robot products %s", size, seconds, products)
    except BaseException as exc:
        for trial, _ in pending:  # the running batch is lost, and told so (the others are kept)
            try:
                trial.set_user_attr("failure", "interrupted" if isinstance(exc, KeyboardInterrupt) else "error")
                study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            except Exception:  # noqa: S110 - the storage itself may be what failed
                pass
        raise


def _ask_candidates(
    study,
    ev_cfg: ExperimentConfig,
    space: tuple[SearchParam, ...],
    settings: TuneSettings,
    size: int,
    pending: list,
    counts: _Counts,
) -> None:
    """Append ``size`` candidates to ``pending``; one the config refuses (the stability products, or any
    other check) is told *pruned* and asked again, up to ``settings.max_rejections`` per slot in a row."""
    from optuna.trial import TrialState

    misses = 0
    while len(pending) < size:
        trial = study.ask()
        trial.set_user_attr("owner", _owner())  # so that a resumed run can tell a killed owner from a live one
        values = {p.name: trial.suggest_float(p.name, p.low, p.high, log=p.log) for p in space}
        problem = candidate_problem(ev_cfg, space, values)
        if problem is None:
            pending.append((trial, values))
            continue
        trial.set_user_attr("rejected", problem[:500])
        study.tell(trial, state=TrialState.PRUNED)
        counts.rejected += 1
        misses += 1
        if misses >= settings.max_rejections * size:
            raise TuneError(
                f"{misses} candidates in a row violate the stability products or the config "
                f"checks (last: {problem[:200]}): narrow the search ranges"
            )


def _tell_results(
    study, pending: list, results: list[RobotResult], seconds: float, objective: Objective, counts: _Counts
) -> None:
    """Each candidate's robot result as its trial's attributes and score (a diverged robot: failed)."""
    from optuna.trial import TrialState

    batch_id = pending[0][0].number  # a batch is named by its first trial
    for b, ((trial, _), r) in enumerate(zip(pending, results, strict=True)):
        attrs = {
            "batch": batch_id,
            "robot": b,
            "batch_size": len(pending),
            "batch_wall_s": round(seconds, 2),
            "diverged": r.diverged,
        }
        if r.diverged:
            attrs["failure"] = r.message[:500]
        else:
            attrs.update(
                max_pos_mm=r.max_pos_mm,
                max_torque_step=r.max_torque_step,
                torque_step_ratio=r.torque_step_ratio,
                saturation_fraction=r.saturation_fraction,
            )
        for k, v in attrs.items():
            trial.set_user_attr(k, v)
        score = objective.score(r) if not r.diverged else math.nan
        if r.diverged or not math.isfinite(score):
            study.tell(trial, state=TrialState.FAIL)
            counts.failed += 1
        else:
            study.tell(trial, score)
            counts.completed += 1


class _SearchProgress:
    """What a search shows: a tqdm bar of the trials (``enabled``) with the running phase and the best
    score, or, without it, one line per batch through ``report``."""

    def __init__(self, study, total: int, enabled: bool, report: Callable[[str], None] | None):
        self.study, self.report = study, report
        self.bar = None
        self.last_update = 0.0
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="tune", unit="trial", dynamic_ncols=True, file=sys.stderr)

    def best_text(self) -> str:
        try:
            b = self.study.best_trial
        except ValueError:
            return "best -"
        return f"best {b.value:.3f} mm (#{b.number})"

    def phase(self, text: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if self.bar is not None and (done == total or now - self.last_update > 0.5):
            self.last_update = now
            self.bar.set_postfix_str(f"{text} {100 * done / max(total, 1):3.0f}% | {self.best_text()}", refresh=True)

    def batch_done(self, size: int, line: str) -> None:
        if self.bar is not None:
            self.bar.update(size)
            self.bar.set_postfix_str(self.best_text(), refresh=True)
        self.say(f"{line}: {self.best_text()}")

    def say(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        elif self.report:
            self.report(line)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _best(study):
    try:
        return study.best_trial
    except ValueError:
        return None


# --- outputs ----------------------------------------------------------------------------------
class _Dumper(yaml.SafeDumper):
    pass


def _flow_numbers(dumper, data):
    flow = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _flow_numbers)


def best_config(cfg: ExperimentConfig, space: Sequence[SearchParam], params: dict[str, float]) -> ExperimentConfig:
    """The base config with one trial's gains: a complete, validated single-robot config."""
    best = with_gains(cfg, space, params)
    best.run.batch_size = 1
    best.name = f"{cfg.name}_tuned"
    return best.validate("best config")


def write_outputs(study, cfg, space: Sequence[SearchParam], out: Path) -> list[Path]:
    """What the search writes after every batch: ``trials.csv``, ``history.png`` and
    ``importances.png`` (with at least two completed trials) and, once a trial has completed,
    ``best.json`` (the search's best, its confirmation pending); each written atomically.
    ``best.yaml`` is the hand-over's alone (:func:`tune`)."""
    files = [_write_csv(study, out / "trials.csv")]
    if _best(study) is not None:
        files += _write_best(study, None, cfg, space, out, {"status": "pending", "trial": None, "runs": []})
    files += _write_plots(study, out)
    return files


def _write_best(study, handed, cfg, space, out: Path, confirmation: dict) -> list[Path]:
    """``best.json`` (the trial handed over, else the search's best, with ``confirmation``) and, for a
    trial ``handed`` over, ``best.yaml`` with the confirmation in its header."""
    search_best = _best(study)
    shown = handed if handed is not None else search_best
    evaluated = study.user_attrs.get("nnosc_tune", {}).get("config", {})
    warm = {k: evaluated[f"warmup.{k}"] for k in ("passes", "seconds") if f"warmup.{k}" in evaluated}
    files = []
    if handed is not None:
        text = _best_yaml_header(study, handed, cfg, space, warm, confirmation)
        good = best_config(cfg, space, {p.name: handed.params[p.name] for p in space})
        text += yaml.dump(config_to_dict(good), Dumper=_Dumper, sort_keys=False)
        files.append(atomic_write_text(out / "best.yaml", text))
    summary = {
        "study": study.study_name,
        "storage": study.user_attrs.get("nnosc_storage"),
        "trial": shown.number,
        "score_mm": shown.value,
        "params": dict(shown.params),
        "measured": {k: v for k, v in shown.user_attrs.items() if k not in ("start", "owner", "requeued_from")},
        "evaluation": {"warmup": warm},
        "search_best": search_best.number,
        "handed_over": handed.number if handed is not None else None,
        "confirmation": confirmation,
        "trials": len(study.trials),
        "states": {s: sum(t.state.name == s for t in study.trials) for s in ("COMPLETE", "FAIL", "PRUNED", "RUNNING")},
    }
    return [*files, atomic_write_json(out / "best.json", summary)]


def _best_yaml_header(study, handed, cfg, space, warm: dict, confirmation: dict) -> str:
    """best.yaml's comment: the trial, its search score, the confirmation and how to reproduce both."""
    search = (
        f"--set warmup.passes={warm.get('passes')} --set warmup.seconds={warm.get('seconds')}" if warm else ""
    ).strip()
    lines = [
        f"# Tuned by nnosc tune: study {study.study_name!r}, trial {handed.number} of {len(study.trials)} trials,",
        f"# score {handed.value:.4f} mm (max |e_pos| {handed.user_attrs.get('max_pos_mm', math.nan):.4f} mm on its "
        "measured run, plus penalties).",
        "# Searched: " + ", ".join(f"{p.name} = {handed.params[p.name]:.6g}" for p in space),
    ]
    runs = confirmation.get("runs", [])
    if confirmation.get("status") == "confirmed":
        run = runs[-1]
        own = run["seconds"] == cfg.warmup.seconds
        whose = " (the lengths of this file)" if own else ""
        lines.append(
            f"# Confirmed: re-run alone at {run['passes']} warm-up passes of {run['seconds']:g} s + the measured "
            f"run of {run['seconds']:g} s{whose}:\n#   ok, max |e_pos| {run['max_pos_mm']:.4f} mm."
        )
        before = [f"trial {r['trial']} {r['status']}" for r in runs[:-1]]
        if before:
            lines.append("#   Not handed over before it (best first): " + ", ".join(before) + ".")
        lines.append(
            "#   nnosc train --config best.yaml --out DIR"
            + ("" if own else f" --set warmup.seconds={run['seconds']:g}")
            + " && nnosc eval --checkpoint DIR/last.pt"
            + ("" if own else f" --set warmup.seconds={run['seconds']:g}")
        )
    else:
        lines.append("# Not confirmed: its re-run at the lengths this file runs was skipped (--confirm-seconds 0).")
    lines += [
        f"# The search measured each candidate after {warm.get('passes')} warm-up passes of {warm.get('seconds')} s;",
        f"# this file keeps the base config's warm-up ({cfg.warmup.passes} x {cfg.warmup.seconds:g} s). To reproduce",
        "# the trial:",
        f"#   nnosc train --config best.yaml --out DIR {search} && nnosc eval --checkpoint DIR/last.pt {search}",
    ]
    return "\n".join(lines) + "\n"


def _write_csv(study, path: Path) -> Path:
    """The columns of ``study.trials_dataframe()`` (number, value, datetimes, duration, params_*,
    user_attrs_*, state), written with the csv module (no pandas needed)."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    head = [
        "number",
        "value",
        "datetime_start",
        "datetime_complete",
        "duration",
        *(f"params_{k}" for k in params),
        *(f"user_attrs_{k}" for k in attrs),
        "state",
    ]

    def cell(v: Any) -> Any:
        if v is None:
            return ""
        if isinstance(v, datetime):
            return v.isoformat(sep=" ")
        if isinstance(v, (dict, list)):
            return json.dumps(v)
        return v

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for t in trials:
        duration = (
            (t.datetime_complete - t.datetime_start).total_seconds()
            if t.datetime_complete and t.datetime_start
            else None
        )
        w.writerow(
            [
                t.number,
                cell(t.value),
                cell(t.datetime_start),
                cell(t.datetime_complete),
                cell(duration),
                *(cell(t.params.get(k)) for k in params),
                *(cell(t.user_attrs.get(k)) for k in attrs),
                t.state.name,
            ]
        )
    return atomic_write_text(path, buf.getvalue())


def _save_axes(ax, path: Path) -> Path:
    fig = ax.figure
    fig.set_size_inches(8, 5)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def _write_plots(study, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    from optuna.trial import TrialState
    from optuna.visualization import matplotlib as ovm

    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    files = []
    if done:
        ax = ovm.plot_optimization_history(study, target_name="score [mm]")
        if min(t.value for t in done) > 0:
            ax.set_yscale("log")  # a poor start and a good best differ by decades
        ax.set_title(f"{study.study_name}: optimisation history ({len(done)} completed trials)")
        files.append(_save_axes(ax, out / "history.png"))
    if len(done) >= 2:
        try:
            ax = ovm.plot_param_importances(study, target_name="score [mm]")  # PED-ANOVA: deterministic
        except (
            ImportError,
            RuntimeError,
            ValueError,
            ZeroDivisionError,
        ) as exc:  # e.g. every completed trial scored the same
            log.warning("parameter importances not plotted: %s", _first_line(exc))
        else:
            files.append(_save_axes(ax, out / "importances.png"))
    return files
