"""Bad input, one table row each: nothing silent, nothing leaked.

The README's promise, checked row by row: every bad input of the command line gives exit status 2,
exactly one line on stderr (``nnosc <command>: error: ...``) that names the offending key, argument
or file, and no traceback, before any simulation starts; every bad input of the library raises a
typed error (a subclass of :class:`torch_nnosc.errors.NNOSCError`) whose message names the
problem, and a refused step changes no state.

Command-line rows run in-process through :func:`torch_nnosc.cli.main` with tiny runs (no kernel
compilation, 0.05 s passes), so a row that is accepted by mistake fails fast instead of training.
"""

from __future__ import annotations

import math
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import FAST_CLI, run_nnosc

from torch_nnosc import errors

FAST = FAST_CLI
MAX_LINE = 600  # characters: an error line quotes values, never unbounded text


def _run(argv: list[str]) -> tuple[int, str, str]:
    return tuple(run_nnosc(*argv))


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    """A folder with one finished pass (last.pt, pass_01.pt): the checkpoint the rows damage."""
    out = tmp_path_factory.mktemp("bad_input") / "good"
    code, _, err = _run(["train", "--out", out, *FAST])
    assert code == 0, err
    return out


# --- the command-line table -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cli:
    """``argv`` with ``{tmp}`` (a fresh folder), ``{good}`` (the trained folder), ``{yaml}`` (a file holding
    ``yaml``), ``{ckpt}`` (a copy of the good checkpoint changed by ``ckpt``) and ``{file}`` (a plain file)."""

    argv: tuple[str, ...]
    needles: tuple[str, ...]
    yaml: str | None = None
    ckpt: Callable[[dict], object] | None = None
    raw: Callable[[bytes], bytes] | None = None  # the checkpoint's bytes, changed
    forbidden: tuple[str, ...] = ()
    model: Callable[[Path], Path] | None = None  # writes a model file into the folder: {model}


def train(*sets: str, needles: tuple[str, ...], **kw) -> Cli:
    """``nnosc train --out {tmp}/out`` with the tiny run and ``--set`` for each of ``sets``."""
    argv = ["train", "--out", "{tmp}/out", *FAST]
    for item in sets:
        argv += ["--set", item]
    return Cli(tuple(argv), needles, **kw)


def yaml_file(text: str, needles: tuple[str, ...]) -> Cli:
    return Cli(("train", "--config", "{yaml}", "--out", "{tmp}/out", *FAST), ("{yaml}", *needles), yaml=text)


def evaluate(*, needles: tuple[str, ...], ckpt=None, raw=None, forbidden=()) -> Cli:
    argv = ("eval", "--checkpoint", "{ckpt}", "--out", "{tmp}/ev", *FAST)
    return Cli(argv, ("{ckpt}", *needles), ckpt=ckpt, raw=raw, forbidden=forbidden)


def compare(*args: str, needles: tuple[str, ...]) -> Cli:
    return Cli(("compare", "--controllers", "lagrangian", *args, *FAST), needles)


class _Payload:  # a pickle that would run code if it were ever unpickled
    def __reduce__(self):
        return (print, ("code ran",))


def _foreign(c):
    c["evil"] = _Payload()


def _no_tensors(c):
    c["state_dict"] = {k: v.tolist() for k, v in c["state_dict"].items()}


def _nan_weight(value):
    def edit(c):
        c["state_dict"]["networks.nets.g.W"].view(-1)[3] = value

    return edit


def _set(**fields):
    return lambda c: c.update(fields)


def _config(section, key, value):
    return lambda c: c["config"][section].__setitem__(key, value)


no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")

