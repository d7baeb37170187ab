"""Checkpoints: atomic saves, safe loads, and controllers rebuilt from saved weights.

A checkpoint is a plain dictionary of tensors, numbers, strings and lists (no pickled objects),
so it loads with ``torch.load(path, weights_only=True)`` and nothing in it can execute code:

    format, format_version, package_version, created   provenance
    controller_type, robot, batch_size                   what it fits
    config                                               the full ExperimentConfig as plain data
    state_dict                                           weights Ŵ, V̂, gains, observer/filter state
    pass_index, passes, metrics                          warm-up progress (per-pass RunMetrics dicts)
    plant_rng                                            the measurement-noise generator (exact resume)
    identification                                       written by ``nnosc identify``: the fit's report

:func:`save_checkpoint` writes through :func:`torch_nnosc._io.atomic_write` (temporary file,
fsync, rename, fsync of the folder), so a crash or a kill mid-save leaves the previous file intact.

:func:`load_controller` rebuilds the controller. By default it **starts fresh**: the learned
weights are loaded and the observer and filters are reset (the arm of a new run is at rest,
wherever the saved run ended); ``continue_run=True`` keeps the saved observer/filter state too
(resuming the very run that was saved).
"""

from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import torch

from torch_nnosc import __version__
from torch_nnosc._checks import check_bool, positive_int
from torch_nnosc._io import atomic_write, atomic_write_text, cache_dir
from torch_nnosc.choices import ControllerType
from torch_nnosc.control.controllers import TaskSpaceController
from torch_nnosc.errors import CheckpointError, ConfigError
from torch_nnosc.model.robot import EMBEDDED_ROBOTS
from torch_nnosc.model.sidecar import sidecar_path
from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.config import ExperimentConfig, apply_overrides, config_from_dict, config_to_dict

__all__ = ["LoadedController", "save_checkpoint", "load_checkpoint", "load_controller", "load_weights_", "file_sha256"]

FORMAT = "torch_nnosc.checkpoint"  # the file format's name (0.1.0 on), not a module path
FORMAT_VERSION = 2
_REQUIRED = {
    "format": str,
    "format_version": int,
    "controller_type": str,
    "batch_size": int,
    "config": dict,
    "state_dict": dict,
    "pass_index": int,
}
_OPTIONAL = {"robot": str, "passes": int, "metrics": list, "plant_rng": dict, "identification": dict}
# learned or run-time state; every other buffer (gains, bounds, model parameters) follows the config
_WEIGHT_KEYS = ("networks.",)
_RUN_STATE_KEYS = tuple(
    ["observer.z", "observer.q_hat", "observer.initialized"]
    + [f"{f}.{k}" for f in ("velocity_filter", "posture_filter") for k in ("q_prev", "stages", "initialized")]
)  # exact names: a filter's alpha is a gain and follows the config


def save_checkpoint(
    path: str | os.PathLike,
    controller: TaskSpaceController,
    cfg: ExperimentConfig,
    pass_index: int,
    passes: int,
    metrics: list[dict] | None = None,
    plant_rng: dict | None = None,
    identification: dict | None = None,
) -> Path:
    """Write a checkpoint atomically (temp file + fsync + rename). Returns the path.

    Raises :class:`CheckpointError` for a ``controller`` that is not a torch_nnosc controller or a
    ``cfg`` that is not a config, before anything is written."""
    if not isinstance(controller, TaskSpaceController):
        raise CheckpointError(
            f"save_checkpoint: controller must be a torch_nnosc controller, got {type(controller).__name__}"
        )
    if not isinstance(cfg, ExperimentConfig):
        raise CheckpointError(f"save_checkpoint: cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    if Path(path).suffix == ".arrows":
        raise CheckpointError(f"save_checkpoint: {path} is a recording's name: a recording is never replaced")
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "controller_type": cfg.controller.type,
        "robot": controller.robot.name,
        "batch_size": int(controller.batch_size),
        "config": config_to_dict(cfg),
        "state_dict": {k: v.detach().cpu().clone() for k, v in controller.state_dict().items()},
        "pass_index": int(pass_index),
        "passes": int(passes),
        "metrics": list(metrics or []),
        "plant_rng": plant_rng,
        "robot_model": model_record(cfg.robot.model),
    }
    if identification is not None:
        payload["identification"] = identification
    return atomic_write(path, lambda fh: torch.save(payload, fh))


