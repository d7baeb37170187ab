"""The flight recorder: every control tick of an online run, in a file that survives a crash.

One row per tick (:data:`COLUMNS`: the reading, the target, both torques, the safety flags, the
phase and the loop's timings), kept in preallocated numpy buffers of ``rows_per_batch`` rows and
written as one record batch of an **Apache Arrow IPC stream** when the caller flushes::

    with FlightRecorder("run.arrows", n_joints=7, metadata={"robot": "panda", ...}) as rec:
        while running:
            ...                                   # read, control, safety, write the torque
            rec.append(tick, t, q, p_d, R_d, xd_dot, xd_ddot, tau_controller, tau_sent,
                       flags, adapt, phase, period, compute_controller, compute_safety,
                       compute_recorder)
            if rec.due:                           # in the tick's slack, after the torque is sent
                rec.flush()
    recording = read_recording("run.arrows")      # Recording: metadata, columns, complete, ...

Why an Arrow IPC stream: it is columnar; it stores a float64 as its 8 bytes (a bit-exact replay
needs the exact recorded inputs); pyarrow and polars read it directly, pandas and DuckDB through
pyarrow, none of them needing this package; it is append-only, so a writer killed at any moment
leaves every batch it flushed readable. MCAP needs a serialization per message: JSON (exact for
finite floats only with care on both ends, no NaN or Inf, a float-to-text conversion per value) or
protobuf/flatbuffers (a dependency, a schema compiler), and its messages are rows. What MCAP has
that this lacks: Foxglove and PlotJuggler open it directly (PlotJuggler reads Parquet too, not Arrow
streams); a converter from a finished recording would bridge that, off the hot path.

The file: the schema message first (written and handed to the OS when the recorder opens), its
metadata holding the caller's JSON mapping under :data:`METADATA_KEY` and the format under
:data:`FORMAT_KEY`; one record batch per flush; the end-of-stream marker at :meth:`close`. Columns
are non-null; vectors are ``fixed_size_list<float64>[k]``; each field's metadata has its ``unit``.

Crash safety: :meth:`FlightRecorder.flush` writes the batch to the OS in one system call (no
fsync: a batch survives the process being killed, not a power cut, until :meth:`close` fsyncs).
After a ``SIGKILL`` the file holds every flushed batch and possibly the torn start of one more;
:func:`read_recording` returns the whole batches with ``complete=False``.

The hot path (:meth:`FlightRecorder.append`) copies into row ``i`` of the buffers and allocates
nothing that lives on. The record batch over those buffers is built once, zero-copy, when the
recorder opens, with the header of a full batch's message: a flush packs the ``adapt`` bits and
hands the header and the buffers themselves to one ``writev`` (~104 kB for 250 rows at n = 7).
No background thread: a Python thread holding the GIL could delay the loop by the interpreter's
5 ms switch interval. ``scripts/bench_recorder.py`` measures both (figures: docs/recording.md).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, NamedTuple

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]

from torch_nnosc._io import fsync_dir
from torch_nnosc.errors import ConfigError, OutputError

__all__ = [
    "COLUMNS",
    "Column",
    "FORMAT",
    "FORMAT_KEY",
    "FlightRecorder",
    "METADATA_KEY",
    "Recording",
    "read_recording",
]

#: the schema-metadata key of the caller's metadata (UTF-8 JSON of a mapping)
METADATA_KEY = b"torch_nnosc"
#: the schema-metadata key naming the format and its version, and its value
FORMAT_KEY = b"torch_nnosc.format"
FORMAT = b"flight_recording/1"
log = logging.getLogger(__name__)
# the stream's end-of-stream marker: continuation token, then a zero metadata length
_END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"


class Column(NamedTuple):
    """One column of a recording: ``width`` 0 for a scalar per row, ``"n"`` for one value per
    joint, else the vector's length; ``dtype`` a numpy dtype name."""

    name: str
    width: int | Literal["n"]
    dtype: str
    unit: str
    doc: str

    def size(self, n_joints: int) -> int:
        """Values per row: 0 for a scalar column (stored as ``(N,)``), else ``k`` (``(N, k)``)."""
        return n_joints if self.width == "n" else self.width