CLI_ROWS = {
    # config: non-finite numbers, from --set and from a file
    "set-inf-gain": train("controller.lambda_1=.inf", needles=("controller.lambda_1", "finite")),
    "set-nan-gain": train("controller.l_D=.nan", needles=("controller.l_D", "finite")),
    "set-nan-in-list": train("controller.xdot_max=[1, 1, .nan, 3, 3, 3]", needles=("controller.xdot_max[2]",)),
    "set-inf-per-robot": train("controller.lambda_2={per_robot: [.inf]}", needles=("controller.lambda_2",)),
    "yaml-inf-network-gain": yaml_file("networks:\n  g:\n    F: .inf\n", ("networks.g.F", "finite")),
    "yaml-nan-noise": yaml_file("plant:\n  noise_std: .nan\n", ("plant.noise_std",)),
    "set-inf-seconds": train("warmup.seconds=.inf", needles=("warmup.seconds", "finite")),
    # config: negative seeds
    "negative-network-seed": train("networks.seed=-1", needles=("networks.seed",)),
    "negative-plant-seed": train("plant.seed=-3", needles=("plant.seed",)),
    "negative-spread-seed": train(
        "controller.l_D={value: 300, spread: 0.1, seed: -1}", needles=("controller.l_D.seed",)
    ),
    "negative-spread": train("controller.l_D={value: 300, spread: -2, seed: 0}", needles=("controller.l_D.spread",)),
    # config: absurd sizes, refused before anything is allocated
    "huge-hidden": train("networks.hidden=1000000000", needles=("networks.hidden", "4096")),
    "huge-batch": train("run.batch_size=1000000000", needles=("run.batch_size",)),
    "batch-beyond-memory": train(  # about 5 TiB: more than any machine
        "run.batch_size=1048576",
        "networks.hidden=1",
        "warmup.seconds=100",
        needles=("run.batch_size", "GiB of memory"),
    ),
    "run-beyond-memory": train("warmup.seconds=900000", needles=("warmup.seconds", "GiB of memory")),
    "tiny-check-dt": train("trajectory.check_dt=1e-9", needles=("trajectory.check_dt",)),
    "tiny-timestep": train("plant.timestep=1e-9", needles=("plant.timestep", "physics steps")),
    # config: runs that cannot be measured or do nothing
    "zero-passes": train("warmup.passes=0", needles=("warmup.passes", "nothing to train")),
    "too-short-to-measure": train("warmup.seconds=0.0001", needles=("warmup.seconds", "too short")),
    "negative-noise": train("plant.noise_std=-1e-3", needles=("plant.noise_std", "non-negative")),
    "period-not-a-multiple": train(  # a physics step the user chose must divide the period (the model's is fitted)
        "plant.control_period=0.00033", "plant.timestep=0.0002", needles=("control_period", "plant.timestep")
    ),
    # config: the file itself
    "empty-file": yaml_file("", ("empty",)),
    "comments-only-file": yaml_file("# nothing here\n", ("top level must be a mapping",)),
    "list-file": yaml_file("- 1\n- 2\n", ("top level must be a mapping",)),
    "not-yaml": yaml_file("warmup: [1, 2\n", ("not valid YAML", "line")),
    "duplicate-key": yaml_file("warmup:\n  passes: 2\n  passes: 3\n", ("duplicate key", "passes")),
    "alias": yaml_file("a: &x 1\nwarmup:\n  passes: *x\n", ("aliases",)),
    "missing-file": Cli(("train", "--config", "{tmp}/absent.yaml", "--out", "{tmp}/out", *FAST), ("absent.yaml",)),
    # config: keys that do not exist or belong elsewhere
    "other-controllers-key": train("controller.lam=20", needles=("controller.lam", "'nn_filtered'")),
    "yaml-other-controllers-key": yaml_file(
        "controller:\n  type: lagrangian\n  lambda_1: 3\n", ("controller.lambda_1", "'nn_observer'")
    ),
    "unknown-key": train("warmup.secnds=3", needles=("warmup.secnds",)),
    "unknown-section": yaml_file("simulation:\n  fast: true\n", ("simulation",)),
    "unknown-controller-type": train("controller.type=pid", needles=("controller.type", "pid")),
    # config: wrong types
    "text-for-int": train("warmup.passes=three", needles=("warmup.passes", "integer")),
    "float-for-int": train("networks.hidden=10.5", needles=("networks.hidden", "integer")),
    "int-for-bool": train("controller.adapt=3", needles=("controller.adapt", "true or false")),
    "number-for-list": train("trajectory.center_offset=0.1", needles=("trajectory.center_offset", "list")),
    "short-list": train("trajectory.center_offset=[0.1, 0]", needles=("trajectory.center_offset", "three")),
    "quoted-number": train("trajectory.size='0.05'", needles=("trajectory.size", "text")),
    "no-equals": Cli(("train", "--out", "{tmp}/out", *FAST, "--set", "warmup.passes"), ("KEY=VALUE",)),
    "bad-value-syntax": train("controller.lambda_1=[1,", needles=("controller.lambda_1",)),
    "name-with-slash": train("name=../escape", needles=("name",)),
    "bad-dtype": train("run.dtype=float16", needles=("run.dtype",)),
    "cuda-without-gpu": train("run.device=cuda", needles=("run.device", "CUDA")),
    "unknown-device": train("run.device=tpu", needles=("run.device",)),
    # command line: outputs checked before any work
    "out-is-a-file": Cli(("train", "--out", "{file}", *FAST), ("{file}", "not a folder")),
    "out-below-a-file": Cli(("train", "--out", "{file}/sub", *FAST), ("{file}",)),
    "out-unwritable": Cli(("train", "--out", "/proc/nnosc-out", *FAST), ("/proc/nnosc-out",)),
    "eval-json-is-a-folder": Cli(
        ("eval", "--checkpoint", "{good}/last.pt", "--out", "{tmp}/ev", "--json", "{tmp}", *FAST),
        ("--json", "is a folder"),
    ),
    "eval-json-below-a-file": Cli(
        ("eval", "--checkpoint", "{good}/last.pt", "--out", "{tmp}/ev", "--json", "{file}/m.json", *FAST),
        ("--json", "{file}"),
    ),
    "compare-json-is-a-folder": compare("--json", "{tmp}", needles=("--json", "is a folder")),
    "eval-out-is-a-file": Cli(("eval", "--checkpoint", "{good}/last.pt", "--out", "{file}", *FAST), ("{file}",)),
    # command line: resume
    "resume-without-last-pt": Cli(("train", "--resume", "--out", "{tmp}", "--quiet"), ("--resume", "last.pt")),
    "resume-without-out": Cli(("train", "--resume", "--quiet"), ("--resume needs --out",)),
    "resume-nothing-left": Cli(
        ("train", "--resume", "--out", "{good}", "--quiet"), ("warmup.passes", "nothing to resume")
    ),
    "resume-other-robot": Cli(("train", "--resume", "--out", "{good}", "--robot", "panda", "--quiet"), ("--robot",)),
    "existing-run-without-resume": Cli(("train", "--out", "{good}", *FAST), ("last.pt", "--resume")),
    # command line: robots
    "unknown-robot": Cli(("train", "--robot", "kuka", "--out", "{tmp}/o", *FAST), ("kuka",)),
    "missing-model-file": Cli(("train", "--robot", "{tmp}/arm.xml", "--out", "{tmp}/o", *FAST), ("arm.xml",)),
    "model-file-not-mjcf": Cli(("train", "--robot", "{yaml}", "--out", "{tmp}/o", *FAST), ("{yaml}",), yaml="x: 1"),
    "eval-other-robot": Cli(
        ("eval", "--checkpoint", "{good}/last.pt", "--out", "{tmp}/ev", "--robot", "ur5e", *FAST), ("--robot ur5e",)
    ),
    # command line: compare's shortcuts
    "compare-seconds-too-short": compare("--seconds", "0.0001", needles=("warmup.seconds", "too short")),
    "compare-seconds-nan": compare("--seconds", "nan", needles=("--seconds",)),
    "compare-seconds-negative": compare("--seconds", "-1", needles=("--seconds",)),
    "compare-period-zero": compare("--period", "0", needles=("--period",)),
    "compare-size-inf": compare("--size", "inf", needles=("--size",)),
    "compare-offset-nan": compare("--offset", "nan", "0", "0", needles=("--offset",)),
    "compare-passes-zero": compare("--passes", "0", needles=("--passes",)),
    "compare-payload-negative": compare("--payload", "-1", needles=("--payload",)),
    "unknown-option": Cli(("train", "--bogus"), ("--bogus",)),
    # trajectory: out of the workspace, non-finite
    "offset-out-of-workspace": train(
        "trajectory.center_offset=[5, 0, 0]", needles=("workspace", "trajectory.shape", "center_offset [5, 0, 0]")
    ),
    "circle-too-large": train("trajectory.size=2.0", "warmup.seconds=5.0", needles=("trajectory", "size 2 m")),
    "point-to-point-out-of-reach": train(
        "trajectory.shape=point_to_point",
        "trajectory.displacement=[3, 0, 0]",
        "warmup.seconds=5.0",
        needles=("workspace", "displacement [3.0, 0.0, 0.0]"),
    ),
    "offset-nan": train("trajectory.center_offset=[.nan, 0, 0]", needles=("trajectory.center_offset[0]", "finite")),
    "compare-offset-out-of-workspace": compare("--offset", "0", "0", "5", needles=("trajectory", "center_offset")),
    # checkpoints: damaged, foreign, inconsistent
    "ckpt-truncated": evaluate(raw=lambda b: b[: len(b) // 3], needles=("truncated or corrupt",)),
    "ckpt-empty": evaluate(raw=lambda b: b"", needles=("truncated or corrupt",)),
    "ckpt-garbage": evaluate(raw=lambda b: b"\x00\x01 not a checkpoint " * 20, needles=("truncated or corrupt",)),
    "ckpt-foreign-pickle": evaluate(
        ckpt=_foreign, needles=("weights_only=True",), forbidden=("weights_only=False", "code ran", "\x1b")
    ),
    "ckpt-plain-pickle": evaluate(  # not a torch file at all: torch's own warning must not leak
        raw=lambda b: __import__("pickle").dumps({"a": 1}, protocol=4), needles=("weights_only=True",)
    ),
    "ckpt-pass-index-beyond-passes": evaluate(ckpt=_set(pass_index=5, passes=1), needles=("pass_index 5",)),
    "ckpt-config-without-controller": evaluate(
        ckpt=lambda c: c["config"].pop("controller"), needles=("no controller section",)
    ),
    "ckpt-numpy-array": evaluate(
        ckpt=lambda c: c.update(extra=np.zeros(3)), needles=("Python objects",), forbidden=("weights_only=False",)
    ),
    "ckpt-plain-tensor": evaluate(raw=None, ckpt=lambda c: "tensor", needles=("not a torch_nnosc checkpoint",)),
    "ckpt-text-pass-index": evaluate(ckpt=_set(pass_index="3"), needles=("'pass_index' must be int", "str")),
    "ckpt-text-batch-size": evaluate(ckpt=_set(batch_size="1"), needles=("'batch_size' must be int",)),
    "ckpt-text-passes": evaluate(ckpt=_set(passes="5"), needles=("'passes' must be int",)),
    "ckpt-negative-pass-index": evaluate(ckpt=_set(pass_index=-1), needles=("pass_index -1",)),
    "ckpt-future-format": evaluate(ckpt=_set(format_version=99), needles=("format version 99",)),
    "ckpt-no-tensors": evaluate(ckpt=_no_tensors, needles=("is not a tensor",)),
    "ckpt-empty-state": evaluate(ckpt=lambda c: c["state_dict"].clear(), needles=("state does not match",)),
    "ckpt-nan-weights": evaluate(ckpt=_nan_weight(math.nan), needles=("networks.nets.g.W", "NaN or Inf")),
    "ckpt-inf-weights": evaluate(ckpt=_nan_weight(-math.inf), needles=("networks.nets.g.W", "NaN or Inf")),
    "ckpt-type-contradicts-state": evaluate(
        ckpt=_set(controller_type="lagrangian"), needles=("controller_type 'lagrangian'", "nn_observer")
    ),
    "ckpt-type-and-config-contradict-state": evaluate(
        ckpt=lambda c: c.update(
            controller_type="lagrangian", config={**c["config"], "controller": {"type": "lagrangian"}}
        ),
        needles=("state does not match the controller", "unexpected"),
    ),
    "ckpt-robot-contradicts-config": evaluate(ckpt=_set(robot="ur5e"), needles=("robot 'ur5e'", "puma560")),
    "ckpt-config-not-a-dict": evaluate(ckpt=_set(config="nn_observer"), needles=("'config' must be dict",)),
    "ckpt-config-unknown-key": evaluate(
        ckpt=_config("warmup", "secnds", 3), needles=("incompatible saved config", "warmup.secnds")
    ),
    "ckpt-metrics-not-a-list": evaluate(ckpt=_set(metrics="pass 1"), needles=("'metrics' must be list",)),
    "ckpt-rng-not-a-dict": evaluate(ckpt=_set(plant_rng=[1, 2]), needles=("'plant_rng' must be dict",)),
    "ckpt-batch-contradicts-state": evaluate(ckpt=_set(batch_size=2), needles=("shape", "(1, ")),
    "ckpt-is-a-folder": Cli(("eval", "--checkpoint", "{tmp}", *FAST), ("{tmp}", "folder")),
    # identify: its config keys, its arguments, its output (all refused before any logged run)
    "identify-no-paths": train("identify.paths=[]", needles=("identify.paths",)),
    "identify-repeated-path": train("identify.paths=[circle, circle]", needles=("identify.paths", "distinct")),
    "identify-unknown-path": train("identify.paths=[spiral]", needles=("identify.paths[0]", "spiral")),
    "identify-zero-decimate": train("identify.decimate=0", needles=("identify.decimate",)),
    "identify-cutoff-beyond-nyquist": train("identify.cutoff_hz=600", needles=("identify.cutoff_hz", "Nyquist")),
    "identify-drop-everything": train(
        "identify.seconds=1.0", "identify.drop_seconds=2.0", needles=("identify.drop_seconds", "leaves nothing")
    ),
    "identify-negative-ridge": train("identify.ridge=-0.1", needles=("identify.ridge",)),
    "identify-bad-paths-argument": Cli(
        ("identify", "--checkpoint", "{good}/last.pt", "--paths", "circle,spiral", *FAST), ("--paths", "spiral")
    ),
    "identify-out-is-its-checkpoint": Cli(
        ("identify", "--checkpoint", "{ckpt}", "--out", "{ckpt}", *FAST), ("{ckpt}", "is the --checkpoint"), ckpt=_set()
    ),
    "identify-out-in-a-file": Cli(
        ("identify", "--checkpoint", "{good}/last.pt", "--out", "{file}/x.pt", *FAST), ("{file}",)
    ),
    "identify-json-over-its-checkpoint": Cli(
        ("identify", "--checkpoint", "{ckpt}", "--json", "{ckpt}", *FAST), ("--json", "would replace"), ckpt=_set()
    ),
    "identify-damaged-saved-config": Cli(
        ("identify", "--checkpoint", "{ckpt}", *FAST),
        ("{ckpt}", "incompatible saved config", "logging"),
        ckpt=lambda c: c["config"].__setitem__("logging", [1]),
    ),
    "identify-truncated-checkpoint": Cli(
        ("identify", "--checkpoint", "{ckpt}", *FAST), ("{ckpt}", "truncated or corrupt"), raw=lambda b: b[:100]
    ),
    "ckpt-identification-not-a-dict": evaluate(
        ckpt=_set(identification=[1]), needles=("'identification' must be dict",)
    ),
    "resume-rng-garbage": Cli(
        ("train", "--resume", "--out", "{ckptdir}", "--quiet", "--set", "warmup.passes=2"),
        ("{ckptdir}/last.pt", "plant_rng"),
        ckpt=_set(plant_rng={"bit_generator": "PCG64", "state": {"state": "x", "inc": "y"}}),
    ),
    # nnosc run / replay: refused before connecting to any robot
    "run-bad-url": Cli(
        ("run", "--checkpoint", "{good}/last.pt", "--connect", "tcp://x", "--out", "{tmp}/o"), ("unknown scheme",)
    ),
    "run-other-arm-than-the-franka": Cli(
        ("run", "--checkpoint", "{good}/last.pt", "--connect", "franka://127.0.0.1", "--out", "{tmp}/o"),
        ("holds a controller for puma560", "fr3"),
    ),
    "run-bad-safety-key": Cli(
        (
            "run",
            "--checkpoint",
            "{good}/last.pt",
            "--connect",
            "sim://",
            "--out",
            "{tmp}/o",
            "--set",
            "safety.deadline=-1",
        ),
        ("safety.deadline",),
    ),
    "run-seconds-nan": Cli(
        ("run", "--checkpoint", "{good}/last.pt", "--connect", "sim://", "--out", "{tmp}/o", "--seconds", "nan"),
        ("--seconds",),
    ),
    "run-checkpoint-truncated": Cli(
        ("run", "--checkpoint", "{ckpt}", "--connect", "sim://", "--out", "{tmp}/o"),
        ("{ckpt}", "truncated or corrupt"),
        raw=lambda b: b[:100],
    ),
    "run-record-is-the-checkpoint": Cli(
        (
            "run",
            "--checkpoint",
            "{good}/last.pt",
            "--connect",
            "sim://",
            "--out",
            "{tmp}/o",
            "--record",
            "{good}/last.pt",
        ),
        ("recording", "--checkpoint"),
    ),
    "replay-not-a-recording": Cli(("replay", "{file}", "--checkpoint", "{good}/last.pt"), ("{file}",)),
    "replay-missing-recording": Cli(
        ("replay", "{tmp}/none.arrows", "--checkpoint", "{good}/last.pt"), ("none.arrows",)
    ),
    # issue 25: outputs of an earlier run, settings that could not take effect
    "eval-json-of-an-earlier-run": Cli(
        ("eval", "--checkpoint", "{good}/last.pt", "--out", "{tmp}/ev", "--json", "{file}", *FAST),
        ("--json file", "{file}", "--overwrite"),
    ),
    "eval-out-of-another-run": Cli(
        ("eval", "--checkpoint", "{good}/last.pt", "--out", "{good}", *FAST), ("folder of nnosc train",)
    ),
    "compare-json-of-an-earlier-run": compare("--json", "{file}", needles=("--json file", "--overwrite")),
    "identify-out-over-a-pass-checkpoint": Cli(
        ("identify", "--checkpoint", "{good}/last.pt", "--out", "{good}/pass_01.pt", *FAST),
        ("pass_01.pt", "folder of nnosc train"),
    ),
    "eval-json-over-a-recording-even-with-overwrite": Cli(
        (
            "eval",
            "--checkpoint",
            "{good}/last.pt",
            "--out",
            "{tmp}/ev",
            "--json",
            "{tmp}/r.arrows",
            "--overwrite",
            *FAST,
        ),
        ("is a recording", "never replaced"),
        model=lambda tmp: (tmp / "r.arrows").write_bytes(b"ARROW1") and tmp / "r.arrows",
    ),
    "model-with-a-nan-force-range": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("motor6", "not finite"),
        model=lambda tmp: _puma_with('ctrlrange="-21.3 21.3"', 'ctrlrange="-21.3 nan"', tmp),
    ),
    "tune-storage-is-one-of-its-outputs": Cli(
        ("tune", "--out", "{tmp}/t", "--storage", "{tmp}/t/best.json", "--trials", "1", *FAST),
        ("--storage", "one of the outputs"),
    ),
    "compare-payload-after-the-run": compare(
        "--payload", "1", "--payload-at", "5", needles=("plant.payload_at", "never be picked up")
    ),
    "compare-period-below-the-control-period": compare("--period", "1e-9", needles=("trajectory.period",)),
    "huge-spread": train("controller.l_D={value: 300, spread: 1e308, seed: 0}", needles=("controller.l_D.spread",)),
    # issue 24: a user's model file that lacks what a run needs (the sidecar gives it: docs/robots.md)
    "model-without-torque-limits": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("no joint actuator drives j1", "torque_limit", "arm.nnosc.yaml"),
        model=lambda tmp: _user_arm(tmp, effort=False, home=True),
    ),
    "model-without-home": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("no keyframe named 'home'", "home: [...]"),
        model=lambda tmp: _user_arm(tmp),
    ),
    "model-with-a-singular-home": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("home is at a singularity",),
        model=lambda tmp: _user_arm(tmp, home="straight"),
    ),
    "model-with-finger-joints": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("finger_left_joint", "lock"),
        model=lambda tmp: _user_arm(tmp, fingers=True, home=True),
    ),
    "model-with-a-bad-sidecar-key": Cli(
        ("train", "--robot", "{model}", "--out", "{tmp}/o", *FAST),
        ("unknown robot fact 'torque_limits'",),
        model=lambda tmp: _user_arm(tmp, sidecar="torque_limits: [1, 2]\n"),
    ),
    "resume-truncated": Cli(
        ("train", "--resume", "--out", "{ckptdir}", "--quiet", "--set", "warmup.passes=2"),
        ("{ckptdir}/last.pt", "truncated or corrupt"),
        raw=lambda b: b[:100],
    ),
}


