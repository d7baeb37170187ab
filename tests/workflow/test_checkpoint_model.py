"""A checkpoint carries its arm: the model file's content hash (and its text), not only the path it
was given, so the weights never run on another arm that happens to sit at the same relative path."""

import re

import pytest

from torch_nnosc.errors import CheckpointError, ConfigError
from torch_nnosc.model.robot import robot_path
from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import check_robot_argument, load_checkpoint, load_controller, save_checkpoint
from torch_nnosc.workflow.config import load_config

ARM = robot_path("ur5e").read_text()


def _write_arm(folder, text=ARM):
    (folder / "models").mkdir(parents=True, exist_ok=True)
    (folder / "models" / "arm.xml").write_text(text)


def _heavier(text: str) -> str:
    """The same arm with its first body 1 kg heavier."""
    m = re.search(r'mass="([0-9.eE+-]+)"', text)
    assert m is not None
    return text[: m.start(1)] + f"{float(m.group(1)) + 1.0:g}" + text[m.end(1) :]


@pytest.fixture
def saved(tmp_path, monkeypatch):
    """A checkpoint of an arm given as the relative path models/arm.xml, made in folder a/."""
    a = tmp_path / "a"
    _write_arm(a)
    monkeypatch.chdir(a)
    cfg = load_config("nn_observer", ["controller.compile=false"], robot="models/arm.xml")
    controller = build_controller(cfg)
    path = save_checkpoint(tmp_path / "ckpt" / "last.pt", controller, cfg, 0, 1)
    return path, controller


def test_a_different_file_at_the_same_relative_path_is_refused(saved, tmp_path, monkeypatch):
    path, _ = saved
    b = tmp_path / "b"
    _write_arm(b, _heavier(ARM))
    monkeypatch.chdir(b)
    with pytest.raises(
        CheckpointError, match=r"model file 'models/arm.xml' \(sha256 \w{12}\), but models/arm.xml is another"
    ):
        load_controller(path)


def test_the_same_content_loads_and_a_missing_file_runs_on_the_saved_copy(saved, tmp_path, monkeypatch):
    path, original = saved
    c = tmp_path / "c"
    c.mkdir()
    monkeypatch.chdir(c)  # no models/arm.xml here: the checkpoint's own copy is used
    loaded = load_controller(path)
    masses = [lk.mass for lk in loaded.controller.robot.links]
    assert masses == [lk.mass for lk in original.robot.links]
    assert "models" in loaded.config.robot.model and loaded.config.robot.model.endswith(".xml")
    _write_arm(c)  # the same content at the same path: loads from it
    assert load_controller(path).config.robot.model == "models/arm.xml"


def test_robot_argument_matches_by_content_not_by_name(saved, tmp_path):
    path, _ = saved
    ckpt = load_checkpoint(path)
    same = tmp_path / "elsewhere.xml"
    same.write_text(ARM)
    check_robot_argument(ckpt, str(same), str(path))  # another path, the same arm: accepted
    with pytest.raises(ConfigError, match="holds a controller for the model file 'models/arm.xml'.*not ur5e"):
        check_robot_argument(ckpt, "ur5e", str(path))  # the embedded arm of the same name is another arm
    other = tmp_path / "other.xml"
    other.write_text(_heavier(ARM))
    with pytest.raises(ConfigError, match="not .*other.xml"):
        check_robot_argument(ckpt, str(other), str(path))


def test_a_checkpoint_carries_its_arms_sidecar(tmp_path):
    """What the file lacked (the sidecar) is part of the arm: a changed sidecar is refused, and a
    checkpoint whose files are gone runs on its copies of both."""
    import shutil

    from arm_files import BENT_HOME, six_joint_urdf, write_sidecar

    from torch_nnosc.errors import CheckpointError
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.checkpoint import load_controller, save_checkpoint
    from torch_nnosc.workflow.config import load_config

    arm = six_joint_urdf(tmp_path / "arm" / "arm.urdf") if (tmp_path / "arm").mkdir() is None else None
    side = write_sidecar(arm, f"home: {BENT_HOME}\ntorque_limit: [70, 70, 70, 15, 15, 15]\n")
    cfg = load_config("nn_observer", ["controller.compile=false"], robot=str(arm))
    path = save_checkpoint(tmp_path / "c.pt", build_controller(cfg), cfg, 0, 1)
    side.write_text(f"home: {BENT_HOME}\ntorque_limit: [90, 90, 90, 15, 15, 15]\n")
    with pytest.raises(CheckpointError, match="its sidecar arm.nnosc.yaml differs"):
        load_controller(path)
    shutil.rmtree(tmp_path / "arm")
    loaded = load_controller(path)
    assert loaded.controller.robot.torque_limit.tolist() == [70, 70, 70, 15, 15, 15]
    assert loaded.controller.robot.keyframe("home").tolist() == BENT_HOME
