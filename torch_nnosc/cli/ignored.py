"""What a command does not read: a ``--set`` of a config key it ignores is said in one warning line
(it is applied to the config, and has no effect on this command)."""

from __future__ import annotations

import logging

__all__ = ["say_ignored_sets"]

log = logging.getLogger("torch_nnosc.cli")

# the config keys a command does not read (a section, or one key): a --set of one is said in one line
_NOT_READ: dict[str, tuple[str, ...]] = {
    "train": ("identify", "online", "safety"),
    "eval": ("warmup.passes", "run.batch_size", "identify", "online", "safety"),
    "identify": ("warmup", "trajectory.shape", "run.batch_size", "online", "safety"),
    "compare": ("identify", "online", "safety"),
    "tune": ("identify", "online", "safety"),
    "run": ("warmup", "run.batch_size", "identify", "logging.stride", "logging.model_stride", "logging.progress"),
}


# commands whose outputs keep the whole config (a checkpoint, best.yaml): what they do not use is still saved
_SAVES_CONFIG = ("train", "tune", "identify")


def say_ignored_sets(args) -> None:
    """One warning line per ``--set`` that the command does not read (it is applied, and has no effect);
    said once the inputs are checked, so that a refused command prints its error line alone."""
    unread = _NOT_READ.get(args.command, ())
    for item in getattr(args, "set", None) or []:
        key = item.split("=", 1)[0].strip()
        section = next((k for k in unread if key == k or key.startswith(k + ".")), None)
        if section is None:
            continue
        if args.command in _SAVES_CONFIG:
            log.warning(
                "--set %s: nnosc %s does not use %s; it is saved with the config, for the commands that do",
                item,
                args.command,
                section,
            )
        else:
            log.warning("--set %s: nnosc %s does not read %s; it has no effect", item, args.command, section)
