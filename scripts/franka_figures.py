#!/usr/bin/env python3
"""The real-arm figures of docs/online.md, on franky-sim (a simulated FR3 behind libfranka's protocol).

Steps (each in its own process: pylibfranka and franky-control cannot share one):

* ``train``: ``nnosc train --robot fr3`` (the fr3 preset's warm-up, in simulation, gravity compensated
  as the robot does it);
* ``circle``: ``nnosc run --connect franka://HOST --seconds 60`` from that checkpoint on a fresh
  franky-sim: ‖e_pos‖ max and RMS over the last 20 s, the torque-rate limit's share;
* ``franky``: ``scripts/franky_tracker.py``: franky's CartesianImpedanceTracker on the same circle at
  2,000 N/m and a stiffness sweep (1 N m per tick torque step limit);
* ``replay``: ``nnosc replay`` of the circle's recording (largest torque difference);
* ``kill``: ``nnosc run`` SIGKILLed 8 s in: the recording reads back and replays;
* ``timing``: a 5-minute ``nnosc run``: per-tick compute percentiles and late ticks.

Writes ``--out DIR/figures.json`` and prints a summary. Run it on a quiet machine: the timing shares
two cores with the server.

    python scripts/franka_figures.py --out /tmp/franka_figures [--steps train,circle,franky,replay,kill,timing]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

STEPS = ("train", "circle", "franky", "replay", "kill", "timing")
HERE = Path(__file__).resolve().parent


def _run(cmd: list[str], log: Path, timeout: float) -> int:
    print("$", " ".join(cmd), flush=True)
    with open(log, "w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, timeout=timeout).returncode
    print(f"  exit {rc}; log {log}", flush=True)
    return rc


def _nnosc(*args: str) -> list[str]:
    return [sys.executable, "-m", "torch_nnosc", *args]


def _online(out: Path, name: str, ckpt: Path, seconds: float, extra: list[str]) -> dict:
    from torch_nnosc.hardware.franky_sim import FrankySim

    with FrankySim.start(log=out / f"{name}-franky-sim.log") as sim:
        cmd = _nnosc(
            "run", "--checkpoint", str(ckpt), "--connect", f"franka://{sim.host}", "--seconds", str(seconds),
            "--out", str(out / name), "--quiet", *extra,
        )  # fmt: skip
        rc = _run(cmd, out / f"{name}.log", timeout=seconds * 3 + 300)
    metrics = json.loads((out / name / "metrics.json").read_text())
    return {"exit": rc, "metrics": metrics}


def step_train(out: Path) -> dict:
    t0 = time.monotonic()
    rc = _run(_nnosc("train", "--robot", "fr3", "--out", str(out / "train"), "--quiet"), out / "train.log", 3600)
    metrics = json.loads((out / "train" / "metrics.json").read_text())
    return {"exit": rc, "wall_s": time.monotonic() - t0, "metrics": metrics}


def step_circle(out: Path) -> dict:
    return _online(out, "circle", out / "train" / "last.pt", 60.0, [])


def step_timing(out: Path) -> dict:
    return _online(out, "timing", out / "train" / "last.pt", 300.0, [])


def step_franky(out: Path) -> dict:
    path = out / "franky.json"
    cmd = [sys.executable, str(HERE / "franky_tracker.py"), "--json", str(path)]
    rc = _run(cmd, out / "franky.log", 1800)
    return {"exit": rc, **json.loads(path.read_text())}


def step_replay(out: Path) -> dict:
    rec = out / "circle" / "recording.arrows"
    rc = _run(_nnosc("replay", str(rec), "--checkpoint", str(out / "train" / "last.pt")), out / "replay.log", 900)
    return {"exit": rc, "output": (out / "replay.log").read_text().strip().splitlines()[-2:]}


def step_kill(out: Path) -> dict:
    """SIGKILL ``nnosc run`` 8 s after it starts tracking; the recording must read back and replay."""
    from torch_nnosc.hardware.franky_sim import FrankySim
    from torch_nnosc.hardware.recorder import read_recording

    ckpt = out / "train" / "last.pt"
    rec = out / "kill" / "recording.arrows"
    with FrankySim.start(log=out / "kill-franky-sim.log") as sim:
        cmd = _nnosc(
            "run", "--checkpoint", str(ckpt), "--connect", f"franka://{sim.host}", "--seconds", "60",
            "--out", str(out / "kill"), "--quiet",
        )  # fmt: skip
        with open(out / "kill.log", "w") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
            time.sleep(15.0)  # start-up (the cached step loads in < 1 s), hold, move, then tracking
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    r = read_recording(rec)
    rc = _run(_nnosc("replay", str(rec), "--checkpoint", str(ckpt)), out / "kill-replay.log", 600)
    return {
        "rows": r.n_rows,
        "seconds": r.n_rows / 1000.0,
        "complete": r.complete,
        "truncated_bytes": r.truncated_bytes,
        "replay_exit": rc,
        "replay": (out / "kill-replay.log").read_text().strip().splitlines()[-1:],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--steps", default=",".join(STEPS))
    args = p.parse_args(argv)
    steps = [s for s in args.steps.split(",") if s]
    unknown = set(steps) - set(STEPS)
    if unknown:
        p.error(f"unknown steps {sorted(unknown)} (known: {', '.join(STEPS)})")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "figures.json"
    results = json.loads(path.read_text()) if path.is_file() else {}
    results["machine"] = {"node": platform.node(), "processor": platform.processor(), "cpus": os.cpu_count()}
    for step in steps:
        t0 = time.monotonic()
        results[step] = globals()[f"step_{step}"](args.out)
        results[step]["date_utc"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        results[step]["step_wall_s"] = round(time.monotonic() - t0, 1)
        path.write_text(json.dumps(results, indent=2, default=str))
        print(f"{step}: done in {results[step]['step_wall_s']} s", flush=True)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