_EMBED_BELOW_BYTES = 4 * 2**20  # a model file up to this size travels inside the checkpoint


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, in hex (a checkpoint's identity in a recording)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


_digest = file_sha256


def model_record(model: str) -> dict | None:
    """What a checkpoint keeps of a user's model file (``None`` for an embedded robot): the name it
    was given, its SHA-256 and, up to 4 MiB, its text, so that the weights are checked against (or
    run on) the arm they were learned for wherever the checkpoint is loaded."""
    if model in EMBEDDED_ROBOTS:
        return None
    path = Path(model)
    data = path.read_bytes()
    text = data.decode("utf-8", errors="replace") if len(data) <= _EMBED_BELOW_BYTES else None
    record: dict[str, Any] = {
        "name": str(model),
        "suffix": path.suffix,
        "sha256": hashlib.sha256(data).hexdigest(),
        "text": text,
    }
    side = sidecar_path(path)
    record["sidecar"] = _sidecar_record(side) if side.is_file() else None  # what the file lacked is the arm too
    return record


def _sidecar_record(path: Path) -> dict:
    text = path.read_text(encoding="utf-8", errors="replace")
    return {"sha256": hashlib.sha256(text.encode("utf-8")).hexdigest(), "text": text}


def _sidecar_differs(record: dict, model: Path) -> str | None:
    """Why the sidecar beside ``model`` is not the one the checkpoint recorded (``None``: it is)."""
    saved = record.get("sidecar")
    side = sidecar_path(model)
    now = _sidecar_record(side) if side.is_file() else None
    if (saved or {}).get("sha256") == (now or {}).get("sha256"):
        return None
    if now is None:
        return f"its sidecar {side.name} is not there"
    return f"its sidecar {side.name} differs" if saved else f"a sidecar {side.name} was added beside it"


def _saved_model_path(ckpt: dict, model: str, source: str) -> str:
    """The model file to rebuild the checkpoint's controller on: ``model`` if it holds the saved file's
    content, the saved copy (written to the cache) if ``model`` is not there; another file is refused."""
    record = ckpt.get("robot_model")
    if not isinstance(record, dict):  # a 0.1.0 checkpoint, or an embedded robot
        return model
    path = Path(model)
    if path.is_file():
        digest = _digest(path)
        if digest != record.get("sha256"):
            raise CheckpointError(
                f"{source}: holds a controller for the model file {record.get('name')!r} (sha256 "
                f"{str(record.get('sha256'))[:12]}), but {model} is another file (sha256 {digest[:12]})"
            )
        differs = _sidecar_differs(record, path)
        if differs:
            raise CheckpointError(f"{source}: holds a controller for {model} as it was saved, but {differs}")
        return model
    if not isinstance(record.get("text"), str):
        raise CheckpointError(f"{source}: its model file {model} is not there and the checkpoint holds no copy")
    recorded = record.get("sidecar")
    saved_side: dict = recorded if isinstance(recorded, dict) else {}
    side_text = saved_side.get("text")
    # one copy per model and sidecar: a copy never meets another checkpoint's sidecar
    tag = f"-{str(saved_side.get('sha256'))[:16]}" if isinstance(side_text, str) else ""
    copy_path = cache_dir() / "models" / f"{record['sha256']}{tag}{record.get('suffix') or '.xml'}"
    if not copy_path.is_file():
        atomic_write_text(copy_path, record["text"])
    side = sidecar_path(copy_path)
    if isinstance(side_text, str):
        if not side.is_file() or _sidecar_record(side)["sha256"] != saved_side.get("sha256"):
            atomic_write_text(side, side_text)
    elif side.is_file():  # left by an earlier version: this copy has no sidecar
        side.unlink()
    return str(copy_path)


def check_robot_argument(ckpt: dict, given: str, source: str) -> None:
    """``--robot`` given beside a checkpoint: its robot's name when embedded, or a file with the saved
    model's content; anything else is refused (:class:`ConfigError`), naming both."""
    record = ckpt.get("robot_model")
    if isinstance(record, dict):
        if Path(given).is_file() and _digest(Path(given)) == record.get("sha256"):
            differs = _sidecar_differs(record, Path(given))
            if differs:
                raise ConfigError(f"--robot {given}: the model file is {source}'s, but {differs}")
            return
        raise ConfigError(
            f"--robot {given}: {source} holds a controller for the model file {record.get('name')!r} "
            f"(sha256 {str(record.get('sha256'))[:12]}), not {given}"
        )
    if given != ckpt.get("robot"):
        raise ConfigError(f"--robot {given}: {source} holds a controller for {ckpt.get('robot')}")


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load and check a checkpoint with ``weights_only=True``.

    Raises:
        CheckpointError: missing, truncated or corrupt file, not a torch_nnosc checkpoint, fields
            of the wrong type; state tensors that are non-finite, sparse, quantized, on the ``meta``
            device or of a dtype other than float32/float64/bool (naming the key); a ``path`` that
            is not a path.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise CheckpointError(f"checkpoint path must be a file path (str or os.PathLike), got {type(path).__name__}")
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint not found: {path} is a folder")
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        with warnings.catch_warnings():  # torch's own warnings about a foreign pickle: the error below says it
            warnings.simplefilter("ignore")
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # torch's message explains how to load the file anyway (executing whatever it holds): never pass it on
        raise CheckpointError(
            f"{path}: truncated or corrupt checkpoint, or one that holds Python objects other than plain data "
            "(refused: a checkpoint is loaded with weights_only=True, nothing in it is executed)"
        ) from None
    except Exception as exc:  # torch raises several types for damaged archives
        detail = _plain_text(str(exc).splitlines()[0].split(". ")[0] if str(exc) else "no detail")
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({type(exc).__name__}: {detail})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a torch_nnosc checkpoint")
    for key, tp in _REQUIRED.items():
        if key not in ckpt:
            raise CheckpointError(f"{path}: checkpoint misses {key!r}")
        if not isinstance(ckpt[key], tp) or (tp is int and isinstance(ckpt[key], bool)):
            raise CheckpointError(f"{path}: {key!r} must be {tp.__name__}, found {type(ckpt[key]).__name__}")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {ckpt['format_version']}, "
            f"this torch_nnosc reads version {FORMAT_VERSION}"
        )
    for key, value in ckpt["state_dict"].items():
        _check_state_tensor(path, key, value)
    if ckpt["batch_size"] < 1 or ckpt["pass_index"] < 0:
        raise CheckpointError(f"{path}: invalid batch_size {ckpt['batch_size']} or pass_index {ckpt['pass_index']}")
    for key, tp in _OPTIONAL.items():
        value = ckpt.get(key)
        if value is not None and (not isinstance(value, tp) or (tp is int and isinstance(value, bool))):
            raise CheckpointError(f"{path}: {key!r} must be {tp.__name__}, found {type(value).__name__}")
    if not all(isinstance(m, dict) for m in ckpt.get("metrics") or []):
        raise CheckpointError(f"{path}: 'metrics' must be a list of per-pass dicts")
    passes = ckpt.get("passes")
    if isinstance(passes, int) and ckpt["pass_index"] >= max(passes, 1):
        raise CheckpointError(
            f"{path}: pass_index {ckpt['pass_index']} is not one of its {passes} passes (0 to {passes - 1})"
        )
    missing = [k for k in ("robot", "controller") if not isinstance(ckpt["config"].get(k), dict)]
    if missing:  # the sections that say what the weights are: never filled in from the defaults
        raise CheckpointError(f"{path}: its saved config has no {' or '.join(missing)} section")
    _check_model_record(path, ckpt)
    return ckpt


