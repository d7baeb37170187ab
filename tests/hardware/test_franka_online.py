"""nnosc run against franky-sim over libfranka's own protocol (pylibfranka): a hold, adaptive tracking
from a simulation warm-up, the deadline watchdog on a stalled client, the server lost mid-run, and a
checkpoint of another arm refused before connecting."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from torch_nnosc.cli import main
from torch_nnosc.hardware.motion import Phase
from torch_nnosc.hardware.recorder import read_recording
from torch_nnosc.workflow.online import run_online_checkpoint
from torch_nnosc.workflow.replay import replay

pytestmark = [pytest.mark.franka, pytest.mark.slow]
# a short bring-up, so each run takes a few seconds of robot time
SHORT = ["online.hold_seconds=0.5", "online.min_move_seconds=0.5", "online.stop_seconds=0.5"]
# franky-sim runs free: on a loaded 2-core machine (CI) the server itself can stall for tens of ms,
# which its clock reports as a long period; the tests that are not about the watchdog widen it
PATIENT = ["safety.deadline=0.5", "safety.late_ticks=1000"]


@pytest.fixture(scope="module")
def fr3_checkpoint(tmp_path_factory):
    """A warm-up in simulation on the fr3 preset (gravity compensated, as the robot does it): one
    pass of 12 s, the compiled step (compiled once into the test cache)."""
    pytest.importorskip("pylibfranka", reason="pylibfranka is not installed (pip install torch-nnosc[franka])")
    out = tmp_path_factory.mktemp("fr3") / "train"
    argv = ["train", "--robot", "fr3", "--out", str(out), "--quiet"]
    sets = ["warmup.passes=1", "warmup.seconds=12", "logging.tensorboard=false"]
    assert main([*argv, *(f"--set={s}" for s in sets)]) == 0
    return out / "last.pt"


def _run(ckpt, host, out, seconds, extra=(), **kwargs):
    return run_online_checkpoint(
        ckpt, f"franka://{host}", seconds=seconds, out_dir=out, overrides=[*SHORT, *extra], **kwargs
    )


def test_a_5_s_hold_keeps_the_measured_pose(fr3_checkpoint, franky_sim, tmp_path):
    report = _run(fr3_checkpoint, franky_sim, tmp_path / "hold", 0.1, ["online.hold_seconds=5.0", *PATIENT])
    r = report.result
    assert r.status == "ok", r.error or r.trip
    hold = r.phase == Phase.HOLD
    assert np.count_nonzero(hold) >= 5000
    e = r.e_pos[hold]
    assert np.nanmax(e) < 0.5e-3, np.nanmax(e)  # [m]
    assert r.tau_sent.shape[1] == 7 and np.isfinite(r.tau_sent).all()


def test_adaptive_tracking_from_a_simulation_warm_up(fr3_checkpoint, franky_sim, tmp_path):
    """The circle (r = 5 cm, T = 4 s) for 10 s, the rate limit of 1 N m a tick on: within 3 mm over
    the last 4 s, every torque step within the limit, and the replay exact."""
    report = _run(fr3_checkpoint, franky_sim, tmp_path / "circle", 10.0, ["online.measure_seconds=4.0", *PATIENT])
    r, m = report.result, report.metrics
    assert r.status == "ok", r.error or r.trip
    assert m["tracking"]["max_mm"] < 3.0, m["tracking"]
    steps = np.abs(np.diff(r.tau_sent, axis=0))
    assert steps.max() <= 1.0 + 1e-9
    assert replay(report.recording, fr3_checkpoint).max_abs_diff == 0.0


class _Stalling:
    """Wraps a FrankaRobot: before the read of tick ``at``, the client sleeps ``seconds`` (a late client:
    the server runs on with the last torque, and the period it reports shows the gap). With
    ``robot_clock`` the stall is ``seconds`` of the robot's time: franky-sim runs at 0.7-0.9x real
    time, so the wall-clock sleep is stretched by the real-time factor measured so far."""

    def __init__(self, robot, at: int, seconds: float, robot_clock: bool = False):
        self.robot, self.at, self.seconds, self.robot_clock = robot, at, seconds, robot_clock
        self.tick, self.wall0, self.t = -1, 0.0, 0.0
        self.received: list[np.ndarray] = []  # tau_J_d: the torque command the robot reports it got

    def __getattr__(self, name):
        return getattr(self.robot, name)

    def read(self):
        self.tick += 1
        if self.tick == self.at:
            factor = self.t / (time.monotonic() - self.wall0) if self.robot_clock else 1.0
            time.sleep(self.seconds / min(factor, 1.0))
        reading = self.robot.read()
        self.received.append(np.asarray(self.robot.last_state.tau_J_d, dtype=np.float64))
        if self.tick == 0:
            self.wall0 = time.monotonic()
        self.t = reading.t
        return reading

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.robot.close()


def _stalled(monkeypatch, at: int, seconds: float, robot_clock: bool = False) -> list[_Stalling]:
    from torch_nnosc.hardware import connect as connect_module

    real = connect_module.connect
    made: list[_Stalling] = []

    def stalling(*args, **kwargs):
        made.append(_Stalling(real(*args, **kwargs), at, seconds, robot_clock))
        return made[-1]

    monkeypatch.setattr("torch_nnosc.workflow.online.connect", stalling)
    return made


def test_a_5_ms_stall_is_counted_and_a_30_ms_stall_trips_the_watchdog(
    fr3_checkpoint, franky_server, tmp_path, monkeypatch
):
    _stalled(monkeypatch, at=700, seconds=0.005)
    r = _run(fr3_checkpoint, franky_server.host, tmp_path / "late", 0.5).result
    assert r.status == "ok" and r.trip is None
    assert r.period[700] >= 0.003 and (r.flags[700] & 8)  # counted late, not tripped

    franky_server.stop()  # a fresh server for the second run
    from torch_nnosc.hardware.franky_sim import FrankySim

    with FrankySim.start(log=tmp_path / "second.log") as sim:
        robots = _stalled(monkeypatch, at=700, seconds=0.030, robot_clock=True)
        report = _run(fr3_checkpoint, sim.host, tmp_path / "trip", 0.5)
    r = report.result
    assert r.status == "tripped" and r.trip.rule == "deadline" and r.trip.tick == 700
    fallback = r.phase == Phase.FALLBACK
    assert np.flatnonzero(fallback)[0] == 700
    # the fallback of a robot that holds gravity itself: zero torque, reached at the rate limit
    sent = r.tau_sent[fallback]
    assert np.abs(np.diff(np.vstack([r.tau_sent[699], sent]), axis=0)).max() <= 1.0 + 1e-9
    np.testing.assert_array_equal(sent[-1], 0.0)
    rec = read_recording(report.recording)
    assert rec.complete and np.isnan(rec.columns["tau_controller"][700:]).all()
    # what the robot itself reports it received (tau_J_d, float32 on the wire): the same ramp, no jump
    # the state of tick k carries the last command the server had: that of tick k - 1, or an
    # earlier one where a command crossed the next state on the wire
    received = np.array(robots[0].received[1:])
    sent = r.tau_sent[: len(received)]
    for lag in range(4):
        match = np.abs(received[lag:] - sent[: len(sent) - lag]).max(axis=1) < 1e-4
        if lag == 0:
            matched = np.r_[match]
        else:
            matched[lag:] |= match
    assert matched[5:].all()  # every command the robot got is one the safety layer sent
    # the steps it got are the rate limit's, but right after the stall: there a command can be
    # superseded by the next before the server applies it (two limit steps at once, see docs/online.md)
    steps = np.abs(np.diff(received[699:], axis=0)).max(axis=1)
    assert steps[:2].max() <= 2.0 + 1e-4 and steps[2:].max() <= 1.0 + 1e-4
    assert np.abs(received[-1]).max() < 1e-6


def test_the_server_killed_mid_run_exits_5_and_the_recording_replays(fr3_checkpoint, franky_server, tmp_path):
    out = tmp_path / "lost"
    cmd = [
        sys.executable, "-m", "torch_nnosc",
        "run", "--checkpoint", str(fr3_checkpoint), "--connect", f"franka://{franky_server.host}",
        "--seconds", "30", "--out", str(out), "--quiet", *(f"--set={s}" for s in [*SHORT, *PATIENT]),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:  # until the run has recorded 2 s (read while it is written)
        time.sleep(0.2)
        if (out / "recording.arrows").exists() and read_recording(out / "recording.arrows").n_rows >= 2000:
            break
    franky_server.kill()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 5, err
    assert "robot error" in err and "UDP receive" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "robot_error"
    rec = read_recording(out / "recording.arrows")
    assert rec.complete and rec.n_rows == metrics["ticks"] > 1000
    assert replay(out / "recording.arrows", fr3_checkpoint).max_abs_diff == 0.0


def test_a_checkpoint_of_another_arm_is_refused_before_connecting(tmp_path, capsys):
    """No server listens: the refusal must come before any connection attempt (exit 2, not 5)."""
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.checkpoint import save_checkpoint
    from torch_nnosc.workflow.config import load_config

    cfg = load_config("nn_observer", ["controller.compile=false"], robot="panda")
    ckpt = save_checkpoint(tmp_path / "panda.pt", build_controller(cfg), cfg, 0, 1)
    rc = main(["run", "--checkpoint", str(ckpt), "--connect", "franka://127.0.0.1", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "holds a controller for panda" in err and "fr3" in err
