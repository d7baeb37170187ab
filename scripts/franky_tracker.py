#!/usr/bin/env python3
"""franky's Cartesian impedance tracker on franky-sim's FR3: the fr3 presets' circle, a stiffness sweep.

A reference point for the FR3 presets (``configs/fr3/``): how closely a model-based Cartesian
impedance controller (franky-control 2.0.0's ``CartesianImpedanceTracker``: a client-side
impedance law on libfranka's torque interface, with franky's model-based feedforward of the target
acceleration, damping on the twist error, and a per-tick torque step limit ``max_delta_tau``)
tracks the same circle on the same simulated arm. For each translational stiffness K [N/m] it:

* starts ``franky-sim -s mujoco`` as a subprocess (a fresh server per run: the arm starts at rest at
  q = [0, 0, 0, -1.57, 0, 1.57, 0.785]; the server dies with this process, ``PR_SET_PDEATHSIG``);
* runs the tracker for ``--seconds`` (20 s) of robot time on the circle of ``--radius`` (5 cm) and
  ``--period`` (4 s) in the horizontal (xy) plane through the start pose's tool position, at the
  start orientation: torch_nnosc.control.trajectory.Circle with its 1 s speed ramp, sampled on the
  robot's 1 ms ticks (position, velocity and acceleration are given to the tracker);
* reads every tick in the motion's own callback (robot clock, not wall clock: the server runs at
  about 0.7-0.9x real time), sets the next tick's target there, and measures ``‖e_pos‖`` between
  the desired point and the reported O_T_EE over the last ``--measure`` seconds (12 s: max and RMS),
  the orientation error, and the largest per-tick step of the torque franky computed and of the
  torque the server received (``tau_J_d``);
* stops the tracker (franky's TorqueStopMotion) and the server.

The tracker limits the commanded torque step itself (``max_delta_tau``, 1 N m per tick by
default, ``--max-delta-tau``); the table reports the largest step measured. franky's ``move`` runs
libfranka's callback loop with its 100 Hz low-pass on the torque (``cutoff_frequency``, franky's
default) and without libfranka's rate limiter.

This script imports franky (franky-control) and never pylibfranka nor torch_nnosc.hardware: the
two libfranka bindings cannot be loaded into one process.

    python scripts/franky_tracker.py --json /tmp/franky_sweep.json
    python scripts/franky_tracker.py --stiffness 4000 16000 --seconds 10 --measure 6
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from torch_nnosc.control.trajectory import Circle
from torch_nnosc.hardware.franky_sim import FrankySim, free_loopback_host

DT = 1e-3  # [s] the robot's tick
DEFAULT_STIFFNESS = (2000.0, 8000.0, 16000.0, 32000.0, 64000.0)


# --- one run --------------------------------------------------------------------------------------
def _rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def run_one(franky, host: str, stiffness: float, args: argparse.Namespace) -> dict:
    """One tracker run on a fresh server; returns its figures (SI units, and mm / deg / N m)."""
    rot_stiffness = args.rotational_stiffness if args.rotational_stiffness is not None else stiffness / 10.0
    robot = franky.Robot(
        host,
        default_torque_threshold=100.0,
        default_force_threshold=100.0,
        realtime_config=franky.RealtimeConfig.Ignore,
    )
    start = robot.current_pose.end_effector_pose
    p0, quat0 = np.array(start.translation, dtype=float), np.array(start.quaternion, dtype=float)
    R0 = np.array(start.matrix, dtype=float)[:3, :3]
    n = int(round(args.seconds / DT))
    t_grid = np.arange(n + 2) * DT
    target = Circle(p0, R0, radius=args.radius, period=args.period, plane="xy", ramp=args.ramp).sample(t_grid)
    p_d = target.p.numpy()
    v_d = target.xd_dot.numpy()[:, :3]
    a_d = target.xd_ddot.numpy()[:, :3]

    p_meas = np.full((n + 1, 3), np.nan)
    R_err = np.full(n + 1, np.nan)
    tau_c = np.full((n + 1, 7), np.nan)  # franky's torque for the tick (its control signal)
    tau_d = np.full((n + 1, 7), np.nan)  # what the server received (state.tau_J_d)
    gaps = []  # robot-clock steps between callbacks that were not one tick
    state: dict = {"k0": None, "last": None, "done": threading.Event(), "error": None, "tracker": None}

    tracker = franky.CartesianImpedanceTracker(
        robot,
        translational_stiffness=stiffness,
        rotational_stiffness=rot_stiffness,
        max_delta_tau=args.max_delta_tau,
    )

    def step(robot_state, time_step, rel_time, abs_time, control) -> None:
        try:
            ms = rel_time.to_msec()
            if state["k0"] is None:
                state["k0"] = ms
            k = ms - state["k0"]
            if state["last"] is not None and k - state["last"] != 1:
                gaps.append(k - state["last"])
            state["last"] = k
            if k > n:
                state["done"].set()
                return
            T = np.asarray(robot_state.O_T_EE.matrix, dtype=float)
            p_meas[k] = T[:3, 3]
            R_err[k] = _rotation_angle(R0, T[:3, :3])
            tau_c[k] = control.tau_J
            tau_d[k] = robot_state.tau_J_d
            j = min(k + 1, n + 1)  # the target of the next tick
            state["tracker"].set_target(
                franky.Affine(p_d[j], quat0),
                franky.Twist(v_d[j], np.zeros(3)),
                franky.TwistAcceleration(a_d[j], np.zeros(3)),
            )
        except Exception as exc:  # an error in the RT thread: stop waiting, report it
            state["error"] = exc
            state["done"].set()

    state["tracker"] = tracker  # the callback's reference, dropped below (motion -> callback -> tracker)
    tracker.motion.register_callback(step)
    wall0 = time.monotonic()
    finished = state["done"].wait(timeout=args.seconds * 3 + 10)
    wall = time.monotonic() - wall0
    try:
        tracker.stop()
    finally:
        state["tracker"] = None
        del tracker, robot  # closes franky's connection before the server stops
    if state["error"] is not None:
        raise state["error"]
    if not finished:
        raise SystemExit(f"K = {stiffness:g}: the run did not finish in {args.seconds * 3 + 10:.0f} s of wall clock")

    window = slice(int(round((args.seconds - args.measure) / DT)), n + 1)
    e = np.linalg.norm(p_d[: n + 1] - p_meas, axis=1)[window]
    ok = np.isfinite(e)
    e = e[ok]
    dtau_c = np.abs(np.diff(tau_c, axis=0))
    dtau_d = np.abs(np.diff(tau_d, axis=0))
    return {
        "stiffness_N_per_m": stiffness,
        "rotational_stiffness_Nm_per_rad": rot_stiffness,
        "e_pos_max_mm": float(e.max() * 1e3),
        "e_pos_rms_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
        "e_ori_max_deg": float(np.degrees(np.nanmax(R_err[window]))),
        "ticks_measured": int(ok.sum()),
        "max_torque_step_Nm": float(np.nanmax(dtau_c)),
        "max_torque_step_received_Nm": float(np.nanmax(dtau_d)),
        "max_torque_Nm": float(np.nanmax(np.abs(tau_c))),
        "missed_ticks": int(sum(g - 1 for g in gaps if g > 1)),
        "real_time_factor": float(args.seconds / wall),
        "start_position_m": p0.tolist(),
    }


def _row(r: dict) -> str:
    return (
        f"{r['stiffness_N_per_m']:>9.0f} {r['rotational_stiffness_Nm_per_rad']:>8.0f} "
        f"{r['e_pos_max_mm']:>9.3f} {r['e_pos_rms_mm']:>9.3f} {r['e_ori_max_deg']:>9.3f} "
        f"{r['max_torque_step_Nm']:>9.3f} {r['max_torque_step_received_Nm']:>9.3f} {r['max_torque_Nm']:>8.2f} "
        f"{r['missed_ticks']:>6d} {r['real_time_factor']:>5.2f}"
    )


HEADER = (
    f"{'K [N/m]':>9} {'Kr':>8} {'max e mm':>9} {'rms e mm':>9} {'max ori°':>9} "
    f"{'max Δτ':>9} {'Δτ recv':>9} {'max |τ|':>8} {'missed':>6} {'RTF':>5}"
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stiffness", type=float, nargs="+", default=list(DEFAULT_STIFFNESS), help="[N/m]")
    parser.add_argument(
        "--rotational-stiffness", type=float, default=None, help="[N m/rad] (default: K / 10, franky's ratio)"
    )
    parser.add_argument("--max-delta-tau", type=float, default=1.0, help="[N m] franky's torque step limit per tick")
    parser.add_argument("--seconds", type=float, default=20.0, help="robot time of each run [s]")
    parser.add_argument("--measure", type=float, default=12.0, help="the last seconds measured [s]")
    parser.add_argument("--radius", type=float, default=0.05, help="circle radius [m]")
    parser.add_argument("--period", type=float, default=4.0, help="circle period [s]")
    parser.add_argument("--ramp", type=float, default=1.0, help="speed ramp of the circle [s]")
    parser.add_argument("--host", default=None, help="loopback address for the server (default: a free 127.0.0.x)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if not 0 < args.measure <= args.seconds:
        parser.error("--measure must be in (0, --seconds]")

    import franky  # franky-control; never in the same process as pylibfranka

    version = importlib.metadata.version("franky-control")

    host = args.host or free_loopback_host()
    results = []
    print(
        f"franky-control {version} CartesianImpedanceTracker on franky-sim ({host}): circle "
        f"r = {args.radius * 1e3:g} mm, T = {args.period:g} s, xy plane; {args.seconds:g} s per run, the last "
        f"{args.measure:g} s measured; max_delta_tau = {args.max_delta_tau:g} N m",
        flush=True,
    )
    print(HEADER, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for stiffness in args.stiffness:
            with FrankySim.start(host, Path(tmp) / "franky-sim.log"):
                result = run_one(franky, host, stiffness, args)
            results.append(result)
            print(_row(result), flush=True)
    if args.json is not None:
        options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"args": options, "runs": results}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
