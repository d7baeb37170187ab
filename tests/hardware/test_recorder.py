"""The flight recorder: exact float64 round trips, files that plain pyarrow reads, a writer killed
mid-run (SIGKILL) and files cut anywhere, refused paths and metadata, bad input files."""

import inspect
import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from torch_nnosc.errors import ConfigError, OutputError
from torch_nnosc.hardware.recorder import COLUMNS, FORMAT, FORMAT_KEY, METADATA_KEY, FlightRecorder, read_recording

REPO = Path(__file__).resolve().parents[2]
META = {"robot": "panda", "checkpoint_sha256": "ab" * 32, "config": {"gains": [1.5, 2.0], "dt": 0.001}, "ok": True}


def _row(tick, n):
    """Row ``tick`` of a test recording, :data:`COLUMNS` in order, from a generator seeded by the
    tick: floats with exponents over most of the float64 range, subnormals included."""
    rng = np.random.default_rng(tick)

    def f(*shape):
        x = rng.standard_normal(shape) * np.exp2(rng.integers(-1070, 1000, shape).astype(float))
        return float(x) if not shape else x

    flags, adapt, phase = int(rng.integers(0, 2**32)), bool(rng.integers(2)), int(rng.integers(5))
    return (tick, f(), f(n), f(3), f(3, 3), f(6), f(6), f(n), f(n), flags, adapt, phase, f(), f(), f(), f())


def _expected(rows, n):
    """The columns ``rows`` of :func:`_row` should read back as: name -> (N,) or (N, k)."""
    values = [_row(i, n) for i in rows]
    out = {}
    for j, c in enumerate(COLUMNS):
        k = c.size(n)
        out[c.name] = np.array([v[j] for v in values], dtype=c.dtype).reshape((len(values), k) if k else len(values))
    return out


def _assert_bits_equal(columns, expected):
    assert list(columns) == [c.name for c in COLUMNS]
    for c in COLUMNS:
        got, want = columns[c.name], expected[c.name]
        assert got.dtype == want.dtype and got.shape == want.shape, c.name
        if c.dtype == "float64":  # the bits: NaN payloads, -0.0 and subnormals included
            np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64), err_msg=c.name)
        else:
            np.testing.assert_array_equal(got, want, err_msg=c.name)


def _write(path, rows, n, rows_per_batch, metadata=META):
    """A closed recording of ``_row(i)`` for ``i`` in ``rows``; returns the file size after each flush."""
    sizes = []
    with FlightRecorder(path, n_joints=n, metadata=metadata, rows_per_batch=rows_per_batch) as rec:
        sizes.append(os.path.getsize(path))  # the schema alone
        for i in rows:
            rec.append(*_row(i, n))
            if rec.due:
                rec.flush()
                sizes.append(os.path.getsize(path))
        rec.flush()
        if sizes[-1] != os.path.getsize(path):
            sizes.append(os.path.getsize(path))
    return sizes


def test_round_trip_is_bit_exact(tmp_path):
    n, path = 7, tmp_path / "run.arrows"
    special = np.array([-0.0, 5e-324, np.inf, -np.inf, 1.7976931348623157e308, np.pi])
    nan_payload = np.array([0x7FF8000000000123, 0xFFF4000000000001], dtype=np.uint64).view(np.float64)
    with FlightRecorder(path, n_joints=n, metadata=META, rows_per_batch=5) as rec:
        for i in range(13):  # 5 + 5 + 3: two full batches and the partial one close() writes
            row = list(_row(i, n))
            if i == 4:
                row[2] = np.concatenate([special, nan_payload[:1]])  # q
                row[1], row[12] = nan_payload[1], -0.0  # t, period
            rec.append(*row)
            if rec.due:
                rec.flush()
    got = read_recording(path)
    expected = _expected(range(13), n)
    expected["q"][4] = np.concatenate([special, nan_payload[:1]])
    expected["t"][4], expected["period"][4] = nan_payload[1], -0.0
    _assert_bits_equal(got.columns, expected)
    assert got.metadata == META
    assert (got.n_rows, got.n_joints, got.n_batches) == (13, n, 3)
    assert got.complete and got.truncated_bytes == 0 and got.tail_error is None
    assert got.columns["R_d"].shape == (13, 9)  # row-major
    np.testing.assert_array_equal(got.columns["R_d"][7].reshape(3, 3), _row(7, n)[4])