#: the columns, in file order: :meth:`FlightRecorder.append` takes them in this order
COLUMNS: tuple[Column, ...] = (
    Column("tick", 0, "int64", "", "control tick, from 0"),
    Column("t", 0, "float64", "s", "robot time since the connection started"),
    Column("q", "n", "float64", "rad", "measured joint positions"),
    Column("p_d", 3, "float64", "m", "desired end-effector position"),
    Column("R_d", 9, "float64", "", "desired end-effector rotation, row-major 3x3"),
    Column("xd_dot", 6, "float64", "m/s, rad/s", "desired task velocity [linear; angular]"),
    Column("xd_ddot", 6, "float64", "m/s^2, rad/s^2", "desired task acceleration [linear; angular]"),
    Column("tau_controller", "n", "float64", "N m", "the controller's torque"),
    Column("tau_sent", "n", "float64", "N m", "the torque sent, after the safety layer"),
    Column("safety_flags", 0, "uint32", "", "bitmask of the safety rules that acted (hardware.safety)"),
    Column("adapt", 0, "bool", "", "whether the weights adapted on this tick"),
    Column("phase", 0, "uint8", "", "0 hold, 1 move, 2 track, 3 stop, 4 fallback (hardware.motion.Phase)"),
    Column("period", 0, "float64", "s", "the robot's time since its previous tick"),
    Column("compute_controller", 0, "float64", "s", "wall time of the controller call"),
    Column("compute_safety", 0, "float64", "s", "wall time of the safety layer"),
    Column("compute_recorder", 0, "float64", "s", "wall time of the recorder on the previous tick"),
)


def _arrow_type(column: Column, n_joints: int) -> pa.DataType:
    scalar = pa.from_numpy_dtype(np.dtype(column.dtype))
    k = column.size(n_joints)
    return pa.list_(scalar, k) if k else scalar


def _schema(n_joints: int, metadata: Mapping[bytes, bytes] | None = None) -> pa.Schema:
    fields = [
        pa.field(
            c.name,
            _arrow_type(c, n_joints),
            nullable=False,
            metadata={b"unit": c.unit.encode(), b"doc": c.doc.encode()},
        )
        for c in COLUMNS
    ]
    return pa.schema(fields, metadata=dict(metadata) if metadata else None)


