"""Nothing lost: SIGKILL at random moments of ``nnosc train``, then ``--resume``, gives the weights of an
uninterrupted run bit for bit.

A run of 6 short passes (with measurement noise, so that the noise generator's state matters) is
killed with SIGKILL at moments drawn from a seeded generator, resumed, killed again, and so on. The
kill points are reproducible relative to the run's progress, not to the wall clock (the machine is
shared): a time after start-up (start-up, first pass), or a delay after the k-th new pass has been
reported in ``metrics.json`` — a few milliseconds (the checkpoint saves that follow it) or up to most
of a pass. After every kill each file in the folder is
whole (``last.pt`` and ``pass_NN.pt`` load with ``torch.load(..., weights_only=True)``,
``metrics.json`` parses; at most a hidden temporary file is left), and when the run is finished its
networks' tensors equal those of the same run done without interruption (``torch.equal``), as do the
per-pass metrics.
"""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torch_nnosc.cli import main
from torch_nnosc.workflow.checkpoint import load_checkpoint

pytestmark = pytest.mark.slow  # fault tests: SIGKILL and Ctrl-C of real nnosc processes

PASSES = 6
ARGS = [
    "--quiet",
    "--set",
    "controller.compile=false",
    "--set",
    "warmup.seconds=0.3",
    "--set",
    f"warmup.passes={PASSES}",
    "--set",
    "plant.noise_std=1e-5",
    "--set",
    "logging.tensorboard=false",
]
SEED = 11
KILLS = 10
BUDGET_S = 80.0  # the whole file stays under ~90 s on 2 shared cores


def _in_process(*argv) -> int:
    logger = logging.getLogger("torch_nnosc")
    saved = logger.handlers[:], logger.level, logger.propagate
    try:
        return main([str(a) for a in argv])
    finally:
        logger.handlers[:], logger.level, logger.propagate = saved


def _start(out: Path) -> subprocess.Popen:
    resume = (out / "last.pt").exists()
    argv = ["train", "--out", str(out), *(["--resume", "--quiet"] if resume else ARGS)]
    return subprocess.Popen(
        [sys.executable, "-m", "torch_nnosc", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _reported(out: Path) -> int:
    try:
        return len(json.loads((out / "metrics.json").read_text())["passes"])
    except (OSError, ValueError, KeyError):
        return 0


def _kill_point(rng: random.Random, i: int) -> tuple[int, float]:
    """The i-th kill: (new passes to wait for, then seconds; 0 passes: seconds after the start). The kinds
    take turns: right after a pass is reported (its checkpoints are being saved), mid-pass, start-up."""
    kind = ("save", "mid-pass", "save", "mid-pass", "start-up")[i % 5]
    if kind == "start-up":
        return 0, rng.uniform(0.2, 3.0)
    return rng.choice((1, 2)), rng.uniform(0.0, 0.03) if kind == "save" else rng.uniform(0.03, 0.8)


def _run_until(proc: subprocess.Popen, out: Path, passes: int, seconds: float) -> bool:
    """Let the process run until ``passes`` passes are reported and ``seconds`` more; SIGKILL it. False if it
    finished first."""
    target = _passes_done(out) + passes
    deadline = None if passes else time.monotonic() + seconds
    while proc.poll() is None:
        if deadline is None and _reported(out) >= target:
            deadline = time.monotonic() + seconds
        if deadline is not None and time.monotonic() >= deadline:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
            return True
        time.sleep(0.002)
    return False


def _passes_done(out: Path) -> int:
    return load_checkpoint(out / "last.pt")["pass_index"] + 1 if (out / "last.pt").exists() else 0


def _check_folder_is_whole(out: Path) -> None:
    """Every visible file complete; only a hidden temporary file may be left by a kill mid-save."""
    if not out.exists():
        return
    for path in out.iterdir():
        if path.name.startswith("."):
            assert path.name.endswith(".tmp") or path.name.startswith(".nnosc-probe."), path
            continue
        if path.suffix == ".pt":
            ckpt = torch.load(path, map_location="cpu", weights_only=True)  # plain data, whole
            assert ckpt["format"] == "torch_nnosc.checkpoint" and 0 <= ckpt["pass_index"] < PASSES
        elif path.name == "metrics.json":
            assert len(json.loads(path.read_text())["passes"]) <= PASSES
        else:
            raise AssertionError(f"unexpected file {path}")


def _networks(out: Path) -> dict[str, torch.Tensor]:
    state = torch.load(out / "last.pt", map_location="cpu", weights_only=True)["state_dict"]
    return {k: v for k, v in state.items() if k.startswith("networks.")}


def _metrics(out: Path) -> list[dict]:
    passes = json.loads((out / "metrics.json").read_text())["passes"]
    return [{k: v for k, v in p.items() if k != "wall_seconds"} for p in passes]


def test_sigkill_at_random_moments_then_resume_gives_the_uninterrupted_weights(tmp_path):
    t0 = time.monotonic()
    reference = tmp_path / "reference"
    assert _in_process("train", "--out", reference, *ARGS) == 0
    assert _passes_done(reference) == PASSES
    expected, expected_metrics = _networks(reference), _metrics(reference)
    assert expected and any(float(v.abs().max()) > 0 for v in expected.values())

    rng = random.Random(SEED)
    kills, chains, log = 0, 0, []
    while kills < KILLS:
        chains += 1
        out = tmp_path / f"chain{chains}"
        while _passes_done(out) < PASSES and kills < KILLS:
            assert time.monotonic() - t0 < BUDGET_S, f"out of time after {kills} kills: {log}"
            passes, seconds = _kill_point(rng, kills)
            proc = _start(out)
            kills += _run_until(proc, out, passes, seconds)
            stderr = proc.stderr.read().decode(errors="replace")
            proc.stderr.close()
            assert "Traceback" not in stderr, stderr
            assert proc.returncode in (0, -signal.SIGKILL), (proc.returncode, stderr)
            left = sorted(p.name for p in out.glob(".*.tmp")) if out.exists() else []
            log.append((chains, passes, round(seconds, 3), proc.returncode, _passes_done(out), *left))
            _check_folder_is_whole(out)
        if _passes_done(out) < PASSES:  # finish the last chain without a kill
            argv = ["--resume", "--quiet"] if (out / "last.pt").exists() else ARGS
            assert _in_process("train", "--out", out, *argv) == 0, log
        _check_folder_is_whole(out)
        got = _networks(out)
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            assert torch.equal(got[key], value), f"chain {chains}: {key} differs after resume ({log})"
        assert _metrics(out) == expected_metrics, f"chain {chains}: the per-pass metrics differ ({log})"
    assert kills >= KILLS
    print(f"{kills} kills in {chains} chains, {time.monotonic() - t0:.0f} s: {log}")


def test_ctrl_c_during_start_up_exits_130_with_one_line(tmp_path):
    """SIGINT while the command imports torch and MuJoCo, builds the model and checks the trajectory:
    exit 130, one line saying so, no traceback (not a half-imported module's error, not an abort)."""
    rng = random.Random(SEED)
    delays = [0.25, 0.3, 0.35, 0.45, *sorted(rng.uniform(0.5, 2.5) for _ in range(4))]
    for i, delay in enumerate(delays):
        proc = subprocess.Popen(
            [sys.executable, "-m", "torch_nnosc", "train", "--out", str(tmp_path / f"i{i}"), *ARGS],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # a background shell ignores it
        )
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 130, (delay, proc.returncode, stderr)
        assert "Traceback" not in stderr and "Error" not in stderr, (delay, stderr)
        assert [line for line in lines if "interrupted" in line] == lines[-1:], (delay, stderr)
