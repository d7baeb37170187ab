"""Soak benchmark: long adaptation, checked every minute of simulated time (a benchmark, not a test).

    python scripts/soak.py [--seconds 3600] [--chunk 60] [--robot puma560] [--config nn_observer]
                           [--set KEY=VALUE]... [--json soak.json]

Runs the controller for ``--seconds`` of simulated time (default 3600 s: 1,800 circles of the PUMA
560 preset, observer controller, adaptation on) as back-to-back runs of ``--chunk`` seconds
(:meth:`torch_nnosc.workflow.experiment.Experiment.run`: each starts at rest at the start pose, the weights
are carried over, never reset), and reports per chunk: the weight norms ‖Ŵ_p‖, ‖V̂_p‖ at its end, the
largest commanded torque step |τ[k] − τ[k−1]| (after the chunk's first trajectory period), the
saturation fraction, the max and RMS ‖e_pos‖, and the process memory (RSS) — at the start and at
the end of the soak, and after each chunk, so that a leak shows as a trend. Prints a table; writes
all of it as JSON with ``--json``.

The control step is compiled ahead of time (``controller.compile=true``, the preset's default; 20-40 s
the first time, then cached) and the model comparison is off (``logging.model_stride=0``) unless
``--set`` says otherwise. Bad input exits 2 with one line, like ``nnosc``; a diverged chunk stops the
soak and exits 1; Ctrl-C exits 130 after printing the chunks done so far.
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import time
from pathlib import Path

NETS = ("M", "B", "g", "tau")


def rss_mib() -> float:
    """Resident memory of this process [MiB] (Linux: /proc; elsewhere the peak, from getrusage)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return peak_rss_mib()


def peak_rss_mib() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024 / (1024 if sys.platform == "darwin" else 1)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soak.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3600.0, help="simulated time [s] (default 3600)")
    p.add_argument("--chunk", type=float, default=60.0, help="seconds per run and per report line (default 60)")
    p.add_argument("--robot", help="puma560 | ur5e | panda | path/to/model.xml (default: the config's)")
    p.add_argument("--config", default="nn_observer", help="YAML file or preset name (default nn_observer)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override; repeatable")
    p.add_argument("--json", help="write the chunks and the memory figures to this JSON file")
    return p


def _row(chunk: dict) -> str:
    w, m = chunk["weight_norms"], chunk
    norms = " ".join(f"{w.get(f'{x}_{t}', math.nan):8.2f}" for x in "WV" for t in NETS)
    return (
        f"{m['t_end_s']:7.0f} {m['max_pos_mm']:7.3f} {m['rms_pos_mm']:6.3f} {m['max_torque_step_Nm']:8.2f} "
        f"{100 * m['saturation_fraction']:6.2f} {norms} {m['rss_mib']:8.1f} {m['wall_s']:6.1f} {m['status']}"
    )


HEADER = (
    "  t [s] max|ep|  rms    max dtau  sat %  "
    + " ".join(f"{x + '_' + t:>8s}" for x in "WV" for t in NETS)
    + "  RSS MiB wall s status"
)
UNITS = "          [mm]   [mm]    [N m]"