class FlightRecorder:
    """Records one row per control tick into an Arrow IPC stream at ``path``.

    ``path``: a new file (an existing one, or a missing folder, is refused with
    :class:`~torch_nnosc.errors.OutputError`: a recording is never overwritten); ``n_joints``:
    the arm's joint count ``n`` (the width of ``q``, ``tau_controller``, ``tau_sent``);
    ``metadata``: a mapping of JSON values (str keys; str, int, finite float, bool, None, lists,
    mappings) describing the run, stored in the schema (a non-JSON one is refused with
    :class:`~torch_nnosc.errors.ConfigError` before the file is created); ``rows_per_batch``: the
    rows buffered between flushes (250 rows = 0.25 s at 1 kHz, ~104 kB at n = 7: what a kill
    can lose at most).

    Per tick call :meth:`append`, then, when :attr:`due`, :meth:`flush` at a moment of the loop's
    choosing; :meth:`close` (or leaving the ``with`` block) writes the rest and the end marker.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        n_joints: int,
        metadata: Mapping[str, Any],
        rows_per_batch: int = 250,
    ) -> None:
        path = Path(path)
        for name, value in (("n_joints", n_joints), ("rows_per_batch", rows_per_batch)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ConfigError(f"FlightRecorder {name} must be a positive integer, got {value!r}")
        self._path = path
        self._n_joints = n = int(n_joints)
        self._rows = rows = int(rows_per_batch)
        if not isinstance(metadata, Mapping):
            raise ConfigError(
                f"FlightRecorder metadata must be a mapping (a JSON object), got {type(metadata).__name__}"
            )
        self._metadata = _plain_json(metadata, "FlightRecorder metadata")
        text = json.dumps(self._metadata, allow_nan=False, separators=(",", ":"))
        schema = _schema(n, {METADATA_KEY: text.encode("utf-8"), FORMAT_KEY: FORMAT})

        # the buffers, allocated once: the record batch below views them, so they are never replaced
        self._buffers: dict[str, np.ndarray] = {}
        for c in COLUMNS:
            k = c.size(n)
            self._buffers[c.name] = np.zeros((rows, k) if k else rows, dtype=c.dtype)
        b = self._buffers
        self._tick, self._t, self._q, self._p_d = b["tick"], b["t"], b["q"], b["p_d"]
        self._R_d = b["R_d"].reshape(rows, 3, 3)  # a view: a (3, 3) rotation is copied in as it is
        self._xd_dot, self._xd_ddot = b["xd_dot"], b["xd_ddot"]
        self._tau_controller, self._tau_sent = b["tau_controller"], b["tau_sent"]
        self._safety_flags, self._adapt, self._phase = b["safety_flags"], b["adapt"], b["phase"]
        self._period, self._compute_controller = b["period"], b["compute_controller"]
        self._compute_safety, self._compute_recorder = b["compute_safety"], b["compute_recorder"]
        # Arrow packs booleans into bits: ``adapt`` is packed into this bitmap at each flush
        self._adapt_bits = np.zeros(-(-rows // 8), dtype=np.uint8)
        self._batch = pa.RecordBatch.from_arrays(
            [self._arrow_view(c) for c in COLUMNS], schema=schema
        )  # zero-copy over the buffers: a flush serialises whatever they hold then
        self._iov = self._full_batch_iov()
        if self._iov is None:
            log.warning("pyarrow %s lays out record batches otherwise: each flush serialises a copy", pa.__version__)
        self._iov_bytes = sum(len(piece) for piece in self._iov or ())

        if not path.parent.is_dir():
            raise OutputError(f"cannot create recording {path}: folder {path.parent} does not exist")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            raise OutputError(f"recording {path} exists; a recording is never overwritten: choose a new path") from None
        except OSError as exc:
            raise OutputError(f"cannot create recording {path}: {exc.strerror or exc}") from None
        self._file = open(fd, "wb", buffering=0)  # noqa: SIM115 (closed by close()); unbuffered: write(2) per call
        self._fd = fd
        self._n = 0  # rows buffered
        self._rows_written = 0
        self._batches_written = 0
        self._broken = False  # a failed write left the stream torn: nothing more is written
        self._closed = False
        try:  # the schema message now: even a run killed before its first flush leaves a readable file
            self._write(schema.serialize())
        except BaseException as exc:
            self._file.close()
            if isinstance(exc, OSError):
                raise OutputError(f"cannot write recording {path}: {exc}") from None
            raise

    def _arrow_view(self, column: Column) -> pa.Array:
        rows, k = self._rows, column.size(self._n_joints)
        if column.dtype == "bool":
            return pa.Array.from_buffers(pa.bool_(), rows, [None, pa.py_buffer(self._adapt_bits)])
        values = pa.py_buffer(self._buffers[column.name])  # no copy: the buffer protocol
        scalar = pa.from_numpy_dtype(np.dtype(column.dtype))
        if not k:
            return pa.Array.from_buffers(scalar, rows, [None, values])
        child = pa.Array.from_buffers(scalar, rows * k, [None, values])
        return pa.Array.from_buffers(pa.list_(scalar, k), rows, [None], children=[child])

    # -- the hot path -------------------------------------------------------------------------

    def append(
        self,
        tick: int,
        t: float,
        q: np.ndarray,
        p_d: np.ndarray,
        R_d: np.ndarray,
        xd_dot: np.ndarray,
        xd_ddot: np.ndarray,
        tau_controller: np.ndarray,
        tau_sent: np.ndarray,
        safety_flags: int,
        adapt: bool,
        phase: int,
        period: float,
        compute_controller: float,
        compute_safety: float,
        compute_recorder: float,
    ) -> None:
        """Record one tick: the arguments are :data:`COLUMNS` in order.

        ``tick`` from 0; ``t [s]``; ``q: (n,) [rad]``; ``p_d: (3,) [m]``; ``R_d: (3, 3)``;
        ``xd_dot, xd_ddot: (6,)`` [linear; angular]; ``tau_controller, tau_sent: (n,) [N m]``;
        ``safety_flags`` a uint32 bitmask; ``adapt``; ``phase`` (``hardware.motion.Phase``);
        ``period``, ``compute_controller``, ``compute_safety``, ``compute_recorder [s]`` (the last
        measured by the caller around the previous tick's append and flush). Arrays are float64
        numpy arrays, copied (the caller may reuse them); a torch tensor works but costs a
        conversion per column. Values are not checked (a recorder records what happened, NaN
        included); a wrong shape raises numpy's ``ValueError``. A full buffer that the caller did
        not :meth:`flush` is flushed here first, late rather than lost.
        """
        if self._closed:
            raise OutputError(f"recording {self._path} is closed")
        i = self._n
        if i == self._rows:
            self.flush()
            i = 0
        self._tick[i] = tick
        self._t[i] = t
        self._q[i] = q
        self._p_d[i] = p_d
        self._R_d[i] = R_d
        self._xd_dot[i] = xd_dot
        self._xd_ddot[i] = xd_ddot
        self._tau_controller[i] = tau_controller
        self._tau_sent[i] = tau_sent
        self._safety_flags[i] = safety_flags
        self._adapt[i] = adapt
        self._phase[i] = phase
        self._period[i] = period
        self._compute_controller[i] = compute_controller
        self._compute_safety[i] = compute_safety
        self._compute_recorder[i] = compute_recorder
        self._n = i + 1

    @property
    def due(self) -> bool:
        """True when the buffer is full: the next :meth:`append` would flush it itself."""
        return self._n == self._rows

    def flush(self) -> None:
        """Write the buffered rows as one record batch and hand it to the OS (no fsync); nothing
        when no row is buffered. 250 rows at n = 7: ~35 µs with warm caches, ~200 µs in a loop
        that sleeps between ticks (the development VM, docs/recording.md).

        A failed write raises :class:`~torch_nnosc.errors.OutputError`; the batch is lost, the
        batches before it stay readable and nothing more is written to the file.
        """
        m = self._n
        if m == 0 or self._closed:
            return
        if self._broken:
            raise OutputError(f"recording {self._path}: an earlier write failed; nothing more is written")
        self._adapt_bits[: -(-m // 8)] = np.packbits(self._adapt[:m], bitorder="little")
        try:
            if m == self._rows and self._iov is not None:
                self._writev(self._iov)  # the message header, then the buffers themselves: no copy here
            else:
                self._write(self._batch.slice(0, m).serialize())  # the IPC message, then one write(2)
        except BaseException as exc:  # a part of the batch may be in the file: the stream is torn
            self._broken = True
            if isinstance(exc, OSError):
                raise OutputError(
                    f"cannot write recording {self._path} ({exc}): {m} rows lost, the "
                    f"{self._rows_written} rows before them stay readable"
                ) from None
            raise
        self._n = 0
        self._rows_written += m
        self._batches_written += 1

    def _full_batch_iov(self) -> list[Any] | None:
        """The pieces of a full batch's IPC message for ``os.writev``: its header (the same for
        every full batch: lengths and offsets only) and a view of each buffer, with the padding
        Arrow puts after it. Checked against ``RecordBatch.serialize`` on random contents; None
        (serialise each batch instead) where a pyarrow version lays the message out otherwise."""
        rng = np.random.default_rng(0)
        for buffer in (*self._buffers.values(), self._adapt_bits):
            raw = buffer.reshape(-1).view(np.uint8)
            raw[:] = rng.integers(0, 256, raw.size, dtype=np.uint8)
        try:
            message = self._batch.serialize().to_pybytes()
            metadata_length = int.from_bytes(message[4:8], "little")
            iov: list[Any] = [message[: 8 + metadata_length]]
            for c in COLUMNS:
                buffer = self._adapt_bits if c.dtype == "bool" else self._buffers[c.name]
                iov.append(buffer.data.cast("B"))
                if len(iov[-1]) % 8:
                    iov.append(bytes(-len(iov[-1]) % 8))
            if message[:4] != b"\xff\xff\xff\xff" or b"".join(iov) != message:
                return None
            return iov
        finally:
            for buffer in (*self._buffers.values(), self._adapt_bits):
                buffer[...] = 0

    def _writev(self, iov: list[Any]) -> None:
        """One ``writev(2)`` of ``iov`` (a full batch: :attr:`_iov_bytes` bytes)."""
        done = os.writev(self._fd, iov)
        if done < self._iov_bytes:  # a short write (a file system near full): the rest, copied
            self._write(memoryview(b"".join(iov))[done:])

    def _write(self, data: pa.Buffer | bytes) -> None:
        """Write all of ``data`` (a pyarrow buffer or bytes) to the file."""
        view = memoryview(data)
        while view:  # one write(2), unless it comes back short (a file system near full): the rest
            done = self._file.write(view)
            if not done:
                raise OSError(f"write(2) wrote nothing of {len(view)} bytes")
            view = view[done:]

    # -- the rest -----------------------------------------------------------------------------

    def close(self) -> None:
        """Flush the buffered rows, write the end-of-stream marker, fsync the file and its folder
        and close it (idempotent). After a failed write it only closes the file."""
        if self._closed:
            return
        try:
            if not self._broken:
                self.flush()
                self._write(_END_OF_STREAM)
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise OutputError(f"cannot finish recording {self._path}: {exc}") from None
        finally:
            self._closed = True
            self._file.close()
        fsync_dir(self._path.parent)  # the new file's directory entry, durable too

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()  # on an error too: the rows up to it are what a post-mortem needs

    @property
    def path(self) -> Path:
        return self._path

    @property
    def n_joints(self) -> int:
        return self._n_joints

    @property
    def rows_per_batch(self) -> int:
        return self._rows

    @property
    def rows_buffered(self) -> int:
        """Rows appended since the last flush."""
        return self._n

    @property
    def rows_written(self) -> int:
        """Rows handed to the OS so far."""
        return self._rows_written

    @property
    def batches_written(self) -> int:
        return self._batches_written

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def metadata(self) -> dict[str, Any]:
        """The metadata as stored (a plain JSON copy of the mapping given)."""
        return self._metadata


@dataclass(frozen=True)
class Recording:
    """A recording read back by :func:`read_recording`.

    ``columns``: name -> numpy array, ``(N,)`` for a scalar column, ``(N, k)`` for a vector one
    (``R_d`` is ``(N, 9)``, row-major: ``reshape(-1, 3, 3)``), in :data:`COLUMNS` order; ``N`` =
    ``n_rows``. ``complete``: the end-of-stream marker was found (the recorder was closed);
    False after a crash, when the rows are those of the whole batches before the torn tail.
    ``truncated_bytes``: the bytes after the last whole batch that were not read (0 in a
    complete file; the torn start of a batch, or nothing, after a crash); ``tail_error``: why
    reading stopped there (None where nothing was left over).
    """

    path: Path
    metadata: dict[str, Any]
    columns: dict[str, np.ndarray]
    n_rows: int
    n_joints: int
    n_batches: int
    complete: bool
    truncated_bytes: int
    tail_error: str | None


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read the recording at ``path``: every whole batch, also of a file whose writer was killed.

    Raises :class:`~torch_nnosc.errors.ConfigError` naming the file when it is missing, is not an
    Arrow IPC stream, or is a stream that is not a flight recording (no :data:`METADATA_KEY`
    metadata, other columns).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"recording not found: {path}" + (" is a folder" if path.is_dir() else ""))
    try:
        source = pa.memory_map(str(path), "r")
    except OSError as exc:
        raise ConfigError(f"cannot read recording {path}: {exc}") from None
    with source:
        size = source.size()
        if size == 0:
            raise ConfigError(f"{path}: empty file, not a flight recording")
        reader = pa.ipc.MessageReader.open_stream(source)
        try:
            message = reader.read_next_message()
            if message.type != "schema":
                raise ValueError(f"it starts with a {message.type} message, not a schema")
            schema = pa.ipc.read_schema(message)
        except StopIteration:
            raise ConfigError(f"{path}: not an Arrow IPC stream (no schema message)") from None
        except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
            raise ConfigError(f"{path}: not an Arrow IPC stream ({exc})") from None
        metadata, n_joints = _check_schema(path, schema)

        batches: list[pa.RecordBatch] = []
        end = source.tell()  # just past the last whole message
        tail_error: str | None = None
        while True:
            try:
                message = reader.read_next_message()
                if message.type != "record batch":
                    raise ValueError(f"a {message.type} message where a record batch belongs")
                batch = pa.ipc.read_record_batch(message, schema)
            except StopIteration:  # the end marker, or a file that ends at a message boundary
                break
            except (OSError, ValueError) as exc:  # a torn tail: the batch the writer did not finish
                tail_error = str(exc)
                break
            batches.append(batch)
            end = source.tell()
        source.seek(end)
        complete = source.read(len(_END_OF_STREAM)) == _END_OF_STREAM
        truncated = size - end - (len(_END_OF_STREAM) if complete else 0)
        if truncated and tail_error is None:
            tail_error = "bytes after the end-of-stream marker" if complete else "bytes that are not an Arrow message"
        if not truncated:
            tail_error = None
        columns = _columns(batches, n_joints)
    return Recording(
        path=path,
        metadata=metadata,
        columns=columns,
        n_rows=sum(b.num_rows for b in batches),
        n_joints=n_joints,
        n_batches=len(batches),
        complete=complete,
        truncated_bytes=truncated,
        tail_error=tail_error,
    )


def _check_schema(path: Path, schema: pa.Schema) -> tuple[dict[str, Any], int]:
    """The caller's metadata and ``n_joints`` of a flight recording's schema, or ConfigError."""
    meta = schema.metadata or {}
    if METADATA_KEY not in meta:
        raise ConfigError(
            f"{path}: an Arrow stream, but not a flight recording (no {METADATA_KEY.decode()!r} metadata)"
        )
    if meta.get(FORMAT_KEY) != FORMAT:
        found = meta.get(FORMAT_KEY, b"none").decode("utf-8", "replace")
        raise ConfigError(f"{path}: recording format {found!r}; this version reads {FORMAT.decode()!r}")
    try:
        metadata = json.loads(meta[METADATA_KEY].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: its {METADATA_KEY.decode()!r} metadata is not JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise ConfigError(f"{path}: its {METADATA_KEY.decode()!r} metadata is not a JSON object")
    q = schema.field("q").type if "q" in schema.names else None
    n_joints = q.list_size if isinstance(q, pa.FixedSizeListType) else 0
    expected = _schema(max(n_joints, 1))
    if n_joints < 1 or not schema.equals(expected, check_metadata=False):
        found = ", ".join(f"{f.name}: {f.type}" for f in schema)
        raise ConfigError(f"{path}: its columns are not those of a flight recording (found {found})")
    return metadata, n_joints


def _columns(batches: list[pa.RecordBatch], n_joints: int) -> dict[str, np.ndarray]:
    """Each column of ``batches`` as one numpy array (a copy: it outlives the memory map)."""
    out: dict[str, np.ndarray] = {}
    for j, c in enumerate(COLUMNS):
        k = c.size(n_joints)
        parts = []
        for batch in batches:
            array = batch.column(j)
            if k:
                parts.append(array.flatten().to_numpy().reshape(-1, k))
            else:
                parts.append(array.to_numpy(zero_copy_only=False))
        empty = np.empty((0, k) if k else 0, dtype=c.dtype)
        out[c.name] = np.concatenate(parts).astype(c.dtype, copy=False) if parts else empty
    return out


def _plain_json(value: Any, where: str, _active: frozenset[int] = frozenset()) -> Any:
    """A plain copy of ``value`` (dicts, lists, str, int, float, bool, None) that JSON holds
    exactly, or ConfigError naming where it is not: a non-str key, NaN or Inf, another type."""
    if value is None or isinstance(value, str | bool | int):
        return int(value) if isinstance(value, int) and not isinstance(value, bool) else value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{where} is {value!r}: JSON holds no NaN or Inf")
        return float(value)
    if isinstance(value, Mapping | list | tuple):
        if id(value) in _active:
            raise ConfigError(f"{where} contains itself")
        active = _active | {id(value)}
        if isinstance(value, Mapping):
            out = {}
            for key, item in value.items():
                if not isinstance(key, str):
                    raise ConfigError(f"{where} has the key {key!r} ({type(key).__name__}): JSON keys are str")
                out[key] = _plain_json(item, f"{where}[{key!r}]", active)
            return out
        return [_plain_json(item, f"{where}[{i}]", active) for i, item in enumerate(value)]
    kind = f"{type(value).__module__}.{type(value).__qualname__}"
    raise ConfigError(f"{where} is a {kind}, not a JSON value (str, int, float, bool, None, list, dict)")
