"""A small logging interface for runs, with a TensorBoard implementation and a null one.

Runs call only :meth:`RunLogger.scalars`, :meth:`RunLogger.late_scalars` (whose default is
``scalars``), :meth:`RunLogger.flush`, :meth:`RunLogger.hparams` and :meth:`RunLogger.close`, so tests
and library users can run without TensorBoard (:class:`NullLogger`), and another backend is one
class away. Tags written during training and evaluation:

* ``error/pos_mm``, ``error/ori_deg``: ‖e_pos‖ [mm] and ‖e_ori‖ [deg] (Figs. 5-6);
* ``weights/W_M`` … ``weights/V_tau``: Frobenius norms ‖Ŵ_p‖, ‖V̂_p‖ (Figs. 7-8);
* ``pass/...``: per-pass metrics (max and RMS errors) at the pass index.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

__all__ = ["RunLogger", "NullLogger", "TensorBoardLogger"]

_QUEUE = 1 << 16  # events the writer thread may hold: a pass's scalars are handed over without waiting


class RunLogger:
    """Interface: override what your backend supports; every method is a no-op here."""

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        pass

    def late_scalars(self, values: Mapping[str, float], step: int) -> None:
        """Scalars computed after the loop for a step it already logged (the orientation error);
        a backend may write them with that step's other scalars. By default :meth:`scalars`."""
        self.scalars(values, step)

    def hparams(self, params: Mapping[str, object], metrics: Mapping[str, float]) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class NullLogger(RunLogger):
    """Logs nothing."""


def _flatten(params: Mapping, prefix: str = "") -> dict:
    out = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, name + "."))
        elif isinstance(value, (list, tuple)):
            out[name] = str(list(value))
        elif value is None:
            out[name] = "none"
        else:
            out[name] = value
    return out


class TensorBoardLogger(RunLogger):
    """Writes TensorBoard event files into ``log_dir`` (view with ``tensorboard --logdir runs``).

    ``purge_step``: on resume, the step the run restarts from; TensorBoard drops the events at
    and after it that an interrupted pass had written, so no curve shows a pass twice.

    ``write_every_s``: scalars are kept in memory and written as one event per step (all its tags)
    at :meth:`flush` (the end of each pass), at :meth:`close`, and once this many wall seconds have
    passed since the last write. Writing them from inside the control loop slowed it down: measured
    with an earlier release in one process at B = 1, 0.19-0.22 s per simulated second without
    logging, 0.25-0.29 with one ``add_scalar`` per tag, 0.22-0.25 with one event per step,
    0.20-0.21 buffered.
    :meth:`late_scalars` (the orientation error, which the run computes after its loop for the
    steps the loop logged) join the pending event of their step, with its wall time: one event
    instead of two, unless a tag already has a record in or after that event (then an event of
    their own, so that every tag's records keep the order ``add_scalar`` gives them). The events
    are handed to the writer thread in one go and waited for.
    Each write is flushed to disk (``SummaryWriter`` alone would wait up to 120 s), so a crash
    loses at most the scalars of the last ``write_every_s``.
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None, write_every_s: float = 10.0):
        from tensorboard.compat.proto.event_pb2 import Event, SessionLog
        from tensorboard.compat.proto.summary_pb2 import Summary
        from torch.utils.tensorboard.writer import FileWriter

        self.log_dir = Path(log_dir)
        self.write_every_s = float(write_every_s)
        self._summary = Summary
        # the event-file writer that SummaryWriter writes through, used directly: one event per step
        self._file_writer = FileWriter(str(self.log_dir), max_queue=_QUEUE)
        if purge_step is not None:  # as SummaryWriter(purge_step=...): TensorBoard drops the later steps
            self._file_writer.add_event(Event(step=purge_step, file_version="brain.Event:2"))
            self._file_writer.add_event(Event(step=purge_step, session_log=SessionLog(status=SessionLog.START)))
        self._closed = False
        self._pending: list[tuple[int, float, list[tuple[str, float]]]] = []  # (step, wall time, tags)
        self._pending_at: dict[int, int] = {}  # step -> index in _pending of its (last) event
        self._tag_at: dict[str, int] = {}  # tag -> index in _pending of its last record
        self._written_at = time.monotonic()

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        self._add(values, step, join=False)

    def late_scalars(self, values: Mapping[str, float], step: int) -> None:
        self._add(values, step, join=True)

    def _add(self, values: Mapping[str, float], step: int, join: bool) -> None:
        step = int(step)
        new = [(tag, float(v)) for tag, v in values.items()]
        i = self._pending_at.get(step) if join else None
        # joined only where no tag has a record at or after that event: each tag's records keep their order
        if i is not None and all(self._tag_at.get(tag, -1) < i for tag, _ in new):
            self._pending[i][2].extend(new)
        else:
            i = len(self._pending)
            self._pending_at[step] = i
            self._pending.append((step, time.time(), new))
        for tag, _ in new:
            self._tag_at[tag] = max(self._tag_at.get(tag, -1), i)
        if time.monotonic() - self._written_at >= self.write_every_s:
            self._write_pending()

    def _write_pending(self) -> None:
        if not self._pending:  # nothing to hand over (and after close, no writer to wait for)
            return
        Summary = self._summary
        for step, wall, values in self._pending:
            summary = Summary(value=[Summary.Value(tag=tag, simple_value=v) for tag, v in values])
            self._file_writer.add_summary(summary, global_step=step, walltime=wall)
        self._pending.clear()
        self._pending_at.clear()
        self._tag_at.clear()
        self._file_writer.flush()  # wait for the writer thread here, not inside the next loop
        self._written_at = time.monotonic()

    def hparams(self, params: Mapping[str, object], metrics: Mapping[str, float]) -> None:
        from torch.utils.tensorboard.summary import hparams, scalar

        self._write_pending()
        tagged = {f"hparam/{k}": float(v) for k, v in metrics.items()}
        for summary in hparams(_flatten(params), tagged):  # what SummaryWriter.add_hparams writes
            self._file_writer.add_summary(summary)
        for tag, value in tagged.items():
            self._file_writer.add_summary(scalar(tag, value))
        self._file_writer.flush()

    def flush(self) -> None:
        self._write_pending()
        if not self._closed:
            self._file_writer.flush()

    def close(self) -> None:
        self._write_pending()
        if not self._closed:
            self._file_writer.close()
            self._closed = True
