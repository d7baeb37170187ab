"""Benchmark of the flight recorder (torch_nnosc.hardware.recorder): what it costs a 1 kHz loop.

* ``append``: one ``FlightRecorder.append`` call per tick over ``--ticks`` ticks (60 000 = one
  minute at 1 kHz), with the loop's kind of arguments (float64 arrays, the target rows as views
  of a plan); the median, p99, p99.9 and max [µs], and the clock's own overhead.
* ``flush``: each ``flush`` of a full batch in that run (median, p99, max [µs]), the bytes per
  batch and per row, the file's growth per hour at 1 kHz, and ``close`` (the partial batch, the
  end marker, fsync).
* ``read``: ``read_recording`` of that file [ms] and its rows per second.
* ``apis``: the two per-tick APIs considered, on the same numpy buffers: ``append`` with
  positional arrays (the one kept) against the caller filling ``buffers[name][i]`` in place.

Ticks run back to back (``--paced`` sleeps to 1 kHz between them: caches then go cold as in a
real loop, and the run takes ``--ticks`` ms). The garbage collector is left on, as in the loop.

    python scripts/bench_recorder.py [--json bench_recorder.json] [--ticks 60000] [--n-joints 7]
                                     [--rows-per-batch 250] [--dir DIR] [--paced]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from torch_nnosc._io import atomic_write_text
from torch_nnosc._machine import describe
from torch_nnosc.hardware.recorder import COLUMNS, FlightRecorder, read_recording


def stats_us(ns: np.ndarray, percentiles=(50, 99, 99.9)) -> dict[str, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    out = {f"p{p:g}_us": round(float(np.percentile(us, p)), 2) for p in percentiles}
    out["max_us"] = round(float(us.max()), 2)
    return out


def inputs(ticks: int, n: int):
    """The loop's kind of arguments: a reading buffer, a plan of targets, two torque buffers."""
    rng = np.random.default_rng(0)
    plan = (rng.standard_normal((ticks, 3)), rng.standard_normal((ticks, 3, 3)), rng.standard_normal((ticks, 6)))
    return rng.standard_normal(n), plan, rng.standard_normal(n), rng.standard_normal(n)


def section_append_flush(folder: Path, ticks: int, n: int, rows: int, paced: bool) -> tuple[dict, Path]:
    q, (P, R, XD), tau_c, tau_s = inputs(ticks, n)
    path = folder / "bench.arrows"
    clock = time.perf_counter_ns
    append_ns = np.empty(ticks, dtype=np.int64)
    flush_ns = []
    rec = FlightRecorder(path, n_joints=n, metadata={"bench": True}, rows_per_batch=rows)
    next_tick = clock()
    for k in range(ticks):
        p_d, R_d, xd, xdd = P[k], R[k], XD[k], XD[k]  # the loop slices its plan like this
        t0 = clock()
        rec.append(k, k * 1e-3, q, p_d, R_d, xd, xdd, tau_c, tau_s, 0, True, 2, 1e-3, 5e-5, 3e-6, 2e-6)
        t1 = clock()
        append_ns[k] = t1 - t0
        if rec.due:
            rec.flush()
            flush_ns.append(clock() - t1)
        if paced:
            next_tick += 1_000_000
            while clock() < next_tick:
                time.sleep(max(0.0, (next_tick - clock()) * 1e-9 - 50e-6))
    size_before_close = os.path.getsize(path)
    t0 = clock()
    rec.close()
    close_ns = clock() - t0
    empty = np.empty(20000, dtype=np.int64)
    for i in range(len(empty)):  # what two clock reads cost: the floor of every figure above
        t0 = clock()
        empty[i] = clock() - t0
    batch_bytes = size_before_close / max(rec.batches_written, 1)
    out = {
        "ticks": ticks,
        "n_joints": n,
        "rows_per_batch": rows,
        "paced": paced,
        "append": stats_us(append_ns),
        "clock_overhead_us": round(float(np.median(empty)) / 1e3, 3),
        "flushes": len(flush_ns),
        "flush": stats_us(np.array(flush_ns), (50, 99)),
        "close_ms": round(close_ns / 1e6, 3),
        "bytes_per_batch": round(batch_bytes),
        "bytes_per_row": round(batch_bytes / rows, 1),
        "mb_per_hour_at_1khz": round(batch_bytes / rows * 3.6e6 / 1e6, 1),
    }
    return out, path