def _materialise(row: Cli, tmp: Path, good: Path) -> tuple[list[str], dict[str, str]]:
    """The row's argv and needles with the placeholders filled in (and the files they name written)."""
    values = {"tmp": str(tmp), "good": str(good), "file": str(tmp / "a_file.txt")}
    (tmp / "a_file.txt").write_text("not a folder")
    if row.yaml is not None:
        (tmp / "config.yaml").write_text(row.yaml)
        values["yaml"] = str(tmp / "config.yaml")
    if row.ckpt is not None or row.raw is not None:
        folder = tmp / "ckpt"
        folder.mkdir()
        path = folder / "last.pt"
        data = (good / "last.pt").read_bytes()
        if row.ckpt is not None:
            ckpt = torch.load(good / "last.pt", weights_only=True)
            replaced = row.ckpt(ckpt)
            torch.save(torch.zeros(3) if replaced == "tensor" else ckpt, path)
            data = path.read_bytes()
        path.write_bytes(row.raw(data) if row.raw is not None else data)
        values["ckpt"], values["ckptdir"] = str(path), str(folder)

    if row.model is not None:
        values["model"] = str(row.model(tmp))

    def fill(text: str) -> str:
        return re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], text)

    return [fill(a) for a in row.argv], [fill(n) for n in row.needles]


