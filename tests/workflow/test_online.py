"""nnosc run / nnosc replay as library calls and commands, on the simulated robot (sim://): outputs,
refusals before connecting, exact replay, exit codes."""

import json

import numpy as np
import pytest
import torch

from torch_nnosc.cli import main
from torch_nnosc.errors import CheckpointError, ConfigError, OutputError
from torch_nnosc.hardware import connect as connect_module
from torch_nnosc.hardware.motion import Phase
from torch_nnosc.hardware.recorder import read_recording
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import save_checkpoint
from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.online import run_online_checkpoint
from torch_nnosc.workflow.replay import replay

# the eager step is slower than half a period: the latency warning is expected here
pytestmark = pytest.mark.filterwarnings("ignore:the loop's p99.9:RuntimeWarning")

# a short bring-up: 0.1 s hold, 0.1 s minimum move, 0.3 s tracking, 0.1 s ramp-down (eager step)
SHORT = [
    "controller.compile=false",
    "logging.tensorboard=false",
    "online.hold_seconds=0.1",
    "online.min_move_seconds=0.1",
    "online.stop_seconds=0.1",
    "online.realtime=false",
]


def _checkpoint(path, robot="puma560", extra=()):
    cfg = load_config("nn_observer", [*SHORT, *extra], robot=robot)
    controller = build_controller(cfg)
    q = torch.as_tensor(controller.robot.keyframe("home"), dtype=torch.float64).unsqueeze(0)
    p, R = Kinematics(controller.robot).forward_kinematics(q)
    for k in range(20):  # weights that moved: a replay from zero weights would hide a wrong start
        controller(q + 1e-4 * k, TaskTarget.hold(p[0], R[0]))
    return save_checkpoint(path, controller, cfg, 0, 1)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return _checkpoint(tmp_path_factory.mktemp("ckpt") / "last.pt")


@pytest.fixture(scope="module")
def run(ckpt, tmp_path_factory):
    out = tmp_path_factory.mktemp("online") / "run"
    return run_online_checkpoint(ckpt, "sim://", seconds=0.3, out_dir=out, overrides=SHORT)


def test_a_sim_run_tracks_writes_its_outputs_and_records_every_tick(run):
    m = run.metrics
    assert m["status"] == "ok" and run.result.status == "ok"
    assert m["seconds_tracked"] == pytest.approx(0.3)
    assert np.isfinite(m["tracking"]["max_mm"]) and m["tracking"]["max_mm"] < 20.0
    on_disk = json.loads((run.out_dir / "metrics.json").read_text())
    assert on_disk["ticks"] == run.result.ticks
    for name in ("online_error.png", "online_torque.png", "online_timing.png"):
        assert (run.out_dir / name).stat().st_size > 1000
    rec = read_recording(run.recording)
    assert rec.complete and rec.n_rows == run.result.ticks
    np.testing.assert_array_equal(rec.columns["tau_sent"], run.result.tau_sent)
    assert list(np.unique(rec.columns["phase"])) == [Phase.HOLD, Phase.MOVE, Phase.TRACK, Phase.STOP]
    assert rec.metadata["robot"] == "puma560" and rec.metadata["adapt"] is True
    for part in ("latency", "controller", "safety", "recorder", "period"):
        assert m["timing_us"][part]["ticks"] > 0


def test_the_replay_of_a_run_gives_the_same_torques_to_the_bit(run, ckpt, tmp_path):
    report = replay(run.recording, ckpt, out_dir=tmp_path / "replay")
    assert report.max_abs_diff == 0.0
    assert report.ticks_compared == report.ticks == run.result.ticks
    assert (tmp_path / "replay" / "replay_torque.png").is_file()


def test_replay_detects_a_different_controller(run, tmp_path):
    other = _checkpoint(tmp_path / "other.pt", extra=["networks.g.F=1.0"])
    with pytest.raises(CheckpointError, match="not the checkpoint"):
        replay(run.recording, other)


def test_a_checkpoint_of_another_arm_is_refused_before_connecting(ckpt, tmp_path, monkeypatch):
    def no_connection(*args, **kwargs):
        raise AssertionError("connected")

    monkeypatch.setattr("torch_nnosc.workflow.online.connect", no_connection)
    with pytest.raises(CheckpointError, match="puma560.*fr3"):
        run_online_checkpoint(ckpt, "franka://127.0.0.1", out_dir=tmp_path / "o", overrides=SHORT)
    assert not (tmp_path / "o").exists()