def section_read(path: Path) -> dict:
    t0 = time.perf_counter()
    got = read_recording(path)
    seconds = time.perf_counter() - t0
    return {"read_ms": round(seconds * 1e3, 2), "read_rows_per_s": round(got.n_rows / seconds)}


def section_apis(folder: Path, ticks: int, n: int, rows: int) -> dict:
    """append(positional arrays) against the caller filling ``buffers[name][i]`` in place (then a
    commit()), on buffers of the same shapes; flushes are left out of both timings."""
    q, (P, R, XD), tau_c, tau_s = inputs(ticks, n)
    path = folder / "apis.arrows"
    b = {c.name: np.zeros((rows, c.size(n)) if c.size(n) else rows, dtype=c.dtype) for c in COLUMNS}
    clock = time.perf_counter_ns
    kept, inplace = np.empty(ticks, dtype=np.int64), np.empty(ticks, dtype=np.int64)
    i = 0
    with FlightRecorder(path, n_joints=n, metadata={}, rows_per_batch=rows) as rec:
        for k in range(ticks):
            p_d, R_d, xd, xdd = P[k], R[k], XD[k], XD[k]
            t0 = clock()
            rec.append(k, k * 1e-3, q, p_d, R_d, xd, xdd, tau_c, tau_s, 0, True, 2, 1e-3, 5e-5, 3e-6, 2e-6)
            t1 = clock()
            b["tick"][i] = k  # i = rec.row(), then the caller fills the row
            b["t"][i] = k * 1e-3
            b["q"][i] = q
            b["p_d"][i] = p_d
            b["R_d"][i] = R_d.reshape(9)
            b["xd_dot"][i] = xd
            b["xd_ddot"][i] = xdd
            b["tau_controller"][i] = tau_c
            b["tau_sent"][i] = tau_s
            b["safety_flags"][i] = 0
            b["adapt"][i] = True
            b["phase"][i] = 2
            b["period"][i] = 1e-3
            b["compute_controller"][i] = 5e-5
            b["compute_safety"][i] = 3e-6
            b["compute_recorder"][i] = 2e-6
            i = 0 if i + 1 == rows else i + 1  # rec.commit()
            t2 = clock()
            kept[k], inplace[k] = t1 - t0, t2 - t1
            if rec.due:
                rec.flush()
    return {"api_append": stats_us(kept), "api_fill_in_place": stats_us(inplace)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--ticks", type=int, default=60000)
    ap.add_argument("--n-joints", type=int, default=7)
    ap.add_argument("--rows-per-batch", type=int, default=250)
    ap.add_argument("--dir", help="the folder (file system) to write the recording in, default the temporary one")
    ap.add_argument("--paced", action="store_true", help="sleep to 1 kHz between ticks")
    args = ap.parse_args()
    result: dict = {
        "machine": {**describe(), "pyarrow": pa.__version__},
        "command": "python scripts/bench_recorder.py " + " ".join(sys.argv[1:]),
    }
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:  # --dir picks the file system, not the file
        folder = Path(tmp)
        figures, path = section_append_flush(folder, args.ticks, args.n_joints, args.rows_per_batch, args.paced)
        result.update(figures)
        result.update(section_read(path))
        result.update(section_apis(folder, args.ticks, args.n_joints, args.rows_per_batch))
    a, f = result["append"], result["flush"]
    print(
        f"append  over {args.ticks} ticks: median {a['p50_us']} µs, p99 {a['p99_us']}, p99.9 {a['p99.9_us']}, "
        f"max {a['max_us']} (two clock reads: {result['clock_overhead_us']} µs)"
    )
    print(
        f"flush   {result['flushes']} batches of {args.rows_per_batch} rows ({result['bytes_per_batch']} B): "
        f"median {f['p50_us']} µs, p99 {f['p99_us']}, max {f['max_us']}; close {result['close_ms']} ms"
    )
    print(
        f"size    {result['bytes_per_row']} B per row, {result['mb_per_hour_at_1khz']} MB per hour at 1 kHz; "
        f"read {result['read_ms']} ms ({result['read_rows_per_s']} rows/s)"
    )
    for name in ("api_append", "api_fill_in_place"):
        s = result[name]
        print(f"{name:18s} median {s['p50_us']} µs, p99 {s['p99_us']}, p99.9 {s['p99.9_us']}, max {s['max_us']}")
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