def _check_model_record(path: Path, ckpt: dict) -> None:
    """A user's arm travels with its checkpoint (since 0.2.0): the record is there, and its copy of
    the file is the file its SHA-256 names."""
    record = ckpt.get("robot_model")
    config = ckpt["config"] if isinstance(ckpt.get("config"), dict) else {}
    model = (config.get("robot") or {}).get("model") if isinstance(config.get("robot"), dict) else None
    made_before_records = str(ckpt.get("package_version", "")).startswith("0.1.")
    if record is not None and not isinstance(record, dict):
        raise CheckpointError(f"{path}: 'robot_model' must be dict, found {type(record).__name__}")
    if record is not None and model in EMBEDDED_ROBOTS:
        raise CheckpointError(f"{path}: records a model file for robot.model {model!r}, an embedded robot")
    if record is not None:
        sha, suffix = record.get("sha256"), record.get("suffix")
        # both name the cached copy's file: a hex digest and a model suffix only, never a path
        if not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
            raise CheckpointError(f"{path}: 'robot_model' has no sha256 (64 hex digits) of its model file")
        if suffix not in (None, "", ".xml", ".mjcf", ".urdf", ".XML", ".URDF"):
            raise CheckpointError(
                f"{path}: 'robot_model' suffix {_plain_text(str(suffix), 40)!r} is not a model file's"
            )
    if record is None:
        if isinstance(model, str) and model not in EMBEDDED_ROBOTS and not made_before_records:
            raise CheckpointError(
                f"{path}: holds a controller for the model file {model!r} but no record of it ('robot_model'): "
                "the arm cannot be checked"
            )
        return
    text = record.get("text")
    if text is not None and (
        not isinstance(text, str) or hashlib.sha256(text.encode("utf-8")).hexdigest() != record["sha256"]
    ):
        raise CheckpointError(f"{path}: the copy of its model file does not match the sha256 it records")
    side = record.get("sidecar")
    if side is not None and (
        not isinstance(side, dict)
        or not isinstance(side.get("text"), str)
        or hashlib.sha256(side["text"].encode("utf-8")).hexdigest() != side.get("sha256")
    ):
        raise CheckpointError(f"{path}: the copy of its model's sidecar does not match the sha256 it records")


