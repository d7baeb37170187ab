"""``nnosc run`` (a checkpoint's controller on a robot) and ``nnosc replay`` (the same controller on a
recording): printing and exit codes around :mod:`torch_nnosc.workflow.online`.

Exit status of ``run``: 0 the plan ran to its end; 4 a safety rule tripped (the robot got its
fallback and was stopped); 5 the robot was lost or refused (connection, reflex); 130 Ctrl-C (the
motion ramped down to a hold first); 2 bad input before connecting. ``replay``: 0 the torques
match exactly, 1 they differ.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

__all__ = ["cmd_run", "cmd_replay", "EXIT_SAFETY_TRIP", "EXIT_ROBOT"]

log = logging.getLogger("torch_nnosc.cli")
EXIT_SAFETY_TRIP, EXIT_ROBOT = 4, 5
_EXIT = {"ok": 0, "tripped": EXIT_SAFETY_TRIP, "robot_error": EXIT_ROBOT, "interrupted": 130, "cut": 3}


def _format_timing(timing: dict[str, dict[str, Any]]) -> list[str]:
    rows = []
    for part in ("latency", "controller", "safety", "recorder", "busy", "period"):
        s = timing.get(part)
        if not s or not s.get("ticks"):
            continue
        over = f", {s['over_budget']} over the period" if "over_budget" in s else ""
        rows.append(
            f"  {part:<10} p50 {s['p50_us']:8.1f}  p99 {s['p99_us']:8.1f}  p99.9 {s['p99.9_us']:8.1f}  "
            f"max {s['max_us']:9.1f} µs{over}"
        )
    return rows


def cmd_run(args) -> int:
    """``nnosc run``: connect, hold, move to the start, track, ramp down; metrics, figures, recording."""
    from torch_nnosc.cli.ignored import say_ignored_sets
    from torch_nnosc.errors import RobotError
    from torch_nnosc.workflow.online import run_online_checkpoint

    # Ctrl-C before the loop (loading, compiling) ends the command at once, as at every start-up
    # (torque control has not started yet); the loop then installs its own handler, which ramps down
    say_ignored_sets(args)
    try:
        report = run_online_checkpoint(
            args.checkpoint,
            args.connect,
            robot=args.robot,
            seconds=args.seconds,
            out_dir=args.out,
            record=args.record,
            adapt=not args.no_adapt,
            overrides=args.set,
            overwrite=args.overwrite,
        )
    except RobotError as exc:
        print(f"nnosc run: robot error: {exc}", file=sys.stderr)
        return EXIT_ROBOT
    m = report.metrics
    tr = m["tracking"]
    log.info(
        "%s: %d ticks, %.1f s tracked; ‖e_pos‖ over the last %.0f s: max %.3f mm, RMS %.3f mm",
        m["status"],
        m["ticks"],
        m["seconds_tracked"],
        tr["seconds"],
        tr["max_mm"],
        tr["rms_mm"],
    )
    log.info("per-tick compute and the robot's period:\n%s", "\n".join(_format_timing(m["timing_us"])))
    log.info(
        "late ticks on the robot's clock %d; ticks on which the client's own work took longer than the "
        "period %d; torque rate-limited on %.2f %% of ticks, clamped on %.2f %%",
        m["late_ticks"],
        m["client_late_ticks"],
        100 * m["rate_limited_share"],
        100 * m["clamped_share"],
    )
    log.info("wrote %s, the figures and %s", report.out_dir / "metrics.json", report.recording)
    status = m["status"]
    if status == "tripped":
        print(f"nnosc run: safety trip: {m['trip']['message']}", file=sys.stderr)
    elif status == "robot_error":
        print(f"nnosc run: robot error: {m['error']}", file=sys.stderr)
    elif status == "interrupted":
        print("nnosc run: interrupted: ramped down to a hold and stopped", file=sys.stderr)
    return _EXIT[status]


def cmd_replay(args) -> int:
    """``nnosc replay``: re-run the controller on a recording; the largest torque difference."""
    from torch_nnosc.workflow.replay import replay

    report = replay(args.file, args.checkpoint, out_dir=args.out, overwrite=args.overwrite)
    tail = "" if report.complete else " (the recording ends without its end marker: the run was cut)"
    log.info(
        "replayed %d of %d ticks%s; largest |τ_replayed − τ_recorded| = %.3g N m",
        report.ticks_compared,
        report.ticks,
        tail,
        report.max_abs_diff,
    )
    log.info("wrote %s in %s", ", ".join(p.name for p in report.figures), report.out_dir)
    print(f"max_abs_torque_diff {report.max_abs_diff:.17g}")
    return 0 if report.max_abs_diff == 0.0 else 1