MARKS = {"cuda-without-gpu": no_cuda}


def _user_arm(tmp: Path, *, effort: bool = True, fingers: bool = False, home=None, sidecar: str = "") -> Path:
    """A six-joint URDF of the kind a user brings (tests/arm_files.py), with a sidecar of ``home`` and
    ``sidecar`` text when given."""
    from arm_files import BENT_HOME, STRAIGHT_HOME, six_joint_urdf, write_sidecar

    model = six_joint_urdf(tmp / "arm.urdf", fingers=fingers, effort=effort)
    text = sidecar
    if home:
        text += f"home: {STRAIGHT_HOME if home == 'straight' else BENT_HOME}\n"
    if text:
        write_sidecar(model, text)
    return model


def _params(rows: dict):
    return [pytest.param(row, id=name, marks=MARKS.get(name, ())) for name, row in rows.items()]


@pytest.mark.parametrize("row", _params(CLI_ROWS))
def test_bad_command_line_input_exits_2_with_one_line(row: Cli, tmp_path, good, capsys):
    argv, needles = _materialise(row, tmp_path, good)
    code, out, err = _run(argv)
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}\n{err}"
    assert len(lines) == 1, err
    line = lines[0]
    assert re.match(rf"nnosc( {argv[0]})?: error: ", line), line
    assert len(line) <= MAX_LINE, line
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    for text in row.forbidden:
        assert text not in out + err, f"{text!r} in {err!r}"
    assert "code ran" not in capsys.readouterr().out
    assert not list(tmp_path.rglob("pass_*.pt")), "a run started"