# what a controller's state_dict holds: weights, gains and state in the run's dtype, bool flags
_STATE_DTYPES = (torch.float32, torch.float64, torch.bool)


def _check_state_tensor(path: str | os.PathLike, key: str, value: object) -> None:
    """One ``state_dict`` entry: a dense tensor with values (not on ``meta``), of a dtype a controller
    keeps, finite. What torch would otherwise fail on later, untyped, in eval, resume or identify."""
    if not isinstance(value, torch.Tensor):
        raise CheckpointError(f"{path}: state {key!r} is not a tensor")
    if value.layout != torch.strided or value.is_quantized:
        kind = "quantized" if value.is_quantized else f"{value.layout} (sparse)"
        raise CheckpointError(f"{path}: state {key!r} is a {kind} tensor; a controller's state is dense")
    if value.device.type == "meta":
        raise CheckpointError(f"{path}: state {key!r} is on the 'meta' device: it holds no values")
    if value.dtype not in _STATE_DTYPES:
        raise CheckpointError(
            f"{path}: state {key!r} has dtype {value.dtype}; a controller's state is torch.float32 or "
            "torch.float64 (torch.bool for its flags)"
        )
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise CheckpointError(f"{path}: state {key!r} holds NaN or Inf")


def _plain_text(text: str, limit: int = 200) -> str:
    """A foreign message cut to one line of printable text (no terminal escape sequences)."""
    text = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", text)
    text = "".join(c if c.isprintable() else " " for c in text).strip()
    return text[:limit] or "no detail"


