"""The ``nnosc`` command: train / resume / eval / compare, exit codes (0 ok, 1 diverged, 2 bad input,
130 interrupted), one-line errors and outputs checked before any simulation.

Most commands run in-process through ``torch_nnosc.cli.main`` (no interpreter start-up per call);
signals, ``--help`` and the default output folder run in a real subprocess."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO, CliResult, run_nnosc

from torch_nnosc.workflow.checkpoint import load_checkpoint, load_controller

FAST = ["--quiet", "--set", "controller.compile=false", "--set", "warmup.seconds=0.2"]


def nnosc(*args, check=True) -> CliResult:
    """Run ``nnosc ARGS`` in this process (conftest.run_nnosc); ``check``: fail on a non-zero exit."""
    result = run_nnosc(*args)
    if check and result.returncode != 0:
        raise AssertionError(f"exit {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}")
    return result


def _subprocess(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "torch_nnosc", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _one_line_error(result, code=2, command=None):
    """Exit status ``code`` and exactly one line on stderr, no traceback."""
    assert result.returncode == code, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    if command:
        assert lines[0].startswith(f"nnosc {command}: error: "), lines[0]
    return lines[0]


def _tags(event_dir: Path) -> set:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for path in event_dir.glob("**/events.out.tfevents.*"):
        acc = EventAccumulator(str(path))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "obs"
    result = nnosc("train", "--out", out, *FAST, "--set", "warmup.passes=2")
    return out, result


# --- train / resume / eval ------------------------------------------------------------------------------
def test_train_writes_checkpoints_metrics_and_tensorboard(trained):
    out, result = trained
    assert result.returncode == 0
    assert "pass 1:" in result.stderr and "pass 2:" in result.stderr
    assert {"last.pt", "pass_01.pt", "pass_02.pt", "metrics.json"} <= {p.name for p in out.iterdir()}
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["passes"]) == 2 and all(p["status"] == "ok" for p in metrics["passes"])
    assert metrics["config"]["controller"]["compile"] is False and metrics["config"]["warmup"]["seconds"] == 0.2
    assert metrics["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt["pass_index"] == 1 and ckpt["package_version"] and ckpt["robot"] == "puma560"
    torch.testing.assert_close(
        ckpt["state_dict"]["networks.nets.g.W"],
        load_checkpoint(out / "pass_02.pt")["state_dict"]["networks.nets.g.W"],
        rtol=0,
        atol=0,
    )
    assert float(ckpt["state_dict"]["networks.nets.g.W"].abs().max()) > 0  # it learned
    tags = _tags(out / "tb")
    for term in ("M", "B", "g", "tau"):
        assert f"weights/W_{term}" in tags and f"weights/V_{term}" in tags
    assert {"error/pos_mm", "error/ori_deg", "pass/max_pos_mm", "pass/saturation_fraction"} <= tags
    assert "hparam/max_pos_mm" in tags  # the run's hyper-parameters with its result


@pytest.mark.slow
def test_eval_writes_metrics_and_figures(trained, tmp_path):
    out, _ = trained
    result = nnosc(
        "eval",
        "--checkpoint",
        out / "last.pt",
        "--out",
        tmp_path,
        "--quiet",
        "--set",
        "warmup.seconds=0.3",
        "--json",
        tmp_path / "extra.json",
    )
    assert "NN with velocity observer" in result.stdout
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["metrics"]["status"] == "ok" and metrics["metrics"]["max_pos_mm"] > 0
    assert metrics["metrics"]["seconds"] == pytest.approx(0.3) and metrics["adapt"] is True
    assert metrics["machine"]["torch"] == torch.__version__
    assert json.loads((tmp_path / "extra.json").read_text()) == metrics
    for name in (
        "fig4_path_xy.png",
        "fig5_position_error.png",
        "fig6_orientation_error.png",
        "fig7_8_weight_norms.png",
    ):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    eval_tags = _tags(tmp_path / "tb")
    assert "weights/W_M" in eval_tags and "hparam/max_pos_mm" in eval_tags


@pytest.mark.slow
def test_eval_without_adaptation_keeps_the_weights_and_reports_the_adaptive_run_beside(trained, tmp_path):
    out, _ = trained
    result = nnosc(
        "eval",
        "--checkpoint",
        out / "last.pt",
        "--out",
        tmp_path,
        "--no-adapt",
        *FAST,
        "--set",
        "logging.tensorboard=false",
    )
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["adapt"] is False and metrics["metrics"]["status"] == "ok"
    saved = load_checkpoint(out / "last.pt")["state_dict"]
    norms = metrics["metrics"]["weight_norms"]
    assert norms["W_g"] == pytest.approx(float(saved["networks.nets.g.W"].norm()), rel=1e-12)
    adaptive = metrics["adaptive_metrics"]  # the same weights, adapting: what freezing costs
    assert adaptive["status"] == "ok" and adaptive["weight_norms"]["W_g"] != norms["W_g"]
    assert metrics["frozen_over_adaptive"] == pytest.approx(metrics["metrics"]["max_pos_mm"] / adaptive["max_pos_mm"])
    assert "frozen weights" in result.stdout and "adaptive (same weights)" in result.stdout
    assert "frozen / adaptive max |e_pos|" in result.stderr


@pytest.mark.slow
def test_identify_writes_a_checkpoint_that_eval_reports(trained, tmp_path):
    out, _ = trained
    target = tmp_path / "ident.pt"
    sets = ["identify.seconds=0.5", "identify.drop_seconds=0.1", "identify.decimate=1"]
    result = nnosc(
        "identify",
        "--checkpoint",
        out / "last.pt",
        "--out",
        target,
        "--paths",
        "circle,sweep",
        "--json",
        tmp_path / "fit.json",
        *FAST,
        *[x for kv in sets for x in ("--set", kv)],
    )
    assert "logged circle" in result.stderr and "logged sweep" in result.stderr and "refit" in result.stderr
    report = json.loads((tmp_path / "fit.json").read_text())
    assert report["paths"] == ["circle", "sweep"] and report["fit"]["rows"] > 0
    assert torch.load(target, weights_only=True)["identification"]["fit"] == report["fit"]
    evaluated = nnosc("eval", "--checkpoint", target, "--out", tmp_path / "ev", "--no-adapt", *FAST)
    assert "identified" in evaluated.stderr
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text())["identification"]["fit"] == report["fit"]
    copy = tmp_path / "copy" / "last.pt"  # the default --out: next to the checkpoint
    copy.parent.mkdir()
    copy.write_bytes((out / "last.pt").read_bytes())
    nnosc("identify", "--checkpoint", copy, "--paths", "circle", *FAST, *[x for kv in sets for x in ("--set", kv)])
    assert (copy.parent / "identified.pt").is_file()


def test_identify_exits_1_when_a_logged_run_diverges_and_writes_nothing(trained, tmp_path):
    out, _ = trained
    sets = ["identify.seconds=0.5", "identify.drop_seconds=0.1", "run.divergence_bound_m=1e-7"]
    result = nnosc(
        "identify",
        "--checkpoint",
        out / "last.pt",
        "--out",
        tmp_path / "x.pt",
        *FAST,
        *[x for kv in sets for x in ("--set", kv)],
        check=False,
    )
    assert result.returncode == 1 and "diverged" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.slow
def test_resume_continues_from_the_saved_pass(tmp_path):
    out = tmp_path / "r"
    nnosc("train", "--out", out, *FAST, "--set", "warmup.passes=1")
    first = json.loads((out / "metrics.json").read_text())["passes"]
    result = nnosc("train", "--out", out, "--resume", "--quiet", "--set", "warmup.passes=2")
    assert "resuming" in result.stderr and "pass 2:" in result.stderr and "pass 1:" not in result.stderr
    passes = json.loads((out / "metrics.json").read_text())["passes"]
    assert len(passes) == 2 and passes[0] == first[0]
    assert load_checkpoint(out / "last.pt")["pass_index"] == 1


@pytest.mark.slow
def test_train_on_another_robot(tmp_path):
    """--robot ur5e trains on the UR5e preset; a resume with another --robot is refused."""
    out = tmp_path / "ur5e"
    result = nnosc(
        "train",
        "--robot",
        "ur5e",
        "--out",
        out,
        *FAST,
        "--set",
        "warmup.passes=1",
        "--set",
        "logging.tensorboard=false",
    )
    assert "on ur5e" in result.stderr
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt["robot"] == "ur5e" and ckpt["config"]["robot"]["model"] == "ur5e"
    assert ckpt["config"]["name"] == "ur5e_nn_observer" and ckpt["controller_type"] == "nn_observer"
    controller, _, _ = load_controller(out / "last.pt", compile=False)
    assert controller.robot.name == "ur5e" and controller.n_dof == 6
    line = _one_line_error(
        nnosc("train", "--out", out, "--resume", "--robot", "panda", "--quiet", check=False), command="train"
    )
    assert "--robot panda" in line and "ur5e" in line


def test_existing_run_needs_resume_and_bad_input_has_no_traceback(trained, tmp_path):
    out, _ = trained
    assert "use --resume" in _one_line_error(nnosc("train", "--out", out, *FAST, check=False), command="train")
    line = _one_line_error(nnosc("train", "--out", tmp_path / "x", "--set", "warmup.secnds=3", check=False))
    assert "unknown key 'warmup.secnds'" in line
    assert not (tmp_path / "x").exists()
    cut = tmp_path / "cut.pt"
    data = (out / "last.pt").read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    assert "truncated or corrupt" in _one_line_error(nnosc("eval", "--checkpoint", cut, check=False), command="eval")
    assert "checkpoint not found" in _one_line_error(nnosc("eval", "--checkpoint", tmp_path / "no.pt", check=False))
    line = _one_line_error(nnosc("eval", "--checkpoint", out / "last.pt", "--robot", "panda", *FAST, check=False))
    assert "--robot panda" in line and "puma560" in line
    assert "--resume needs --out" in _one_line_error(nnosc("train", "--resume", check=False))


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "--passes", "0"],
        ["train", "--bogus"],
        [],
        ["compare", "--payload", "-1"],
        ["compare", "--payload-at", "nan"],
        ["compare", "--controllers", "pid"],
    ],
)
def test_usage_errors_exit_2_with_one_line(argv):
    result = nnosc(*argv, check=False)
    line = _one_line_error(result)
    assert line.startswith("nnosc") and "error:" in line and "see nnosc" in line


# --- outputs are checked before any simulation -----------------------------------------------------------
def test_an_unwritable_out_fails_before_training(tmp_path):
    """--out a file, or a folder below a file: exit 2, one line, no simulation started, nothing written."""
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    for out in (blocker, blocker / "sub"):
        result = nnosc("train", "--out", out, *FAST, "--set", "warmup.passes=1", check=False)
        line = _one_line_error(result, command="train")
        assert "training" not in result.stderr and "pass 1" not in result.stderr
        assert str(blocker) in line
    assert not list(tmp_path.rglob("*.pt")) and blocker.read_text() == "not a folder"


def test_an_unwritable_json_fails_before_eval_and_compare(trained, tmp_path):
    out, _ = trained
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    for target in (folder, blocker / "m.json"):
        result = nnosc(
            "eval", "--checkpoint", out / "last.pt", "--out", tmp_path / "ev", "--json", target, *FAST, check=False
        )
        _one_line_error(result, command="eval")
        assert "evaluating" not in result.stderr and not (tmp_path / "ev").exists()
        result = nnosc(
            "compare", "--controllers", "lagrangian", "--seconds", "0.1", "--json", target, *FAST, check=False
        )
        _one_line_error(result, command="compare")
        assert "Lagrangian" not in result.stdout and "measured run" not in result.stderr
    result = nnosc("eval", "--checkpoint", out / "last.pt", "--out", blocker, *FAST, check=False)
    _one_line_error(result, command="eval")
    assert "evaluating" not in result.stderr
    assert not list(tmp_path.rglob("*.pt")) and not list(tmp_path.rglob("*.json"))


# --- compare ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_compare_prints_table1_and_writes_json(tmp_path):
    result = nnosc(
        "compare",
        "--controllers",
        "lagrangian",
        "nn_filtered",
        "--passes",
        "1",
        "--seconds",
        "0.3",
        "--json",
        tmp_path / "t1.json",
        "--quiet",
        "--set",
        "controller.compile=false",
    )
    assert "Lagrangian inverse dynamics" in result.stdout and "28.80 / 7.83" in result.stdout
    assert "payload peak" not in result.stdout
    data = json.loads((tmp_path / "t1.json").read_text())
    assert set(data["controllers"]) == {"lagrangian", "nn_filtered"}
    for r in data["controllers"].values():
        assert {"max_pos_mm", "max_ori_deg", "rms_pos_mm", "passes", "status"} <= set(r)
        assert r["status"] == "ok" and r["measured"]["seconds"] == pytest.approx(0.3)
    assert len(data["controllers"]["nn_filtered"]["passes"]) == 1
    assert data["command"].startswith("nnosc compare")


@pytest.mark.slow
def test_compare_with_a_config_file_runs_it_in_place_of_its_preset(tmp_path):
    """--config FILE (e.g. nnosc tune's best.yaml) replaces its type's preset; alone it runs only that
    controller, with --all the other presets too; two files of one type are refused (exit 2)."""
    cfg = tmp_path / "mine.yaml"
    cfg.write_text("name: mine\ncontroller:\n  type: nn_observer\n  lambda_1: 20.0\n")
    common = ["--passes", "1", "--seconds", "0.2", "--quiet", "--set", "controller.compile=false"]
    nnosc("compare", "--config", cfg, "--json", tmp_path / "a.json", *common)
    data = json.loads((tmp_path / "a.json").read_text())
    assert set(data["controllers"]) == {"nn_observer"}
    assert data["controllers"]["nn_observer"]["config"]["controller"]["lambda_1"] == 20.0
    nnosc(
        "compare",
        "--config",
        cfg,
        "--all",
        "--controllers",
        "nn_observer",
        "lagrangian",
        "--json",
        tmp_path / "b.json",
        *common,
    )
    data = json.loads((tmp_path / "b.json").read_text())
    assert set(data["controllers"]) == {"nn_observer", "lagrangian"}
    assert data["controllers"]["nn_observer"]["config"]["name"] == "mine"
    bad = nnosc("compare", "--config", cfg, "--config", cfg, *common, check=False)
    assert bad.returncode == 2 and "a second nn_observer config" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_compare_with_a_payload_picked_up_during_the_run(tmp_path):
    """--payload 3 --payload-at 0.3 reaches the plant of every run and adds the recovery columns."""
    result = nnosc(
        "compare",
        "--controllers",
        "nn_observer",
        "lagrangian",
        "--passes",
        "1",
        "--seconds",
        "0.6",
        "--payload",
        "3",
        "--payload-at",
        "0.3",
        "--json",
        tmp_path / "p.json",
        *FAST,
    )
    header = next(line for line in result.stdout.splitlines() if line.startswith("| controller"))
    assert "payload peak (mm)" in header and "recovery (s)" in header and "lasting (mm)" in header
    data = json.loads((tmp_path / "p.json").read_text())
    for name, r in data["controllers"].items():
        assert r["config"]["plant"]["payload_mass"] == 3.0 and r["config"]["plant"]["payload_at"] == 0.3, name
        assert set(r["payload"]) == {"payload_at_s", "level_mm", "peak_mm", "recovery_s", "lasting_mm"}, name
        assert r["payload"]["payload_at_s"] == 0.3
    assert data["controllers"]["nn_observer"]["payload"]["recovery_s"] is not None


@pytest.mark.slow
def test_compare_on_another_robot_has_no_paper_reference(tmp_path):
    result = nnosc(
        "compare",
        "--robot",
        "ur5e",
        "--controllers",
        "lagrangian",
        "--seconds",
        "0.2",
        *FAST,
        "--json",
        tmp_path / "u.json",
    )
    row = next(line for line in result.stdout.splitlines() if line.startswith("| Lagrangian"))
    assert row.rstrip().endswith("| - |")
    assert json.loads((tmp_path / "u.json").read_text())["controllers"]["lagrangian"]["robot"] == "ur5e"


# --- exit status 1: a diverged pass ---------------------------------------------------------------------
@pytest.mark.slow
def test_a_diverged_pass_exits_1_and_keeps_the_last_good_checkpoint(tmp_path):
    out = tmp_path / "d"
    nnosc(
        "train",
        "--config",
        "lagrangian",
        "--out",
        out,
        *FAST,
        "--set",
        "warmup.passes=1",
        "--set",
        "warmup.seconds=1.0",
        "--set",
        "logging.tensorboard=false",
    )
    good = (out / "last.pt").read_bytes()
    # resume with a velocity gain the filtered velocity cannot support: the next pass diverges
    result = nnosc(
        "train",
        "--out",
        out,
        "--resume",
        "--quiet",
        "--set",
        "warmup.passes=2",
        "--set",
        "controller.Kv=5000",
        "--set",
        "run.divergence_bound_m=0.02",
        check=False,
    )
    assert result.returncode == 1
    assert "diverged" in result.stderr and "last good checkpoint" in result.stderr and "Traceback" not in result.stderr
    assert (out / "last.pt").read_bytes() == good and not (out / "pass_02.pt").exists()
    passes = json.loads((out / "metrics.json").read_text())["passes"]
    assert [p["status"] for p in passes] == ["ok", "diverged"]


def test_eval_overrides_reach_the_controller(trained):
    """--set on eval changes the rebuilt controller's gains, not only the run around it."""
    out, _ = trained
    controller, _, cfg = load_controller(out / "last.pt", overrides=["controller.lambda_1=25"], compile=False)
    assert cfg.controller.lambda_1 == 25.0 and float(controller.lambda_1.max()) == 25.0
    assert torch.equal(
        controller.networks.nets["M"].W, load_checkpoint(out / "last.pt")["state_dict"]["networks.nets.M.W"]
    )


@pytest.mark.slow
def test_readme_library_example_runs(trained):
    """The README's library example, verbatim but for the checkpoint path, a shorter loop and compile=False."""
    readme = (REPO / "README.md").read_text()
    section = readme.split("## From Python", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    out, _ = trained
    assert '"runs/nn_observer/last.pt"' in code and "range(5000)" in code
    code = code.replace('"runs/nn_observer/last.pt"', repr(str(out / "last.pt"))).replace("range(5000)", "range(200)")
    code = code.replace("tn.load_controller(", "tn.load_controller(compile=False, path=")
    assert "compile=False, path=" in code
    scope = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["q"].shape == (1, 6) and torch.isfinite(scope["tau"]).all()


# --- real processes -------------------------------------------------------------------------------------
@pytest.mark.slow
def test_python_m_torch_nnosc_help_and_the_console_script():
    proc = _subprocess("--help")
    assert proc.returncode == 0 and "usage: nnosc" in proc.stdout
    assert {"train", "eval", "compare"} <= set(re.findall(r"\w+", proc.stdout))
    assert (
        "exit status: 0 ok, 1 a run diverged or saturated (replay: torques differ), 2 bad input, "
        "3 internal error (a bug), "
        "4 a safety rule tripped (run), 5 the robot was lost or refused (run), 130 interrupted"
        in " ".join(proc.stdout.split())
    )  # argparse wraps the epilog
    script = Path(sys.executable).with_name("nnosc")
    if script.is_file():
        proc = subprocess.run([str(script), "compare", "--help"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and "--payload-at" in proc.stdout


@pytest.mark.slow
def test_default_output_folder_is_runs_name(tmp_path):
    proc = _subprocess("train", *FAST, "--set", "warmup.passes=1", "--set", "logging.tensorboard=false", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "runs" / "nn_observer" / "last.pt").is_file()


def _start_training(out: Path, passes: int):
    # a background shell starts children with SIGINT ignored; restore it so Python handles Ctrl-C
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "torch_nnosc",
            "train",
            "--out",
            str(out),
            *FAST,
            "--set",
            "logging.tensorboard=false",
            "--set",
            f"warmup.passes={passes}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for(path: Path, proc, timeout=120.0):
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"{path} never appeared: {proc.communicate()}")
        time.sleep(0.02)


@pytest.mark.slow
def test_sigkill_during_training_leaves_a_loadable_checkpoint_and_a_resumable_folder(tmp_path):
    out = tmp_path / "k"
    proc = _start_training(out, passes=200)
    _wait_for(out / "pass_02.pt", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    ckpt = load_checkpoint(out / "last.pt")  # pass 1 or 2: the kill may fall between pass_02.pt and last.pt
    assert ckpt["pass_index"] >= 0
    leftovers = [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    assert all(name.startswith(".") for name in leftovers)  # at most a hidden temporary, never a partial .pt
    done = ckpt["pass_index"] + 1
    result = nnosc("train", "--out", out, "--resume", "--quiet", "--set", f"warmup.passes={done + 1}")
    assert f"pass {done + 1}:" in result.stderr
    assert load_checkpoint(out / "last.pt")["pass_index"] == done


@pytest.mark.slow
def test_ctrl_c_exits_130_with_the_last_good_checkpoint(tmp_path):
    out = tmp_path / "c"
    proc = _start_training(out, passes=200)
    _wait_for(out / "pass_01.pt", proc)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "last good checkpoint" in stderr and "interrupted" in stderr and "Traceback" not in stderr
    assert load_checkpoint(out / "last.pt")["pass_index"] >= 0