def test_a_franka_checkpoint_of_a_model_without_gravity_compensation_is_refused(tmp_path, monkeypatch):
    """The fr3's kinematics, but a model that does not say the robot adds gravity: its controller
    would add gravity on top of the Franka's own."""
    from torch_nnosc.model.robot import robot_path

    text = robot_path("fr3").read_text()
    assert '<numeric name="gravity_compensated" data="1"/>' in text
    model = tmp_path / "fr3_plain.xml"
    model.write_text(text.replace('<numeric name="gravity_compensated" data="1"/>', ""))
    path = _checkpoint(tmp_path / "fr3.pt", robot=str(model))
    monkeypatch.setattr("torch_nnosc.workflow.online.connect", lambda *a, **k: pytest.fail("connected"))
    with pytest.raises(CheckpointError, match="does not add gravity itself.*adds gravity itself"):
        run_online_checkpoint(path, "franka://127.0.0.1", out_dir=tmp_path / "o", overrides=SHORT)


def test_outputs_are_never_replaced(run, ckpt):
    with pytest.raises(OutputError, match="metrics.json"):
        run_online_checkpoint(ckpt, "sim://", seconds=0.3, out_dir=run.out_dir, overrides=SHORT)
    with pytest.raises(OutputError, match="never replaced"):
        run_online_checkpoint(ckpt, "sim://", seconds=0.3, out_dir=run.out_dir / "x", record=run.recording)
    with pytest.raises(OutputError, match="checkpoint"):
        run_online_checkpoint(ckpt, "sim://", seconds=0.3, out_dir=run.out_dir / "y", record=ckpt)


@pytest.mark.parametrize(
    "url, message",
    [
        ("franka://", "needs the robot's host"),
        ("ur://10.0.0.2", "unknown scheme"),
        ("sim://host", "takes no host"),
        ("sim://?realtime=2", "must be 0 or 1"),
        ("sim://?speed=1", "unknown option"),
        ("127.0.0.1", "must look like"),
    ],
)
def test_a_bad_robot_url_is_a_config_error(url, message):
    with pytest.raises(ConfigError, match=message):
        connect_module.parse_url(url)


def test_the_command_exits_4_on_a_safety_trip_and_the_recording_replays(ckpt, tmp_path, capsys):
    out = tmp_path / "trip"
    argv = ["run", "--checkpoint", str(ckpt), "--connect", "sim://", "--seconds", "0.3", "--out", str(out)]
    sets = [f"--set={s}" for s in [*SHORT, "safety.tracking_error_limit=1e-7"]]
    assert main([*argv, *sets, "--quiet"]) == 4
    err = capsys.readouterr().err
    assert "safety trip" in err and "tracking_error" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "tripped" and metrics["trip"]["rule"] == "tracking_error"
    rec = read_recording(out / "recording.arrows")
    tripped = int(np.flatnonzero(rec.columns["phase"] == Phase.FALLBACK)[0])
    assert np.isnan(rec.columns["tau_controller"][tripped:]).all()  # not called from the trip on
    assert main(["replay", str(out / "recording.arrows"), "--checkpoint", str(ckpt)]) == 0
    assert "max_abs_torque_diff 0" in capsys.readouterr().out


def test_the_command_refuses_a_bad_url_with_exit_2(ckpt, tmp_path, capsys):
    assert main(["run", "--checkpoint", str(ckpt), "--connect", "tcp://x", "--out", str(tmp_path / "o")]) == 2
    assert "unknown scheme" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("online.cpu=100000", "online.cpu"),
        ("online.priority=0", "online.priority"),
        ("online.spin_us=-1", "online.spin_us"),
        ("safety.late_factor=1.0", "late_factor"),
        ("safety.workspace_min=[0, 0, 0]", "give both or neither"),
        ("online.seconds=0", "online.seconds"),
    ],
)
def test_bad_online_and_safety_keys_are_refused_before_connecting(ckpt, tmp_path, override, message, monkeypatch):
    monkeypatch.setattr("torch_nnosc.workflow.online.connect", lambda *a, **k: pytest.fail("connected"))
    with pytest.raises(ConfigError, match=message):
        run_online_checkpoint(ckpt, "sim://", out_dir=tmp_path / "o", overrides=[*SHORT, override])