def _one_robot_to_batch(saved: torch.Tensor, expected: torch.Tensor | None, batch: int) -> torch.Tensor:
    """A one-robot tensor copied to every robot: its batch axis (1 where ``expected`` has ``batch``,
    wherever the buffer keeps it, e.g. a filter's ``(order, B, n)``) expanded; others as they are."""
    if expected is None or saved.ndim != expected.ndim:
        return saved
    axes = [i for i, (a, b) in enumerate(zip(saved.shape, expected.shape, strict=True)) if a != b]
    if len(axes) == 1 and saved.shape[axes[0]] == 1 and expected.shape[axes[0]] == batch:
        return saved.expand(expected.shape).clone()
    return saved


def load_weights_(
    controller: TaskSpaceController,
    ckpt: dict,
    source: str = "checkpoint",
    run_state: bool = True,
    from_one_robot: bool = False,
) -> None:
    """Copy a checkpoint's weights (and, with ``run_state``, its observer/filter state) into ``controller``.

    The checkpoint must fit the controller exactly (same buffers, same shapes; with
    ``from_one_robot``, a checkpoint of one robot fits every robot of the batch) or a
    :class:`CheckpointError` names the first mismatch. Gains, bounds and model parameters are not
    copied: they come from the controller's configuration (the saved one, or one with overrides).
    """
    expected = controller.state_dict()
    saved = ckpt["state_dict"]
    if from_one_robot:  # each robot starts from the saved robot's state
        B = controller.batch_size
        saved = {k: _one_robot_to_batch(v, expected.get(k), B) for k, v in saved.items()}
    missing = sorted(set(expected) - set(saved))
    unexpected = sorted(set(saved) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{source}: state does not match the controller: missing {missing[:4]}, unexpected {unexpected[:4]}"
        )
    for key, value in expected.items():
        _check_state_tensor(source, key, saved[key])  # a dict that did not come through load_checkpoint
        if tuple(saved[key].shape) != tuple(value.shape):
            raise CheckpointError(
                f"{source}: {key} has shape {tuple(saved[key].shape)} in the checkpoint, "
                f"the controller expects {tuple(value.shape)} (another network size, robot or batch?)"
            )
        if saved[key].dtype.is_floating_point != value.dtype.is_floating_point:
            raise CheckpointError(
                f"{source}: {key} has dtype {saved[key].dtype} in the checkpoint, the controller keeps {value.dtype}"
            )
    keys = _WEIGHT_KEYS + (_RUN_STATE_KEYS if run_state else ())
    state = {k: saved[k] for k in expected if k.startswith(keys)}
    controller.load_state_dict({**expected, **state}, strict=True)


class LoadedController(NamedTuple):
    """What :func:`load_controller` returns (a named tuple: ``controller, ckpt, cfg = ...`` works too)."""

    controller: TaskSpaceController  # ready to call: controller(q_measured, target) -> torques
    checkpoint: dict  # the file's contents (weights, saved config, pass, metrics)
    config: ExperimentConfig  # the saved config with the overrides applied


