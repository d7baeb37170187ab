"""Files that are never half-written, and output paths checked before any work.

:func:`atomic_write` writes to a temporary file in the target's folder, flushes and fsyncs it,
renames it over the target and fsyncs the folder, so a crash, a kill or a full disk leaves either
the old file or the new one, never a mix. A temporary file is removed on every path Python sees;
one a SIGKILL left behind carries its writer's host and pid in its name
(``.NAME.HOST-PID.XXXX.tmp``) and is swept by the next :func:`ensure_dir` of its folder once
that process is gone. OS errors become
:class:`~torch_nnosc.errors.OutputError` naming the path.

:func:`claim_outputs` is the one check every command makes of what it will write, before any work:
never one of its inputs, never into another command's run folder, never over a checkpoint, and
no file of an earlier run replaced unless the user passed ``--overwrite``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import tempfile
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import IO, Any

from torch_nnosc.errors import OutputError

__all__ = [
    "atomic_write",
    "atomic_write_text",
    "atomic_write_json",
    "ensure_dir",
    "ensure_file_target",
    "cache_dir",
    "claim_outputs",
    "run_folder_kind",
    "sweep_temporaries",
]

_TMP = re.compile(r"^\..+\.([0-9a-f]{8})-(\d+)\.[^.]+\.tmp$")  # .NAME.HOST-PID.XXXX.tmp, as atomic_write names them


def _host() -> str:
    """This machine, short: a folder shared over the network is swept only of this machine's files."""
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Write ``path`` atomically: ``write(fh)`` fills a temporary binary file that replaces it."""
    path = Path(path)
    ensure_file_target(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{_host()}-{os.getpid()}.", suffix=".tmp", dir=path.parent)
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
    sweep_temporaries(path)
    return path


def sweep_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of :func:`atomic_write` in ``folder`` whose writer is dead (a
    SIGKILL or a power cut left them); a live process's are kept. Returns the removed paths."""
    removed: list[Path] = []
    host = _host()
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _TMP.match(name)
        if match is None or match.group(1) != host or _alive(int(match.group(2))):
            continue
        path = Path(folder) / name
        try:
            path.unlink()
            removed.append(path)
        except OSError:  # another sweeper was first, or the folder is read-only: nothing to do
            pass
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # another user's process, or unknowable: keep its file
    return True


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


# a folder another command made, by the files only that command writes (train's metrics.json is
# told apart from eval's by the last.pt beside it), and the files of its results there
_RUN_FOLDERS = (
    ("nnosc train", ("last.pt",), re.compile(r"^(last\.pt|metrics\.json|pass_\d+\.pt)$")),
    ("nnosc tune", ("study.db", "trials.csv"), re.compile(r"^(study\.db|best\.yaml|best\.json|trials\.csv)$")),
    ("nnosc run", ("recording.arrows",), re.compile(r"^(recording\.arrows|metrics\.json|online_\w+\.png)$")),
)


def run_folder_kind(folder: str | os.PathLike) -> str | None:
    """The command whose outputs ``folder`` holds (``"nnosc train"``, ``"nnosc tune"``, ``"nnosc run"``),
    or ``None`` for any other folder."""
    folder = Path(folder)
    for command, markers, _ in _RUN_FOLDERS:
        if any((folder / m).is_file() for m in markers):
            return command
    return None


def _result_of(path: Path) -> str | None:
    """The command whose results ``path`` is one of, in that command's run folder (else ``None``)."""
    kind = run_folder_kind(path.parent)
    for command, _, results in _RUN_FOLDERS:
        if command == kind and results.match(path.name):
            return command
    return None


def claim_outputs(
    command: str,
    inputs: Mapping[str, str | os.PathLike | None],
    writes: Mapping[str, str | os.PathLike],
    *,
    overwrite: bool = False,
    own: Collection[str | os.PathLike] = (),
    checkpoints: Collection[str] = (),
) -> None:
    """The one check of a command's outputs, before any work (:class:`OutputError`, exit 2).

    Refused always: a file that is one of ``inputs`` (by path, symbolic or hard link) or would land
    inside an input folder; one of another command's results in its run folder
    (:func:`run_folder_kind`: train's checkpoints and metrics, tune's study, a run's recording); a
    checkpoint (``.pt``) replaced by anything but a checkpoint; a recording (``.arrows``).
    Refused unless ``overwrite``: any other file that exists already, except those in ``own`` (the
    command's own earlier outputs that it continues, such as a resumed run's).

    Args:
        command: ``"nnosc eval"``, ...: whose outputs these are.
        inputs: ``{what: path}`` of the files and folders the command reads (``None``: not given).
        writes: ``{what: path}`` of every file it would write.
        overwrite: the user asked for earlier outputs to be replaced (``--overwrite``).
        own: files the command may replace without ``overwrite``.
        checkpoints: the keys of ``writes`` that are checkpoints.
    """
    _refuse_inputs(inputs, writes)
    kept = {_key(Path(p)) for p in own}
    existing = [(what, Path(p)) for what, p in writes.items() if Path(p).is_file() and _key(Path(p)) not in kept]
    for what, path in existing:
        kind = _result_of(path)
        if kind is not None and kind != command:
            raise OutputError(f"{what} {path} would replace a result in a folder of {kind}: choose another output path")
        if path.suffix == ".pt" and what not in checkpoints:
            raise OutputError(f"{what} {path} is a checkpoint: {command} would replace it; choose another path")
        if path.suffix == ".arrows":
            raise OutputError(f"{what} {path} is a recording: a recording is never replaced; choose another path")
    if existing and not overwrite:
        what, path = existing[0]
        more = f" (and {len(existing) - 1} more of its outputs)" if len(existing) > 1 else ""
        raise OutputError(
            f"{what} {path} exists{more}: {command} replaces no earlier output unless you pass --overwrite; "
            "or choose another path"
        )


def _key(path: Path) -> str:
    try:
        return str(path.resolve())
    except OSError:
        return str(path.absolute())


def _refuse_inputs(inputs: Mapping[str, str | os.PathLike | None], writes: Mapping[str, str | os.PathLike]) -> None:
    """An output that is one of the inputs (the same file by path, link or hard link) or inside an
    input folder: :class:`OutputError`."""
    given = {what: Path(path) for what, path in inputs.items() if path is not None and Path(path).is_file()}
    folders = {what: Path(path) for what, path in inputs.items() if path is not None and Path(path).is_dir()}
    for out_what, out_path in writes.items():
        out = Path(out_path)
        for in_what, path in given.items():
            if _same(out, path):
                raise OutputError(f"{out_what} {out} is the {in_what}: it would be overwritten; choose another path")
        for in_what, folder in folders.items():
            if _key(out).startswith(_key(folder) + os.sep):
                raise OutputError(f"{out_what} {out} is inside the {in_what} {folder}; choose another path")
