"""Files that are never half-written, and output paths checked before any work.

:func:`atomic_write` writes to a temporary file in the target's folder, flushes and fsyncs it,
renames it over the target and fsyncs the folder, so a crash, a kill or a full disk leaves either
the old file or the new one, never a mix, and no temporary file behind. OS errors become
:class:`~torch_nnosc.errors.OutputError` naming the path.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from torch_nnosc.errors import OutputError

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "ensure_dir", "ensure_file_target", "cache_dir"]


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Write ``path`` atomically: ``write(fh)`` fills a temporary binary file that replaces it."""
    path = Path(path)
    ensure_file_target(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        os.chmod(tmp, 0o666 & ~current_umask())  # as open() would create it: mkstemp's is 0600 whatever the umask
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
    fsync_dir(path.parent)
    return path


def current_umask() -> int:
    """The process's umask (permission bits new files lose)."""
    try:  # Linux: read it without changing it (another thread may be creating a file)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)  # elsewhere the only way to read it: set and restore at once
    os.umask(mask)
    return mask


def fsync_dir(folder: Path) -> None:
    try:  # make the rename itself durable (not supported everywhere: best effort)
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def atomic_write_json(path: str | os.PathLike, data: Any) -> Path:
    """Serialise first (a value JSON cannot hold fails before any file is touched), then write."""
    text = json.dumps(data, indent=2, default=_json_default, allow_nan=True) + "\n"
    return atomic_write_text(path, text)


def _json_default(value: Any) -> float | str:  # json's default= hook: whatever json cannot encode
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def ensure_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create ``path`` (and its parents) and check that files can be created in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".nnosc-probe.", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"cannot write to {what} {path}: {exc.strerror or exc}") from None
    return path


def ensure_file_target(path: str | os.PathLike, what: str = "output file") -> Path:
    """Check that ``path`` can be written as a file: not a folder, its folder creatable and writable."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder")
    ensure_dir(path.parent if str(path.parent) else Path("."), f"folder of {what} {path}")
    return path


def cache_dir() -> Path:
    """Where compiled kernels and helpers are kept: ``$TORCH_NNOSC_CACHE`` or ``~/.cache/torch_nnosc``."""
    root = os.environ.get("TORCH_NNOSC_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "torch_nnosc"
    )
    return Path(root)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def refuse_replacing_inputs(
    inputs: Mapping[str, str | os.PathLike | None], writes: Mapping[str, str | os.PathLike]
) -> None:
    """Before any work: refuse (:class:`OutputError`) a file the command would write that is one of
    its inputs (the same file by path, link or hard link), or that holds another run's results (a
    ``.pt`` checkpoint, the ``metrics.json`` beside a ``last.pt``).

    Args:
        inputs: ``{what: path}`` of the files the command reads (``None``: not given).
        writes: ``{what: path}`` of every file it would write.
    """
    given = {what: Path(path) for what, path in inputs.items() if path is not None and Path(path).is_file()}
    for out_what, out_path in writes.items():
        out = Path(out_path)
        for in_what, path in given.items():
            if _same(out, path):
                raise OutputError(f"{out_what} {out} is the {in_what}: it would be overwritten; choose another path")
        train_metrics = out.name == "metrics.json" and (out.parent / "last.pt").exists()
        if out.is_file() and (out.suffix == ".pt" or train_metrics):
            raise OutputError(f"{out_what} {out} holds another run's results (a checkpoint or train's metrics.json)")