def soak(args) -> int:
    from torch_nnosc._io import atomic_write_json, ensure_file_target
    from torch_nnosc.errors import ConfigError
    from torch_nnosc.workflow.config import config_to_dict, load_config
    from torch_nnosc.workflow.experiment import Experiment

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ConfigError(f"--seconds must be a finite number > 0, got {args.seconds!r}")
    if not (math.isfinite(args.chunk) and 0 < args.chunk <= args.seconds):
        raise ConfigError(f"--chunk must be a finite number in (0, --seconds], got {args.chunk!r}")
    json_path = ensure_file_target(args.json, "--json file") if args.json else None
    given = {item.split("=", 1)[0].strip() for item in args.set}
    defaults = [
        f"{k}={v}" for k, v in (("logging.model_stride", 0), ("logging.tensorboard", "false")) if k not in given
    ]
    cfg = load_config(args.config, [*defaults, *args.set, f"warmup.seconds={args.chunk!r}"], robot=args.robot)

    rss_start = rss_mib()
    wall0 = time.perf_counter()
    exp = Experiment(cfg)
    n_chunks = math.ceil(args.seconds / args.chunk - 1e-9)
    print(
        f"soak: {cfg.controller.type} on {exp.plant.robot.name}, {args.seconds:g} s simulated in {n_chunks} runs of "
        f"{args.chunk:g} s (weights carried over), compile={cfg.controller.compile}, RSS at start {rss_start:.1f} MiB",
        flush=True,
    )
    print(HEADER, UNITS, sep="\n", flush=True)
    chunks, status, t = [], "ok", 0.0
    try:
        for i in range(n_chunks):
            seconds = min(args.chunk, args.seconds - t)
            w0 = time.perf_counter()
            m = exp.run(seconds=seconds).metrics
            t += m.seconds
            chunk = {
                "index": i,
                "t_end_s": t,
                "max_pos_mm": m.max_pos_mm,
                "rms_pos_mm": m.rms_pos_mm,
                "max_ori_deg": m.max_ori_deg,
                "max_torque_step_Nm": m.max_torque_step,
                "saturation_fraction": m.saturation_fraction,
                "weight_norms": m.weight_norms,
                "rss_mib": rss_mib(),
                "wall_s": time.perf_counter() - w0,
                "status": m.status,
                "message": m.message,
                "warnings": m.warnings,
            }
            chunks.append(chunk)
            print(_row(chunk), flush=True)
            for warning in m.warnings:
                print(f"  WARNING: {warning}", flush=True)
            if m.status != "ok":
                status = m.status
                print(f"  chunk {i + 1} {m.status}: {m.message}; the soak stops", flush=True)
                break
    except KeyboardInterrupt:
        status = "interrupted"
    wall = time.perf_counter() - wall0
    rss_end = rss_mib()
    result = {
        "command": "python scripts/soak.py " + " ".join(args.argv),
        "status": status,
        "simulated_seconds": t,
        "wall_seconds": wall,
        "rss_start_mib": rss_start,
        "rss_end_mib": rss_end,
        "rss_peak_mib": peak_rss_mib(),
        "chunks": chunks,
        "config": config_to_dict(cfg),
    }
    if chunks:
        first, last = chunks[0], chunks[-1]
        worst = max(chunks, key=lambda c: c["max_pos_mm"])
        print(
            f"\n{t:g} s simulated in {wall:.0f} s wall ({t / wall:.1f}x real time), status {status}; "
            f"max |e_pos| {worst['max_pos_mm']:.3f} mm (chunk ending at {worst['t_end_s']:.0f} s), "
            f"last chunk {last['max_pos_mm']:.3f} mm; largest torque step "
            f"{max(c['max_torque_step_Nm'] for c in chunks):.2f} N m; saturation at most "
            f"{100 * max(c['saturation_fraction'] for c in chunks):.3f} %; "
            f"|W_M| {first['weight_norms'].get('W_M', math.nan):.2f} -> {last['weight_norms'].get('W_M', math.nan):.2f}"
        )
    print(
        f"RSS: start {rss_start:.1f} MiB, after the first chunk {chunks[0]['rss_mib'] if chunks else math.nan:.1f} "
        f"MiB, end {rss_end:.1f} MiB, peak {result['rss_peak_mib']:.1f} MiB"
    )
    if json_path is not None:
        atomic_write_json(json_path, result)
        print(f"wrote {json_path}")
    return {"ok": 0, "interrupted": 130}.get(status, 1)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    args.argv = argv
    from torch_nnosc.errors import NNOSCError

    try:
        return soak(args)
    except NNOSCError as exc:
        print(f"soak.py: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("soak.py: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
