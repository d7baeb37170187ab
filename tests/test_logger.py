"""TensorBoardLogger: the events TensorBoard reads back, against SummaryWriter.add_scalar's own."""

import time

import pytest

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from torch.utils.tensorboard import SummaryWriter  # noqa: E402

from torch_nnosc.logger import TensorBoardLogger  # noqa: E402

VALUES = [{"error/pos_mm": 1.25 + k, "weights/W_g": 0.5 * k, "weights/V_g": -3.0e-4 * k} for k in range(5)]


def _scalars(log_dir) -> dict:
    """``{tag: [(step, value, wall_time), ...]}`` as TensorBoard reads them."""
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    return {tag: [(e.step, e.value, e.wall_time) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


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
    assert len(logger._pending) == 1  # not handed to the writer inside the loop
    time.sleep(0.3)
    logger.flush()
    assert logger._pending == []
    ((step, value, wall),) = _scalars(tmp_path)["error/pos_mm"]
    assert (step, value) == (7, 2.0)
    assert before <= wall < before + 0.25  # when it was logged, not when it was written
    logger.close()


def test_written_once_write_every_s_has_passed(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=0.0)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    assert logger._pending == []
    logger.close()


def test_hparams_come_after_the_scalars_logged_before_them(tmp_path):
    logger = TensorBoardLogger(tmp_path, write_every_s=3600.0)
    logger.scalars({"error/pos_mm": 1.0}, 0)
    logger.hparams({"lr": 0.1, "nested": {"a": [1, 2]}}, {"max_pos_mm": 1.0})
    assert logger._pending == []
    logger.close()
    tags = set()
    for path in tmp_path.glob("**/events.out.tfevents.*"):
        tags |= set(_scalars(path))
    assert {"error/pos_mm", "hparam/max_pos_mm"} <= tags