def test_plain_pyarrow_reads_a_complete_recording(tmp_path):
    n, path = 6, tmp_path / "run.arrows"
    _write(path, range(10), n, rows_per_batch=4)
    table = pa.ipc.open_stream(path).read_all()  # no torch_nnosc code
    assert table.num_rows == 10
    assert json.loads(table.schema.metadata[METADATA_KEY]) == META
    assert table.schema.metadata[FORMAT_KEY] == FORMAT
    assert table.schema.field("q").type == pa.list_(pa.float64(), n)
    assert table.schema.field("R_d").type == pa.list_(pa.float64(), 9)
    assert table.schema.field("adapt").type == pa.bool_()
    assert table.schema.field("safety_flags").type == pa.uint32()
    assert table.schema.field("tau_sent").metadata[b"unit"] == b"N m"
    expected = _expected(range(10), n)
    np.testing.assert_array_equal(np.stack(table.column("q").to_numpy(zero_copy_only=False)), expected["q"])
    np.testing.assert_array_equal(table.column("tick").to_numpy(), np.arange(10))
    np.testing.assert_array_equal(table.column("adapt").to_numpy(), expected["adapt"])


def test_flush_due_and_a_full_buffer_not_flushed(tmp_path):
    n, path = 2, tmp_path / "run.arrows"
    rec = FlightRecorder(path, n_joints=n, metadata={}, rows_per_batch=3)
    for i in range(3):
        assert not rec.due
        rec.append(*_row(i, n))
    assert rec.due and rec.rows_written == 0
    rec.append(*_row(3, n))  # not flushed when due: append flushes first, nothing is lost
    assert (rec.rows_written, rec.rows_buffered, rec.batches_written) == (3, 1, 1)
    rec.flush()
    rec.flush()  # nothing buffered: no empty batch
    assert (rec.rows_written, rec.rows_buffered, rec.batches_written) == (4, 0, 2)
    rec.close()
    rec.close()
    assert rec.closed
    with pytest.raises(OutputError, match="closed"):
        rec.append(*_row(4, n))
    got = read_recording(path)
    assert got.complete and got.n_batches == 2
    _assert_bits_equal(got.columns, _expected(range(4), n))


def test_leaving_the_with_block_on_an_error_closes_the_recording(tmp_path):
    path = tmp_path / "run.arrows"
    with pytest.raises(RuntimeError, match="boom"), FlightRecorder(path, n_joints=3, metadata={}) as rec:
        rec.append(*_row(0, 3))
        raise RuntimeError("boom")
    got = read_recording(path)
    assert got.complete and got.n_rows == 1


def test_an_empty_recording(tmp_path):
    path = tmp_path / "run.arrows"
    FlightRecorder(path, n_joints=7, metadata={"a": 1}).close()
    got = read_recording(path)
    assert got.complete and got.n_rows == 0 and got.metadata == {"a": 1}
    assert got.columns["q"].shape == (0, 7) and got.columns["tick"].shape == (0,)


def test_refuses_an_existing_path(tmp_path):
    path = tmp_path / "run.arrows"
    path.write_text("keep me")
    with pytest.raises(OutputError, match="run.arrows exists"):
        FlightRecorder(path, n_joints=7, metadata={})
    assert path.read_text() == "keep me"


def test_refuses_a_missing_folder(tmp_path):
    path = tmp_path / "no" / "such" / "run.arrows"
    with pytest.raises(OutputError, match="does not exist") as info:
        FlightRecorder(path, n_joints=7, metadata={})
    assert str(path) in str(info.value)
    assert not (tmp_path / "no").exists()


def _self_containing():
    d: dict = {}
    d["me"] = d
    return d


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ({"x": np.int64(3)}, r"metadata\['x'\] is a numpy.int64"),
        ({"cfg": {"gain": float("nan")}}, r"\['cfg'\]\['gain'\] is nan"),
        ({"x": [1, float("inf")]}, r"\['x'\]\[1\] is inf"),
        ({1: "one"}, "key 1"),
        ({"x": {1, 2}}, "is a builtins.set"),
        ({"x": object()}, "not a JSON value"),
        (_self_containing(), "contains itself"),
        (["robot", "panda"], "must be a mapping"),
    ],
)
def test_non_json_metadata_is_refused_before_the_file_is_made(tmp_path, metadata, match):
    with pytest.raises(ConfigError, match=match):
        FlightRecorder(tmp_path / "run.arrows", n_joints=7, metadata=metadata)
    assert not (tmp_path / "run.arrows").exists()


