"""MuJoCo's warnings into Python's ``logging``, not into ``MUJOCO_LOG.TXT`` in the current folder.

Left alone, MuJoCo appends every warning (a diverging simulation's "Nan, Inf or huge value in
QACC", a model file's "XML contains a 'NaN'") to ``MUJOCO_LOG.TXT`` wherever the process happens
to run, and prints it. Installed when a model is first read (:func:`~torch_nnosc.model.robot.model_spec`). The
plant already turns those warnings into a diverged run with a message, so here they only go to
the ``torch_nnosc.mujoco`` logger at DEBUG (``nnosc -v`` shows them): what they say reaches the
user as the run's or the model's own error, in one line.

A warning callback the user installed is left in place (theirs wins); MuJoCo's
:class:`mujoco.MjLogConfig` (MuJoCo 4) stops its own console copy while ours is installed.
"""

from __future__ import annotations

import logging
import threading

import mujoco

__all__ = ["route_mujoco_warnings"]

log = logging.getLogger("torch_nnosc.mujoco")
_lock = threading.Lock()
_state = {"installed": False}


def _warning(message: str) -> None:
    log.debug("MuJoCo: %s", message.strip())


def route_mujoco_warnings() -> bool:
    """Install the callback once per process, unless another one is set; whether ours is in place."""
    with _lock:
        if _state["installed"]:
            return mujoco.get_mju_user_warning() is _warning
        _state["installed"] = True
        if mujoco.get_mju_user_warning() is not None:
            return False
        mujoco.set_mju_user_warning(_warning)
    config_type = getattr(mujoco, "MjLogConfig", None)  # MuJoCo 4: its own console copy of each warning
    if config_type is not None:
        config = config_type.get()
        config.logto_console = False
        config.set()
    return True