def test_a_cpu_the_process_may_not_use_is_refused_before_the_first_tick(ckpt, tmp_path):
    import os

    missing = max(os.sched_getaffinity(0)) + 1  # valid as a key, not a CPU of this machine
    with pytest.raises(ConfigError, match=f"online.cpu {missing}"):
        run_online_checkpoint(
            ckpt, "sim://", seconds=0.1, out_dir=tmp_path / "o", overrides=[*SHORT, f"online.cpu={missing}"]
        )


@pytest.mark.slow
def test_the_loop_pinned_paced_and_spinning_gives_the_same_torques(ckpt, tmp_path):
    """The compiled step, stepped freely, then pinned to a CPU, paced to the wall clock and
    busy-waiting between ticks: that changes when the loop computes, not what; the paced ticks
    come a period apart in wall time."""
    import os
    import time

    compiled = [*SHORT, "controller.compile=true"]
    free = run_online_checkpoint(ckpt, "sim://", seconds=0.5, out_dir=tmp_path / "f", overrides=compiled)
    cpu, before = min(os.sched_getaffinity(0)), os.sched_getaffinity(0)
    sets = [*compiled, "online.realtime=true", f"online.cpu={cpu}", "online.spin_us=300"]
    t0 = time.monotonic()
    paced = run_online_checkpoint(ckpt, "sim://", seconds=0.5, out_dir=tmp_path / "p", overrides=sets)
    wall = time.monotonic() - t0
    np.testing.assert_array_equal(paced.result.tau_sent, free.result.tau_sent)
    assert np.median(paced.result.compute["busy"]) < 1e-3  # the work of a tick, the wait excluded
    assert wall > 0.95 * paced.result.ticks / 1000.0
    assert os.sched_getaffinity(0) == before  # undone after the loop


def test_a_tampered_recording_does_not_replay_and_the_command_exits_1(run, ckpt, tmp_path, capsys):
    """The replay is a real comparison: one joint reading changed by one encoder count changes the
    torques from that tick on."""
    import pyarrow as pa

    from torch_nnosc.hardware.recorder import FlightRecorder, read_recording

    rec = read_recording(run.recording)
    cols = {k: v.copy() for k, v in rec.columns.items()}
    k = rec.n_rows // 2
    cols["q"][k, 0] += 2 * np.pi / 2**20
    path = tmp_path / "tampered.arrows"
    with FlightRecorder(path, n_joints=rec.n_joints, metadata=rec.metadata) as out:
        for i in range(rec.n_rows):
            out.append(*(cols[c.name][i] if c.name != "R_d" else cols["R_d"][i].reshape(3, 3) for c in _columns()))
    assert pa.ipc.open_stream(str(path)).read_all().num_rows == rec.n_rows
    report = replay(path, ckpt, out_dir=tmp_path / "r")
    assert report.max_abs_diff > 0.0
    assert main(["replay", str(path), "--checkpoint", str(ckpt), "--out", str(tmp_path / "r2")]) == 1


def _columns():
    from torch_nnosc.hardware.recorder import COLUMNS

    return COLUMNS


@pytest.mark.slow
def test_ctrl_c_during_nnosc_run_ramps_down_and_exits_130(ckpt, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "int"
    cmd = [sys.executable, "-m", "torch_nnosc"]
    cmd += ["run", "--checkpoint", str(ckpt), "--connect", "sim://", "--seconds", "20", "--out", str(out), "--quiet"]
    cmd += [f"--set={s}" for s in [*SHORT[:-1], "online.realtime=true"]]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # until it tracks: 1 s recorded
        time.sleep(0.2)
        rec = out / "recording.arrows"
        if rec.exists() and read_recording(rec).n_rows >= 1000:
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "ramped down" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics["ticks"] < 20000
    r = read_recording(out / "recording.arrows")
    assert r.complete and r.columns["phase"][-1] == Phase.STOP
    np.testing.assert_array_equal(r.columns["xd_dot"][-10:], 0.0)