def test_resume_with_a_config_warns_that_it_is_ignored(good, tmp_path):
    """--resume takes the saved config: a --config given with it is named in a warning, not silently dropped."""
    out = tmp_path / "r"
    out.mkdir()
    (out / "last.pt").write_bytes((good / "last.pt").read_bytes())
    argv = ["train", "--resume", "--out", out, "--config", "nn_filtered", "--quiet", "--set", "warmup.passes=2"]
    code, _, err = _run(argv)
    assert code == 0, err
    assert "--config nn_filtered is ignored" in err and "Traceback" not in err
    ckpt = torch.load(out / "last.pt", weights_only=True)
    assert ckpt["controller_type"] == "nn_observer" and ckpt["pass_index"] == 1


def test_a_run_shorter_than_a_period_says_so_instead_of_nan(tmp_path):
    code, _, err = _run(["train", "--out", tmp_path / "s", *FAST])
    assert code == 0, err
    line = next(li for li in err.splitlines() if li.startswith("pass 1:"))
    assert "shorter than a trajectory period" in line and "nan" not in line


@pytest.mark.slow
def test_a_saturating_run_is_not_reported_as_plain_ok(tmp_path):
    """Torque limits far below what the arm needs (and a divergence bound it cannot cross): nearly every
    step saturates, the run stays finite and within its bound, and it is "saturated", not ok: the pass
    line says so, one error line gives the share, and the command exits 1 (tests/workflow/test_status.py)."""
    from torch_nnosc.model.robot import robot_path

    xml = robot_path("puma560").read_text()
    weak = re.sub(r'(<motor name="motor\d" joint="joint\d" ctrlrange=")[^"]+"', r'\1-2 2"', xml)
    assert weak.count('ctrlrange="-2 2"') == 6
    model = tmp_path / "weak_puma.xml"
    model.write_text(weak)
    argv = ["train", "--robot", model, "--out", tmp_path / "w", *FAST, "--set", "warmup.seconds=0.3"]
    code, _, err = _run([*argv, "--set", "run.divergence_bound_m=10"])
    assert code == 1 and "Traceback" not in err, err
    line = next(li for li in err.splitlines() if li.startswith("pass 1:"))
    assert line.rstrip().endswith(" %, saturated"), line
    assert any(li.startswith("pass 1 saturated: the commanded torque saturated on") for li in err.splitlines()), err


# --- the library table --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def api():
    """A PUMA observer controller and its plant 20 steps into a run: observer and weights not at zero."""
    from torch_nnosc.workflow.config import load_config
    from torch_nnosc.workflow.experiment import Experiment

    exp = Experiment(load_config(None, ["controller.compile=false", "logging.tensorboard=false"]))
    q = exp.plant.reset(exp.q0)
    exp.controller.reset()
    target = exp.trajectory.sample(torch.arange(20) * 1e-3)
    for k in range(20):
        q = exp.plant.step(exp.controller(q, target.row(k, 1)))
    return exp, q, target.row(19, 1)


def _bad(tensor: torch.Tensor, index, value) -> torch.Tensor:
    out = tensor.clone()
    out.view(-1)[index] = value
    return out


def _target(t, field: str, value):
    return t._replace(**{field: _bad(getattr(t, field), 0, value)})


def _controller_rows():
    nan, inf = math.nan, math.inf
    return {
        "q-nan": (lambda q, t: (_bad(q, 2, nan), t), errors.NonFiniteError, "q"),
        "q-inf": (lambda q, t: (_bad(q, 0, inf), t), errors.NonFiniteError, "q"),
        "q-wrong-shape": (lambda q, t: (q[:, :5], t), errors.ShapeError, "q"),
        "q-text": (lambda q, t: ("home", t), errors.ShapeError, "q"),
        "target-p-nan": (lambda q, t: (q, _target(t, "p", nan)), errors.NonFiniteError, "p"),
        "target-R-inf": (lambda q, t: (q, _target(t, "R", inf)), errors.NonFiniteError, "R"),
        "target-velocity-nan": (lambda q, t: (q, _target(t, "xd_dot", nan)), errors.NonFiniteError, "xd"),
        "target-acceleration-inf": (lambda q, t: (q, _target(t, "xd_ddot", -inf)), errors.NonFiniteError, "xd"),
        "target-wrong-shape": (lambda q, t: (q, t._replace(p=t.p[:, :2])), errors.ShapeError, "p"),
        "target-R-a-reflection": (lambda q, t: (q, t._replace(R=-t.R)), errors.ShapeError, "not a rotation matrix"),
        "target-R-zeros": (
            lambda q, t: (q, t._replace(R=torch.zeros_like(t.R))),
            errors.ShapeError,
            "not a rotation matrix",
        ),
    }


@pytest.mark.parametrize("name", list(_controller_rows()))
def test_a_bad_reading_or_target_raises_and_changes_no_state(api, name):
    exp, q, target = api
    make, error, needle = _controller_rows()[name]
    before = {k: v.clone() for k, v in exp.controller.state_dict().items()}
    args = make(q, target)
    with pytest.raises(error) as info:
        exp.controller(*args)
    assert isinstance(info.value, errors.NNOSCError)
    assert needle in str(info.value), str(info.value)
    after = exp.controller.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before), "state changed"
    exp.controller(q, target)  # and the controller still works


def _resolve(gains, name: str, shape: tuple[int, ...]):
    """A network's gains as its adaptation laws take them (where they are checked, naming the network)."""
    from torch_nnosc.control.specs import resolve_network_gains

    return resolve_network_gains(gains, name, 1, shape, torch.float64, "cpu")


def _spec_rows():
    from torch_nnosc.control.specs import (
        FilterSpec,
        LagrangianGains,
        NetworkGains,
        NetworkSpec,
        NullSpaceGains,
        ObserverGains,
    )

    inf, nan = math.inf, math.nan
    return {
        "observer-lambda-1-inf": (lambda: ObserverGains(lambda_1=inf), errors.ConfigError, "lambda_1"),
        "observer-l-d-nan-in-list": (lambda: ObserverGains(l_D=[300.0] * 5 + [nan]), errors.ConfigError, "l_D"),
        "observer-lambda-2-negative": (lambda: ObserverGains(lambda_2=-60.0), errors.ConfigError, "lambda_2"),
        "observer-xdot-max-inf-tensor": (
            lambda: ObserverGains(xdot_max=torch.full((2, 6), inf)),
            errors.ConfigError,
            "xdot_max",
        ),
        "lagrangian-kp-text": (lambda: LagrangianGains(Kp="stiff"), errors.ConfigError, "Kp"),
        "network-gain-f-nan": (lambda: _resolve(NetworkGains(F=nan), "g", (6,)), errors.ConfigError, "networks.g.F"),
        "network-gain-rows-zero": (
            lambda: _resolve(NetworkGains(F_rows=[1, 1, 1, 0, 0, 0]), "M", (6, 6)),
            errors.ConfigError,
            "networks.M.F_rows",
        ),
        "network-hidden-huge": (lambda: NetworkSpec(hidden=10**9), errors.ConfigError, "networks.hidden"),
        "network-seed-negative": (lambda: NetworkSpec(seed=-1), errors.ConfigError, "networks.seed"),
        "null-space-kv-inf": (lambda: NullSpaceGains(Kv=inf), errors.ConfigError, "Kv"),
        "filter-cutoff-nan": (lambda: FilterSpec(cutoff_hz=nan), errors.ConfigError, "cutoff_hz"),
        "filter-order-4": (lambda: FilterSpec(order=4), errors.ConfigError, "order"),
    }


