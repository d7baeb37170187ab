"""A small logging interface for runs, with a TensorBoard implementation and a null one.

The closed-loop runner only calls :meth:`RunLogger.scalars` and :meth:`RunLogger.hparams`, so tests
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


class RunLogger:
    """Interface: override what your backend supports; every method is a no-op here."""

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        pass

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
    in one process at B = 1, 0.19-0.22 s per simulated second without logging, 0.25-0.29 with one
    ``add_scalar`` per tag, 0.22-0.25 with one event per step, 0.20-0.21 buffered (TensorBoard's event
    writer thread computes a pure-Python CRC of every record while the loop runs).
    ``SummaryWriter`` itself flushes to disk every 120 s, so a crash loses no more than it did.
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None, write_every_s: float = 10.0):
        from tensorboard.compat.proto.summary_pb2 import Summary
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(self.log_dir), purge_step=purge_step)
        self.write_every_s = float(write_every_s)
        self._summary = Summary
        self._file_writer = self.writer._get_file_writer()  # the writer add_scalar itself uses
        self._pending: list[tuple[int, float, list[tuple[str, float]]]] = []  # (step, wall time, tags)
        self._written_at = time.monotonic()

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        self._pending.append((int(step), time.time(), [(tag, float(v)) for tag, v in values.items()]))
        if time.monotonic() - self._written_at >= self.write_every_s:
            self._write_pending()

    def _write_pending(self) -> None:
        Summary = self._summary
        for step, wall, values in self._pending:
            summary = Summary(value=[Summary.Value(tag=tag, simple_value=v) for tag, v in values])
            self._file_writer.add_summary(summary, global_step=step, walltime=wall)
        self._pending.clear()
        self._written_at = time.monotonic()

    def hparams(self, params: Mapping[str, object], metrics: Mapping[str, float]) -> None:
        self._write_pending()
        self.writer.add_hparams(_flatten(params), {f"hparam/{k}": float(v) for k, v in metrics.items()}, run_name=".")

    def flush(self) -> None:
        self._write_pending()
        self.writer.flush()

    def close(self) -> None:
        self._write_pending()
        self.writer.close()