@pytest.mark.parametrize(("n_joints", "rows"), [(0, 250), (True, 250), (7.0, 250), (7, 0)])
def test_bad_sizes_are_refused(tmp_path, n_joints, rows):
    with pytest.raises(ConfigError, match="positive integer"):
        FlightRecorder(tmp_path / "run.arrows", n_joints=n_joints, metadata={}, rows_per_batch=rows)


def test_metadata_is_stored_as_plain_json(tmp_path):
    path = tmp_path / "run.arrows"
    with FlightRecorder(path, n_joints=2, metadata={"t": (1, 2.5), "n": None, "s": "ü"}) as rec:
        assert rec.metadata == {"t": [1, 2.5], "n": None, "s": "ü"}
    assert read_recording(path).metadata == {"t": [1, 2.5], "n": None, "s": "ü"}


_CHILD = """
import sys, time
import numpy as np
from torch_nnosc.hardware.recorder import FlightRecorder

{row}
n = 7
with FlightRecorder(sys.argv[1], n_joints=n, metadata={{"run": "killed"}}, rows_per_batch=50) as rec:
    tick, due = 0, time.perf_counter()
    while True:  # ~1 kHz until killed
        rec.append(*_row(tick, n))
        if rec.due:
            rec.flush()
            print(rec.rows_written, flush=True)
        tick += 1
        due += 1e-3
        time.sleep(max(0.0, due - time.perf_counter()))
"""


def test_a_writer_killed_mid_run_leaves_every_flushed_batch(tmp_path):
    path = tmp_path / "killed.arrows"
    script = _CHILD.format(row=inspect.getsource(_row))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen(
        [sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    watchdog = threading.Timer(60.0, child.kill)  # a hung writer fails the test instead of hanging it
    watchdog.start()
    flushed = 0
    try:
        while flushed < 200:  # four batches, then the kill lands ~20 rows into the fifth
            line = child.stdout.readline()
            if not line:
                pytest.fail(f"the writer stopped on its own: {child.stderr.read()}")
            flushed = int(line)
        time.sleep(0.02)
        child.send_signal(signal.SIGKILL)
    finally:
        watchdog.cancel()
        child.kill()
        child.communicate()
    assert child.returncode == -signal.SIGKILL

    got = read_recording(path)
    assert not got.complete
    assert got.n_rows >= flushed and got.n_rows % 50 == 0
    assert got.metadata == {"run": "killed"}
    _assert_bits_equal(got.columns, _expected(range(got.n_rows), 7))

    reader = pa.ipc.open_stream(path)  # pyarrow alone: the whole batches, then the end or the torn one
    rows = 0
    while True:
        try:
            rows += reader.read_next_batch().num_rows
        except StopIteration:
            break
        except (OSError, ValueError):
            assert got.truncated_bytes > 0
            break
    assert rows == got.n_rows


def test_a_file_cut_anywhere_reads_its_whole_batches(tmp_path):
    n, full = 2, tmp_path / "full.arrows"
    sizes = _write(full, range(8), n, rows_per_batch=3)  # batches of 3, 3, 2 rows
    assert len(sizes) == 4
    data = full.read_bytes()
    boundaries = dict(zip(sizes, (0, 3, 6, 8), strict=True))  # file size after a flush -> rows in the file
    expected = _expected(range(8), n)
    cut_path = tmp_path / "cut.arrows"
    near = {c for size in sizes for c in range(size - 12, size + 13)}  # every byte around each boundary
    for cut in sorted(c for c in near | set(range(0, len(data), 13)) if 0 <= c <= len(data)):
        cut_path.write_bytes(data[:cut])
        if cut < sizes[0]:  # inside the schema: not a readable stream at all
            with pytest.raises(ConfigError, match="cut.arrows"):
                read_recording(cut_path)
            continue
        got = read_recording(cut_path)
        last = max(size for size in sizes if size <= cut)
        assert got.n_rows == boundaries[last], cut
        assert got.complete == (cut == len(data)), cut
        assert got.truncated_bytes == (0 if got.complete else cut - last), cut
        assert (got.tail_error is None) == (got.truncated_bytes == 0), cut
        if cut in (sizes[2] + 1, len(data) - 1, len(data)):
            _assert_bits_equal(got.columns, {k: v[: got.n_rows] for k, v in expected.items()})


@pytest.mark.parametrize("rows_per_batch", [2, 3])  # the second batch full (writev) or partial (serialize)
def test_a_failed_write_keeps_the_earlier_batches(tmp_path, rows_per_batch):
    path = tmp_path / "run.arrows"
    rec = FlightRecorder(path, n_joints=2, metadata={}, rows_per_batch=rows_per_batch)
    for i in range(rows_per_batch):
        rec.append(*_row(i, 2))
    rec.flush()
    for i in range(2):
        rec.append(*_row(rows_per_batch + i, 2))
    limit = os.path.getsize(path) + 100
    saved = resource.getrlimit(resource.RLIMIT_FSIZE), signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, saved[0][1]))  # a disk that fills 100 bytes on
    try:
        with pytest.raises(OutputError, match=rf"File too large.*: 2 rows lost, the {rows_per_batch} rows before"):
            rec.flush() if rows_per_batch == 3 else rec.append(*_row(9, 2))  # append flushes the full buffer
        with pytest.raises(OutputError, match="an earlier write failed"):
            rec.flush()
        rec.close()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, saved[0])
        signal.signal(signal.SIGXFSZ, saved[1])
    got = read_recording(path)
    assert (got.n_rows, got.complete, got.truncated_bytes) == (rows_per_batch, False, 100)
    assert got.tail_error