@pytest.mark.parametrize("name", list(_spec_rows()))
def test_bad_gains_are_refused_when_the_spec_is_made(name):
    make, error, needle = _spec_rows()[name]
    with pytest.raises(error) as info:
        make()
    assert isinstance(info.value, errors.NNOSCError) and needle in str(info.value), str(info.value)


def _plant_rows():
    from torch_nnosc.sim.plant import Plant

    nan, inf = math.nan, math.inf
    return {
        "noise-nan": (lambda p: Plant(noise_std=nan), errors.ConfigError, "noise_std"),
        "noise-per-joint-wrong-length": (lambda p: Plant(noise_std=[1e-5] * 5), errors.ConfigError, "noise_std"),
        "noise-negative": (lambda p: Plant(noise_std=-1e-5), errors.ConfigError, "noise_std"),
        "control-period-inf": (lambda p: Plant(control_period=inf), errors.ConfigError, "control_period"),
        "control-period-not-a-multiple": (
            lambda p: Plant(control_period=3.3e-4, timestep=2e-4),
            errors.ConfigError,
            "timestep",
        ),
        "timestep-tiny": (lambda p: Plant(timestep=1e-9), errors.ConfigError, "physics steps"),
        "batch-zero": (lambda p: Plant(batch_size=0), errors.ConfigError, "batch_size"),
        "batch-huge": (lambda p: Plant(batch_size=10**9), errors.ConfigError, "batch_size"),
        "batch-beyond-memory": (lambda p: Plant(batch_size=5000), errors.ConfigError, "GiB of memory"),  # 1 GiB
        "seed-negative": (lambda p: Plant(seed=-1), errors.ConfigError, "seed"),
        "payload-nan": (lambda p: Plant(payload_mass=nan), errors.ConfigError, "payload_mass"),
        "friction-smoothing-inf": (lambda p: Plant(friction_smoothing=inf), errors.ConfigError, "friction_smoothing"),
        "unknown-robot": (lambda p: Plant(robot="kuka"), errors.ModelFileError, "kuka"),
        "torque-nan": (
            lambda p: p.step(_bad(torch.zeros(1, 6, dtype=torch.float64), 1, nan)),
            errors.NonFiniteError,
            "tau",
        ),
        "torque-inf-numpy": (lambda p: p.step(np.full((1, 6), inf)), errors.NonFiniteError, "tau"),
        "torque-wrong-shape": (lambda p: p.step(torch.zeros(1, 5, dtype=torch.float64)), errors.ShapeError, "tau"),
        "torque-text": (lambda p: p.step("zero"), errors.ShapeError, "tau"),
        "reset-nan": (lambda p: p.reset(torch.full((6,), nan)), errors.NonFiniteError, "q0"),
        "reset-beyond-limits": (lambda p: p.reset(torch.full((6,), 10.0)), errors.ConfigError, "q0"),
        "set-state-inf-velocity": (lambda p: p.set_state(qd=torch.full((6,), inf)), errors.NonFiniteError, "qd"),
        "rng-state-garbage": (lambda p: p.set_rng_state({"bit_generator": "x"}), errors.ConfigError, "generator"),
    }


@pytest.fixture(scope="module")
def plant():
    from torch_nnosc.sim.plant import Plant

    return Plant()


@pytest.mark.parametrize("name", list(_plant_rows()))
def test_bad_plant_input_raises_and_changes_no_state(plant, name, monkeypatch):
    monkeypatch.setattr("torch_nnosc._checks.physical_memory", lambda: 1 << 30)  # a 1 GiB machine
    make, error, needle = _plant_rows()[name]
    q = plant.reset()
    plant.step(torch.zeros(1, 6, dtype=torch.float64))
    before = plant.joint_positions, plant.steps, plant.commanded_torque, plant.rng_state()
    with pytest.raises(error) as info:
        make(plant)
    assert isinstance(info.value, errors.NNOSCError) and needle in str(info.value), str(info.value)
    after = plant.joint_positions, plant.steps, plant.commanded_torque, plant.rng_state()
    assert np.array_equal(before[0], after[0]) and before[1] == after[1] and np.array_equal(before[2], after[2])
    assert before[3] == after[3]
    assert q.shape == (1, 6)


def _puma_with(old: str, new: str, folder: Path | None = None) -> Path:
    """A copy of the PUMA 560's model file with one attribute changed, in ``folder`` (default: a fresh
    temporary one)."""
    from torch_nnosc.model.robot import robot_path

    text = robot_path("puma560").read_text()
    assert old in text, old
    path = (folder or Path(tempfile.mkdtemp())) / "puma_edited.xml"
    path.write_text(text.replace(old, new, 1))
    return path


