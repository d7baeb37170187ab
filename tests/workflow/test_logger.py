"""TensorBoardLogger: the events TensorBoard reads back, against SummaryWriter.add_scalar's own."""

import time
from pathlib import Path

import pytest

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader  # noqa: E402
from torch.utils.tensorboard import SummaryWriter  # noqa: E402

from torch_nnosc.workflow.logger import TensorBoardLogger  # noqa: E402

VALUES = [{"error/pos_mm": 1.25 + k, "weights/W_g": 0.5 * k, "weights/V_g": -3.0e-4 * k} for k in range(5)]


def _scalars(log_dir) -> dict:
    """``{tag: [(step, value, wall_time), ...]}`` as TensorBoard reads them."""
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    return {tag: [(e.step, e.value, e.wall_time) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _events(log_dir) -> list[tuple[int, list[str]]]:
    """``[(step, [tag, ...]), ...]``: the summary events on disk in ``log_dir``, in file order, each
    with the tags it holds (what one write of the logger became)."""
    out = []
    for path in sorted(Path(log_dir).glob("events.out.tfevents.*")):
        for event in LegacyEventFileLoader(str(path)).Load():
            if event.HasField("summary"):
                out.append((event.step, [v.tag for v in event.summary.value]))
    return out


def test_the_same_scalars_as_add_scalar(tmp_path):
    ref = SummaryWriter(str(tmp_path / "ref"))
    for k, values in enumerate(VALUES):
        for tag, value in values.items():
            ref.add_scalar(tag, value, global_step=10 * k)
    ref.close()
    logger = TensorBoardLogger(tmp_path / "ours")
    for k, values in enumerate(VALUES):
        logger.scalars(values, 10 * k)
    logger.close()
    ours, theirs = _scalars(tmp_path / "ours"), _scalars(tmp_path / "ref")
    assert set(ours) == set(theirs) == set(VALUES[0])
    for tag in theirs:  # steps and (float32) values equal; wall times differ
        assert [e[:2] for e in ours[tag]] == [e[:2] for e in theirs[tag]]


def test_kept_until_flush_with_the_wall_time_of_the_call(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    before = time.time()
    logger.scalars({"error/pos_mm": 2.0}, 7)
    assert _events(tmp_path) == []  # not written from inside the loop
    time.sleep(0.3)
    logger.flush()
    assert _events(tmp_path) == [(7, ["error/pos_mm"])]  # on disk at flush, before close
    ((step, value, wall),) = _scalars(tmp_path)["error/pos_mm"]
    assert (step, value) == (7, 2.0)
    assert before <= wall < before + 0.25  # when it was logged, not when it was written
    logger.close()


def test_written_once_write_every_s_has_passed(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=0.0)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    assert _events(tmp_path) == [(0, ["error/pos_mm"])]  # on disk without flush or close
    assert [e[:2] for e in _scalars(tmp_path)["error/pos_mm"]] == [(0, 1.0)]
    logger.close()


def test_hparams_come_after_the_scalars_logged_before_them(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    logger.hparams({"lr": 0.1, "nested": {"a": [1, 2]}}, {"max_pos_mm": 1.0})
    written = _events(tmp_path)  # before close: the pending scalars went out first
    assert written[0] == (0, ["error/pos_mm"]), written
    assert any(tag.startswith("_hparams_/") for _, tags in written[1:] for tag in tags), written
    assert (0, ["hparam/max_pos_mm"]) in written[1:], written
    logger.close()
    tags = set()
    for path in tmp_path.glob("**/events.out.tfevents.*"):
        tags |= set(_scalars(path))
    assert {"error/pos_mm", "hparam/max_pos_mm"} <= tags


def test_late_scalars_of_a_pending_step_join_its_event(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    logger.scalars({"error/pos_mm": 1.0, "weights/W_g": 2.0}, 0)
    logger.scalars({"error/pos_mm": 1.5}, 10)
    logger.late_scalars({"error/ori_deg": 0.5}, 0)  # after the loop, at a step it logged
    logger.late_scalars({"error/ori_deg": 0.25}, 10)
    logger.late_scalars({"error/ori_deg": 0.75}, 20)  # a step of its own
    logger.close()
    assert _events(tmp_path) == [
        (0, ["error/pos_mm", "weights/W_g", "error/ori_deg"]),
        (10, ["error/pos_mm", "error/ori_deg"]),
        (20, ["error/ori_deg"]),
    ]
    got = _scalars(tmp_path)
    assert [e[:2] for e in got["error/ori_deg"]] == [(0, 0.5), (10, 0.25), (20, 0.75)]
    assert [e[:2] for e in got["error/pos_mm"]] == [(0, 1.0), (10, 1.5)]


def test_late_scalars_never_reorder_a_tags_records(tmp_path):
    """A tag with a record at or after the step's event gets an event of its own: its records
    stay in the order add_scalar would have written them (TensorBoard's reservoir depends on it)."""
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    logger.scalars({"a": 1.0}, 0)
    logger.scalars({"b": 1.0}, 10)
    logger.late_scalars({"b": 2.0}, 0)  # b already has a record after step 0's event
    logger.late_scalars({"a": 3.0}, 0)  # a's last record is before step 0's newest event: joins it
    logger.late_scalars({"b": 4.0}, 0)  # b has a record in that event itself: one of its own
    logger.close()
    assert _events(tmp_path) == [
        (0, ["a"]),
        (10, ["b"]),
        (0, ["b", "a"]),
        (0, ["b"]),
    ]
    got = _scalars(tmp_path)
    assert [e[:2] for e in got["a"]] == [(0, 1.0), (0, 3.0)]


def test_plain_scalars_at_a_pending_step_keep_an_event_of_their_own(tmp_path):
    """Only late_scalars join: the per-pass scalars logged at pass index 0 stay apart from the
    control step 0's event, with their own wall time."""
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    logger.scalars({"pass/max_pos_mm": 2.0}, 0)
    logger.close()
    assert _events(tmp_path) == [(0, ["error/pos_mm"]), (0, ["pass/max_pos_mm"])]


def test_close_and_flush_may_be_repeated(tmp_path):
    logger = TensorBoardLogger(tmp_path)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    logger.flush()
    logger.close()
    logger.close()
    logger.flush()
    assert [e[:2] for e in _scalars(tmp_path)["error/pos_mm"]] == [(0, 1.0)]


def test_a_tag_logged_twice_at_one_step_gives_two_events_as_add_scalar(tmp_path):
    ref = SummaryWriter(str(tmp_path / "ref"))
    ref.add_scalar("error/pos_mm", 1.0, global_step=3)
    ref.add_scalar("error/pos_mm", 2.0, global_step=3)
    ref.close()
    logger = TensorBoardLogger(tmp_path / "ours")
    logger.scalars({"error/pos_mm": 1.0}, 3)
    logger.scalars({"error/pos_mm": 2.0}, 3)
    logger.close()
    assert _events(tmp_path / "ours") == [(3, ["error/pos_mm"]), (3, ["error/pos_mm"])]
    ours, theirs = _scalars(tmp_path / "ours"), _scalars(tmp_path / "ref")
    assert [e[:2] for e in ours["error/pos_mm"]] == [e[:2] for e in theirs["error/pos_mm"]]
