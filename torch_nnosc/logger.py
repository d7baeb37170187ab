"""A small logging interface for runs, with a TensorBoard implementation and a null one.

The closed-loop runner only calls :meth:`RunLogger.scalars` and :meth:`RunLogger.hparams`, so tests
and library users can run without TensorBoard (:class:`NullLogger`), and another backend is one
class away. Tags written during training and evaluation:

* ``error/pos_mm``, ``error/ori_deg``: ‖e_pos‖ [mm] and ‖e_ori‖ [deg] (Figs. 5-6);
* ``weights/W_M`` … ``weights/V_tau``: Frobenius norms ‖Ŵ_p‖, ‖V̂_p‖ (Figs. 7-8);
* ``pass/...``: per-pass metrics (max and RMS errors) at the pass index.
"""

from __future__ import annotations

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
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(self.log_dir), purge_step=purge_step)

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        for tag, value in values.items():
            self.writer.add_scalar(tag, float(value), global_step=int(step))

    def hparams(self, params: Mapping[str, object], metrics: Mapping[str, float]) -> None:
        self.writer.add_hparams(_flatten(params), {f"hparam/{k}": float(v) for k, v in metrics.items()}, run_name=".")

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