def _checkpoint_with(key: str, change) -> Path:
    """A fresh observer checkpoint whose state ``key`` is replaced by ``change(tensor)``."""
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.checkpoint import save_checkpoint
    from torch_nnosc.workflow.config import load_config

    cfg = load_config("nn_observer", ["controller.compile=false"])
    path = save_checkpoint(Path(tempfile.mkdtemp()) / "c.pt", build_controller(cfg), cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"][key] = change(ckpt["state_dict"][key])
    torch.save(ckpt, path)
    return path


def _user_arm_checkpoint(change, as_list: bool = False) -> Path:
    """A checkpoint of an arm loaded from a file, its ``robot_model`` record changed (``None``: removed;
    ``as_list``: replaced by a list)."""
    import shutil

    from torch_nnosc.model.robot import robot_path
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.checkpoint import save_checkpoint
    from torch_nnosc.workflow.config import load_config

    folder = Path(tempfile.mkdtemp())
    arm = folder / "arm.xml"
    shutil.copy(robot_path("ur5e"), arm)
    cfg = load_config("nn_observer", ["controller.compile=false"], robot=str(arm))
    path = save_checkpoint(folder / "c.pt", build_controller(cfg), cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    if change is None:
        ckpt["robot_model"] = None
    elif as_list:
        ckpt["robot_model"] = [ckpt["robot_model"]["sha256"]]
    else:
        change(ckpt["robot_model"])
    torch.save(ckpt, path)
    return path


def _gain_as_parameter():
    """An observer controller whose l_D buffer was re-assigned as an nn.Parameter, then called."""
    from torch_nnosc.control.controllers import NNObserverController
    from torch_nnosc.model.targets import TaskTarget

    c = NNObserverController()
    q = torch.tensor(c.robot.keyframe("home"), dtype=torch.float64)
    p, R = c.kinematics.forward_kinematics(q)
    c.observer.l_D = torch.nn.Parameter(c.observer.l_D.clone())
    return c(q, TaskTarget.hold(p, R))


def _other_api_rows():
    from torch_nnosc.control.controllers import LagrangianController, NNFilteredController, NNObserverController
    from torch_nnosc.control.networks import ThreeLayerNetwork
    from torch_nnosc.control.specs import ObserverGains
    from torch_nnosc.control.stability import proposition_4_1
    from torch_nnosc.control.trajectory import Circle
    from torch_nnosc.model.dynamics import RigidBodyDynamics
    from torch_nnosc.model.kinematics import Kinematics
    from torch_nnosc.model.kinematics import orientation_error as tn_orientation_error
    from torch_nnosc.model.kinematics import pose_error as tn_pose_error
    from torch_nnosc.model.kinematics import rotation_angle as tn_rotation_angle
    from torch_nnosc.model.robot import load_robot
    from torch_nnosc.model.targets import TaskTarget
    from torch_nnosc.workflow.checkpoint import load_checkpoint, load_controller, save_checkpoint
    from torch_nnosc.workflow.config import load_config
    from torch_nnosc.workflow.identify import refit_output_layers

    f64 = torch.float64
    nan = math.nan
    return {
        "circle-radius-nan": (lambda: Circle(torch.zeros(3), torch.eye(3), radius=nan), errors.ConfigError, "radius"),
        "circle-start-inf": (
            lambda: Circle(torch.tensor([math.inf, 0, 0]), torch.eye(3)),
            errors.ConfigError,
            "start pose",
        ),
        "load-config-override-inf": (
            lambda: load_config(None, ["networks.kappa=.inf"]),
            errors.ConfigError,
            "networks.kappa",
        ),
        "load-checkpoint-missing": (lambda: load_checkpoint("/nonexistent/last.pt"), errors.CheckpointError, "last.pt"),
        "network-beyond-memory": (  # petabytes, refused before torch allocates anything
            lambda: ThreeLayerNetwork(13, 4096, (6, 6), batch_size=10**6),
            errors.ConfigError,
            "GiB of memory",
        ),
        "robot-model-missing": (lambda: load_robot("/nonexistent/arm.urdf"), errors.ModelFileError, "arm.urdf"),
        "load-controller-none": (lambda: load_controller(None), errors.CheckpointError, "must be a file path"),
        "overrides-a-string-not-a-list": (
            lambda: load_config(None, "warmup.passes=2"),
            errors.ConfigError,
            "must be a list of KEY=VALUE strings",
        ),
        "override-not-a-string": (lambda: load_config(None, [3]), errors.ConfigError, "KEY=VALUE string, got int"),
        "hold-target-wrong-shape": (
            lambda: TaskTarget.hold(torch.zeros(4), torch.eye(3)),
            errors.ShapeError,
            "p must be (3,) or (B, 3)",
        ),
        "hold-target-not-numbers": (lambda: TaskTarget.hold([0, 0, 0], "R"), errors.ShapeError, "must be numbers"),
        "kinematics-not-a-robot": (lambda: Kinematics(3), errors.ModelFileError, "embedded robot's name"),
        "rotation-angle-of-mixed-dtypes": (
            lambda: tn_rotation_angle(torch.eye(3, dtype=f64), torch.eye(3)),
            errors.ShapeError,
            "must share one dtype and device",
        ),
        "pose-error-of-a-four-vector": (
            lambda: tn_pose_error(torch.zeros(3, dtype=f64), torch.eye(3, dtype=f64), torch.zeros(1, 4), torch.eye(3)),
            errors.ShapeError,
            "p_b must be a floating (..., 3) position",
        ),
        "orientation-error-of-a-non-rotation": (
            lambda: tn_orientation_error(torch.eye(3, dtype=f64), torch.ones(1, 3, 3, dtype=f64)),
            errors.ShapeError,
            "R_b is not a rotation matrix",
        ),
        "controller-gains-a-string": (
            lambda: NNObserverController("puma560", gains="x"),
            errors.ConfigError,
            "gains must be a ObserverGains",
        ),
        "controller-filter-a-number": (
            lambda: LagrangianController(filter=3),
            errors.ConfigError,
            "filter must be a FilterSpec",
        ),
        "hold-target-of-mixed-dtypes": (
            lambda: TaskTarget.hold(torch.zeros(3, dtype=f64), torch.eye(3)),
            errors.ShapeError,
            "one dtype and device",
        ),
        "save-checkpoint-over-a-recording": (
            lambda: save_checkpoint(
                Path(tempfile.mkdtemp()) / "r.arrows",
                NNObserverController(),
                load_config(None, ["controller.compile=false"]),
                0,
                1,
            ),
            errors.CheckpointError,
            "a recording is never replaced",
        ),
        "kinematics-float16": (lambda: Kinematics("puma560", dtype=torch.float16), errors.ConfigError, "float16"),
        "network-float16": (
            lambda: ThreeLayerNetwork(3, 10, (6,), dtype=torch.float16),
            errors.ConfigError,
            "float16",
        ),
        "dynamics-on-meta": (lambda: RigidBodyDynamics(device="meta"), errors.DeviceError, "'meta'"),
        "proposition-batch-zero": (
            lambda: proposition_4_1(load_robot("puma560"), torch.zeros(1, 6), ObserverGains(), batch=0),
            errors.ConfigError,
            "batch",
        ),
        "save-checkpoint-not-a-controller": (
            lambda: save_checkpoint(Path(tempfile.mkdtemp()) / "c.pt", "x", load_config(None), 0, 1),
            errors.CheckpointError,
            "must be a torch_nnosc controller",
        ),
        "load-config-unknown-robot": (
            lambda: load_config(None, robot="nosuch"),
            errors.ModelFileError,
            "nosuch",
        ),
        "checkpoint-model-copy-tampered": (
            lambda: load_checkpoint(_user_arm_checkpoint(lambda r: r.update(text=r["text"] + " "))),
            errors.CheckpointError,
            "does not match the sha256",
        ),
        "checkpoint-model-suffix-a-path": (  # the cached copy's name: never a path out of the cache
            lambda: load_checkpoint(_user_arm_checkpoint(lambda r: r.update(suffix="/../../../evil.xml"))),
            errors.CheckpointError,
            "is not a model file's",
        ),
        "checkpoint-model-sha-a-path": (
            lambda: load_checkpoint(_user_arm_checkpoint(lambda r: r.update(sha256="../x"))),
            errors.CheckpointError,
            "64 hex digits",
        ),
        "checkpoint-model-record-a-list": (
            lambda: load_checkpoint(_user_arm_checkpoint(lambda r: None, as_list=True)),
            errors.CheckpointError,
            "'robot_model' must be dict",
        ),
        "checkpoint-model-record-removed": (
            lambda: load_checkpoint(_user_arm_checkpoint(None)),
            errors.CheckpointError,
            "no record of it",
        ),
        "controller-to-float16": (
            lambda: NNObserverController().to(torch.float16),
            errors.ConfigError,
            "got torch.float16",
        ),
        "controller-half": (lambda: NNFilteredController().half(), errors.ConfigError, "got torch.float16"),
        "controller-to-int32": (
            lambda: LagrangianController().to(torch.int32),
            errors.ConfigError,
            "dtype must be torch.float32 or torch.float64",
        ),
        "controller-to-meta": (
            lambda: NNObserverController().to("meta"),
            errors.DeviceError,
            "runs on 'cpu' or 'cuda'",
        ),
        "controller-gain-made-a-parameter": (
            _gain_as_parameter,
            errors.ConfigError,
            "l_D was assigned an nn.Parameter",
        ),
        "observer-dt-breaks-euler": (
            lambda: NNObserverController("puma560", dt=1.0),
            errors.StabilityError,
            "dt*(lD+Lambda2) = 360",
        ),
        "controller-dt-zero": (
            lambda: LagrangianController(dt=0.0),
            errors.ConfigError,
            "control period dt must be positive",
        ),
        "controller-dt-text": (
            lambda: NNFilteredController(dt="1ms"),
            errors.ConfigError,
            "control period dt must be a number",
        ),
        "hold-target-reflection": (
            lambda: TaskTarget.hold(torch.zeros(3), torch.diag(torch.tensor([1.0, 1.0, -1.0]))),
            errors.ShapeError,
            "R is not a rotation matrix",
        ),
        "hold-target-zero-rotation": (
            lambda: TaskTarget.hold(torch.zeros(3), torch.zeros(3, 3)),
            errors.ShapeError,
            "R is not a rotation matrix",
        ),
        "circle-start-not-a-rotation": (
            lambda: Circle(torch.zeros(3), 5.0 * torch.eye(3)),
            errors.ConfigError,
            "start pose: R is not a rotation matrix",
        ),
        "robot-negative-damping": (
            lambda: load_robot(_puma_with('damping="9.496868641825"', 'damping="-9.5"')),
            errors.ModelFileError,
            "joint 'joint2': damping must be finite and non-negative",
        ),
        "robot-negative-armature": (
            lambda: load_robot(_puma_with('armature="2.324814845"', 'armature="-2.3"')),
            errors.ModelFileError,
            "joint 'joint2': armature must be finite and non-negative",
        ),
        "robot-negative-frictionloss": (
            lambda: load_robot(_puma_with('armature="2.324814845"', 'armature="2.324814845" frictionloss="-1"')),
            errors.ModelFileError,
            "joint 'joint2': frictionloss must be finite and non-negative",
        ),
        "robot-infinite-mass": (
            lambda: load_robot(_puma_with('mass="17.4"', 'mass="inf"')),
            errors.ModelFileError,
            "body 'link2': mass must be finite and non-negative",
        ),
        "robot-nan-body-position": (
            lambda: load_robot(_puma_with('<body name="link3" pos="0.4318 0 0">', '<body name="link3" pos="nan 0 0">')),
            errors.ModelFileError,
            "body 'link3': position must be finite",
        ),
        "checkpoint-meta-tensor": (
            lambda: load_checkpoint(
                _checkpoint_with("networks.nets.g.W", lambda t: torch.empty_like(t, device="meta"))
            ),
            errors.CheckpointError,
            "'networks.nets.g.W' is on the 'meta' device",
        ),
        "checkpoint-integer-tensor": (
            lambda: load_controller(_checkpoint_with("observer.l_D", lambda t: t.to(torch.int32))),
            errors.CheckpointError,
            "'observer.l_D' has dtype torch.int32",
        ),
        "checkpoint-sparse-tensor": (
            lambda: load_checkpoint(_checkpoint_with("networks.nets.M.V", lambda t: t.to_sparse())),
            errors.CheckpointError,
            "'networks.nets.M.V' is a torch.sparse_coo (sparse) tensor",
        ),
        "refit-target-a-string": (
            lambda: refit_output_layers(torch.zeros(1, 5, 2, dtype=f64), torch.zeros(1, 5, 2, dtype=f64), "Y"),
            errors.ShapeError,
            "Y must be a torch.Tensor",
        ),
        "refit-features-numpy": (
            lambda: refit_output_layers(
                np.zeros((1, 5, 2)), torch.zeros(1, 5, 2, dtype=f64), torch.zeros(1, 5, 6, dtype=f64)
            ),
            errors.ShapeError,
            "Phi_g must be a torch.Tensor",
        ),
        "refit-features-complex": (
            lambda: refit_output_layers(
                torch.zeros(1, 5, 2, dtype=f64),
                torch.zeros(1, 5, 2, dtype=torch.complex128),
                torch.zeros(1, 5, 6, dtype=f64),
            ),
            errors.ShapeError,
            "Phi_tau must be torch.float32 or torch.float64, got torch.complex128",
        ),
        "refit-target-integer": (
            lambda: refit_output_layers(
                torch.zeros(1, 5, 2, dtype=f64),
                torch.zeros(1, 5, 2, dtype=f64),
                torch.zeros(1, 5, 6, dtype=torch.int64),
            ),
            errors.ShapeError,
            "Y must be torch.float32 or torch.float64, got torch.int64",
        ),
        "refit-ridge-a-string": (
            lambda: refit_output_layers(
                torch.zeros(1, 5, 2, dtype=f64),
                torch.zeros(1, 5, 2, dtype=f64),
                torch.zeros(1, 5, 6, dtype=f64),
                ridge="small",
            ),
            errors.ConfigError,
            "ridge must be a number",
        ),
    }


@pytest.mark.parametrize("name", list(_other_api_rows()))
def test_other_bad_library_input_raises_a_typed_error(name):
    make, error, needle = _other_api_rows()[name]
    with pytest.raises(error) as info:
        make()
    assert isinstance(info.value, errors.NNOSCError) and needle in str(info.value), str(info.value)


def test_the_table_covers_every_command_that_reads_input_and_every_input_error():
    """Every command of ``nnosc --help`` that reads a config, a model file or a checkpoint has rows
    (most of tune's are in tests/workflow/test_tune*.py; doctor reads none), the rows name only real
    commands, every typed error the library raises for bad input is expected by a row, and the table
    keeps its size."""
    code, out, _ = _run(["--help"])
    assert code == 0
    commands = set(re.search(r"\{([a-z,]+)\}", out).group(1).split(","))
    covered = {row.argv[0] for row in CLI_ROWS.values()}
    assert covered == commands - {"doctor"}, (covered, commands)
    library = [_controller_rows(), _spec_rows(), _plant_rows(), _other_api_rows()]
    raised = {error for rows in library for _, error, _ in rows.values()}
    assert raised >= {
        errors.ShapeError,
        errors.NonFiniteError,
        errors.ConfigError,
        errors.ModelFileError,
        errors.CheckpointError,
    }
    assert len(CLI_ROWS) >= 40 and len(CLI_ROWS) + sum(len(rows) for rows in library) >= 80