def load_controller(
    path: str | os.PathLike,
    *,
    batch_size: int | None = None,
    adapt: bool | None = True,
    compile: bool | None = None,
    expected_type: ControllerType | None = None,
    overrides: list[str] | None = None,
    continue_run: bool = False,
    model_file: str | os.PathLike | None = None,
) -> LoadedController:
    """Rebuild the controller saved in ``path`` with its learned weights.

    Args:
        batch_size: robots to control (default: as saved). A checkpoint of one robot loads for any
            batch size, every robot starting from its weights; one of B > 1 robots only as B.
        adapt: keep adapting the weights online (default) or freeze them; ``None`` keeps the saved setting.
        compile: override the saved ``controller.compile`` setting (compiling costs 20-60 s the first
            time a configuration runs on a machine, then the cached step loads in well under a second).
        expected_type: refuse a checkpoint of another controller type.
        overrides: ``KEY=VALUE`` overrides of the saved config (as ``--set``); they apply to the
            controller's gains too, since only weights and state come from the checkpoint.
        continue_run: keep the saved observer/filter state (resume that run) instead of starting
            a new run at rest (the default).
        model_file: ``--robot``: the checkpoint's robot by name, or a file with the saved model's
            content, which the controller is then built on (wherever the saved path points now).

    Returns:
        :class:`LoadedController` ``(controller, checkpoint, config)``.

    Raises:
        CheckpointError: what :func:`load_checkpoint` refuses, a saved config that does not validate,
            ``controller_type`` or ``robot`` fields that contradict it, state that does not fit it.
        ConfigError: a bad override, or one that changes the controller type or the robot.
    """
    ckpt = load_checkpoint(path)
    if expected_type is not None and ckpt["controller_type"] != expected_type:
        raise CheckpointError(
            f"{path}: checkpoint holds a {ckpt['controller_type']!r} controller, expected {expected_type!r}"
        )
    source = f"{path} (saved config)"
    try:
        saved = config_from_dict(copy.deepcopy(ckpt["config"]), source)
    except ConfigError as exc:
        raise CheckpointError(f"{path}: incompatible saved config: {exc}") from None
    # the fields that say what the file holds must agree with the config it was saved with
    if ckpt["controller_type"] != saved.controller.type:
        raise CheckpointError(
            f"{path}: controller_type {_plain_text(ckpt['controller_type'], 40)!r} contradicts its saved config "
            f"(controller.type {saved.controller.type!r})"
        )
    cfg = (
        config_from_dict(apply_overrides(copy.deepcopy(ckpt["config"]), overrides, source), source)
        if overrides
        else saved
    )
    if compile is not None:
        cfg.controller.compile = check_bool(compile, "compile")
    if adapt is not None and cfg.controller.type != "lagrangian":
        cfg.controller.adapt = check_bool(adapt, "adapt")
    continue_run = check_bool(continue_run, "continue_run")
    for key, now, before in (
        ("controller.type", cfg.controller.type, saved.controller.type),
        ("robot.model", cfg.robot.model, saved.robot.model),
    ):
        if now != before:  # an override: the weights fit only what they were learned for
            raise ConfigError(f"{source}: {key}: {path} holds weights for {before!r}, they cannot be loaded as {now!r}")
    if model_file is not None:
        check_robot_argument(ckpt, str(model_file), str(path))
    given_copy = model_file is not None and isinstance(ckpt.get("robot_model"), dict)
    cfg.robot.model = str(model_file) if given_copy else _saved_model_path(ckpt, cfg.robot.model, str(path))
    saved_batch = int(ckpt["batch_size"])
    batch = saved_batch if batch_size is None else positive_int(batch_size, "batch_size")
    if batch != saved_batch and saved_batch != 1:
        raise CheckpointError(
            f"{path}: holds the weights of {saved_batch} robots; it loads as batch_size={saved_batch}, not {batch}"
        )
    cfg.run.batch_size = batch  # what runs: an override of run.batch_size does not change the saved weights' count
    controller = build_controller(cfg, batch_size=batch)
    if ckpt.get("robot") is not None and ckpt["robot"] != controller.robot.name:
        raise CheckpointError(
            f"{path}: robot {_plain_text(ckpt['robot'], 40)!r} contradicts its saved config "
            f"(robot.model {cfg.robot.model!r} is {controller.robot.name!r})"
        )
    load_weights_(controller, ckpt, str(path), run_state=continue_run, from_one_robot=batch != saved_batch)
    if not continue_run:
        controller.reset()
    return LoadedController(controller, ckpt, cfg)