def test_full_batches_are_written_from_the_buffers_themselves(tmp_path):
    # the writev path checks its layout against pyarrow's serialize() at open and falls back to
    # serialising where it differs: a pyarrow release that changes the layout is noticed here
    for n, rows in [(7, 250), (2, 3), (1, 1)]:
        with FlightRecorder(tmp_path / f"{n}-{rows}.arrows", n_joints=n, metadata={}, rows_per_batch=rows) as rec:
            assert rec._iov is not None


def _foreign_stream(path, metadata):
    schema = pa.schema([pa.field("a", pa.int64())], metadata=metadata)
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_stream(sink, schema) as writer:
        writer.write_batch(pa.record_batch([pa.array([1, 2])], schema=schema))


def test_files_that_are_not_recordings_are_named_in_one_line(tmp_path):
    garbage = tmp_path / "garbage.arrows"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    empty = tmp_path / "empty.arrows"
    empty.write_bytes(b"")
    foreign = tmp_path / "foreign.arrows"
    _foreign_stream(foreign, None)
    other_columns = tmp_path / "other.arrows"
    _foreign_stream(other_columns, {METADATA_KEY: b"{}", FORMAT_KEY: FORMAT})
    not_json = tmp_path / "notjson.arrows"
    _foreign_stream(not_json, {METADATA_KEY: b"{oops", FORMAT_KEY: FORMAT})
    arrow_file = tmp_path / "file_format.arrow"  # the Arrow *file* format: another magic
    schema = pa.schema([pa.field("a", pa.int64())])
    with pa.OSFile(str(arrow_file), "wb") as sink, pa.ipc.new_file(sink, schema) as writer:
        writer.write_batch(pa.record_batch([pa.array([1])], schema=schema))
    cases = {
        garbage: "not an Arrow IPC stream",
        empty: "empty file",
        foreign: "not a flight recording",
        other_columns: "columns are not those of a flight recording",
        not_json: "metadata is not JSON",
        arrow_file: "not an Arrow IPC stream",
        tmp_path / "missing.arrows": "recording not found",
        tmp_path: "is a folder",
    }
    for path, match in cases.items():
        with pytest.raises(ConfigError, match=match) as info:
            read_recording(path)
        message = str(info.value)
        assert str(path) in message and "\n" not in message, message


def test_a_zero_filled_tail_and_bytes_after_the_end_marker(tmp_path):
    path = tmp_path / "run.arrows"
    sizes = _write(path, range(6), 2, rows_per_batch=3)
    data = path.read_bytes()
    zeroed = tmp_path / "zeroed.arrows"  # a power cut can leave the file longer than its data, zeros
    zeroed.write_bytes(data[: sizes[-1]] + bytes(4096))
    got = read_recording(zeroed)
    assert (got.n_rows, got.complete, got.truncated_bytes) == (6, False, 4096) and got.tail_error
    trailing = tmp_path / "trailing.arrows"
    trailing.write_bytes(data + b"junk")
    got = read_recording(trailing)
    assert (got.n_rows, got.complete, got.truncated_bytes) == (6, True, 4) and "after the end" in got.tail_error
