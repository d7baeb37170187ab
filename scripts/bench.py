"""Benchmarks of torch_nnosc, in one run: medians, single-threaded torch, JSON with ``--json``.

Sections (``--only`` picks some):

* ``steps``: one ``controller(q, target)`` call at B = 1 for the three controllers, eager and
  compiled (AOTInductor), and ``anchor_osc_step_us``: a model-based operational-space step of the
  same arm written with MuJoCo's C functions and numpy (what a user would otherwise write).
* ``plant``: one plant step (1 ms: two 0.5 ms physics substeps, friction callback, saturation,
  encoder quantisation) against the same substeps of bare ``mj_step`` on the same model.
* ``loop``: ``closed_loop_wall_per_sim_s``, the closed loop as ``nnosc train`` runs it (plant,
  compiled observer controller, recording, TensorBoard logging), wall seconds per simulated second.
* ``batch``: ``robot_steps_per_s`` of that closed loop for B = 1 … 4096, float64 and float32, with
  the wall time per step spent in the controller, in the plant and in the rest of the loop.
* ``ops``: arithmetic operations per control cycle of the four networks (paper section 7).
* ``threads`` (not run by default): what two threads can overlap at ``--split-batch`` robots per
  half (default 512): two controller steps on two Python threads against twice one alone, and a
  controller step on this thread while another thread steps a one-thread plant of the same size,
  against the two alone, added. The figures behind the README's bound on the B = 1024 rate.

The ratios ``observer_step_us / anchor_osc_step_us`` and ``plant_step_us / bare_mj_step_us`` are
taken from figures measured in this run; the JSON's ``machine`` names the library versions and the
CPU (:func:`torch_nnosc._machine.describe`). Compiled kernels are cached (first run of a
configuration compiles for 20-40 s, outside the timings).

    python scripts/bench.py [--json bench.json] [--robot puma560] [--only steps plant loop batch ops]
                            [--batches 1 16 256 1024 4096] [--seconds 10] [--only threads --split-batch 512]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import mujoco
import numpy as np
import torch

from torch_nnosc._io import atomic_write_text
from torch_nnosc._machine import describe
from torch_nnosc.sim.plant import Plant
from torch_nnosc.workflow.build import build_controller, build_trajectory
from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.experiment import Experiment
from torch_nnosc.workflow.logger import TensorBoardLogger

SECTIONS = ("steps", "plant", "loop", "batch", "ops", "threads")
DEFAULT_SECTIONS = ("steps", "plant", "loop", "batch", "ops")


def median_us(fn, calls: int, repeats: int = 7, warmup: int = 20) -> float:
    """Median over ``repeats`` of the mean time per call of ``fn`` [µs]."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(samples)


def machine() -> dict:
    return {
        **describe(),  # versions, CPU model and its vector instruction set (cpu_capability)
    }


# --- steps --------------------------------------------------------------------------------------
def controller_step_call(robot: str, name: str, compile: bool):
    """A zero-argument call of one control step at B = 1 (kernel compiled or loaded here)."""
    cfg = load_config(name, [f"controller.compile={str(compile).lower()}"], robot=robot)
    controller = build_controller(cfg)
    traj, path = build_trajectory(cfg, controller.kinematics)
    target = traj.sample(torch.arange(2000, dtype=torch.float64) * 1e-3)
    rows = [target.row(k, 1) for k in range(2000)]
    q = path.q[:1].clone()
    k = [0]

    def call():
        controller(q, rows[k[0] % 2000])
        k[0] += 1

    call()  # compiles (or loads the cached kernel) outside the timing
    return call


class AnchorOSC:
    """Model-based OSC with MuJoCo's C functions and numpy, the reference a user would write:

        τ = Jᵀ Mx (ẍd + Kv (ẋd − J q̇) + Kp e − J̇ q̇) + qfrc_bias,   Mx = (J M⁻¹ Jᵀ)⁻¹

    with ``q̇`` from a backward difference of the reading, ``M`` from ``mj_fullM``, ``qfrc_bias``
    (Coriolis and gravity) from ``mj_fwdVelocity``, ``J``, ``J̇`` from ``mj_jacSite``/``mj_jacDot``.
    """

    def __init__(self, model: mujoco.MjModel, site: int, dt: float):
        self.m, self.d = model, mujoco.MjData(model)
        self.site, self.dt = site, dt
        n = model.nv
        self.J, self.Jd = np.zeros((6, n)), np.zeros((6, n))
        self.M = np.zeros((n, n))
        self.q_prev = None
        self.Kp = np.array([900.0] * 3 + [100.0] * 3)
        self.Kv = np.array([60.0] * 3 + [20.0] * 3)

    def __call__(self, q: np.ndarray, pd, Rd, vd, ad) -> np.ndarray:
        m, d = self.m, self.d
        qd = np.zeros_like(q) if self.q_prev is None else (q - self.q_prev) / self.dt
        self.q_prev = q.copy()
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_jacSite(m, d, self.J[:3], self.J[3:], self.site)
        mujoco.mj_jacDot(m, d, self.Jd[:3], self.Jd[3:], d.site_xpos[self.site], m.site_bodyid[self.site])
        mujoco.mj_fullM(m, self.M, d.qM) if hasattr(d, "qM") else mujoco.mj_fullM(m, d, self.M)
        R = d.site_xmat[self.site].reshape(3, 3)
        e = np.concatenate([pd - d.site_xpos[self.site], -0.5 * np.cross(Rd, R, axis=0).sum(axis=1)])
        J = self.J
        a = ad + self.Kv * (vd - J @ qd) + self.Kp * e - self.Jd @ qd
        M_inv_JT = np.linalg.solve(self.M, J.T)
        Mx = np.linalg.inv(J @ M_inv_JT)
        return J.T @ (Mx @ a) + d.qfrc_bias


def anchor_step_call(robot: str):
    cfg = load_config("lagrangian", robot=robot)
    plant = Plant(1, robot, control_period=cfg.plant.control_period)
    kin = build_controller(cfg).kinematics
    traj, path = build_trajectory(cfg, kin)
    target = traj.sample(torch.arange(2000, dtype=torch.float64) * 1e-3)
    p, R, v, a = (x.numpy() for x in target)
    osc = AnchorOSC(plant.model, plant.model.site(plant.robot.ee_site).id, cfg.plant.control_period)
    q = path.q[0].numpy().copy()
    k = [0]

    def call():
        i = k[0] % 2000
        osc(q, p[i], R[i], v[i], a[i])
        k[0] += 1

    return call


def section_steps(robot: str, compile: bool, rounds: int = 5) -> dict:
    """Every step is timed in each of ``rounds`` interleaved rounds (so a slow spell of a shared
    machine hits all of them alike); medians over the rounds, ratios per round, then the median."""
    calls = {}
    for name in ("nn_observer", "nn_filtered", "lagrangian"):
        short = name.replace("nn_", "")
        calls[f"{short}_step_us_eager"] = controller_step_call(robot, name, False)
        if compile:
            calls[f"{short}_step_us"] = controller_step_call(robot, name, True)
    if compile:  # the same step with torch's public AOTInductor calls only, and with each internal alone
        for setting, key in (("0", "public"), ("stack", "stack_only"), ("runner", "runner_only")):
            os.environ["TORCH_NNOSC_AOTI_INTERNALS"] = setting
            try:
                calls[f"observer_step_us_{key}"] = controller_step_call(robot, "nn_observer", True)
            finally:
                del os.environ["TORCH_NNOSC_AOTI_INTERNALS"]
    calls["anchor_osc_step_us"] = anchor_step_call(robot)
    samples: dict[str, list[float]] = {key: [] for key in calls}
    for _ in range(rounds):
        for key, call in calls.items():
            samples[key].append(median_us(call, 200, repeats=3))
    out = {key: statistics.median(v) for key, v in samples.items()}
    key = "observer_step_us" if compile else "observer_step_us_eager"
    out["observer_over_anchor"] = statistics.median(
        [o / a for o, a in zip(samples[key], samples["anchor_osc_step_us"], strict=True)]
    )
    if compile:
        out["public_over_internals"] = statistics.median(
            [p / o for p, o in zip(samples["observer_step_us_public"], samples["observer_step_us"], strict=True)]
        )
        print(
            f"  observer compiled, public AOTInductor calls only: {out['observer_step_us_public']:.1f} µs "
            f"({out['public_over_internals']:.2f}x the step with compiled._aoti_internals); with the stack "
            f"codegen alone {out['observer_step_us_stack_only']:.1f} µs, the flat runner alone "
            f"{out['observer_step_us_runner_only']:.1f} µs",
            flush=True,
        )
    out["observer_eager_over_anchor"] = statistics.median(
        [o / a for o, a in zip(samples["observer_step_us_eager"], samples["anchor_osc_step_us"], strict=True)]
    )
    for name in ("observer", "filtered", "lagrangian"):
        print(
            f"  {name}: eager {out[f'{name}_step_us_eager']:.1f} µs"
            + (f", compiled {out[f'{name}_step_us']:.1f} µs" if compile else ""),
            flush=True,
        )
    print(
        f"  anchor OSC (MuJoCo C + numpy): {out['anchor_osc_step_us']:.1f} µs; observer / anchor "
        f"{out['observer_over_anchor']:.2f} (eager {out['observer_eager_over_anchor']:.2f})",
        flush=True,
    )
    out["rounds"] = rounds
    return out


# --- plant --------------------------------------------------------------------------------------
def section_plant(robot: str) -> dict:
    plant = Plant(1, robot, nthread=1)
    home = plant.robot.keyframe("home")
    tau = torch.zeros(1, plant.robot.n_dof, dtype=torch.float64)
    count = [0]

    def step():
        if count[0] % 200 == 0:  # stay near home (zero torque: the arm falls)
            plant.reset(home)
        plant.step(tau)
        count[0] += 1

    plant_us = median_us(step, 1000)
    m = plant.model
    d = mujoco.MjData(m)
    d.qpos[:] = home
    nsub = plant.substeps
    count[0] = 0

    def bare():
        if count[0] % 200 == 0:
            mujoco.mj_resetData(m, d)
            d.qpos[:] = home
        for _ in range(nsub):
            mujoco.mj_step(m, d)
        count[0] += 1

    bare_us = median_us(bare, 1000)
    out = {
        "plant_step_us": plant_us,
        "bare_mj_step_us": bare_us,
        "plant_over_bare": plant_us / bare_us,
        "substeps": nsub,
        "friction_backend": plant.friction_backend,
    }
    print(
        f"  plant step {plant_us:.1f} µs, bare {nsub} x mj_step {bare_us:.1f} µs: ratio {out['plant_over_bare']:.2f}",
        flush=True,
    )
    return out


# --- closed loop ----------------------------------------------------------------------------------
def _timed(obj, name: str, total: list[float]) -> None:
    """Wrap ``obj.name`` (an instance attribute shadowing the method) to add its wall time to ``total[0]``."""
    method = getattr(obj, name)

    def timed(*args):
        t0 = time.perf_counter()
        out = method(*args)
        total[0] += time.perf_counter() - t0
        return out

    setattr(obj, name, timed)


def closed_loop(
    robot: str,
    batch: int,
    dtype: str,
    seconds: float,
    compile: bool,
    split: dict | None = None,
    tensorboard: bool = False,
) -> tuple[float, float]:
    """Wall seconds per simulated second and robot-steps per second of the recorded closed loop;
    with ``split``, also the mean wall time per step of the controller and of the plant [ms]; with
    ``tensorboard``, logging as ``nnosc train`` does (into a temporary folder, closed in the timing)."""
    cfg = load_config(
        "nn_observer",
        [
            f"controller.compile={str(compile).lower()}",
            "logging.tensorboard=false",
            f"run.batch_size={batch}",
            f"run.dtype={dtype}",
        ],
        robot=robot,
    )
    exp = Experiment(cfg)
    exp.run(seconds=0.01)  # compile / load the kernel outside the timing
    controller_s, plant_s = [0.0], [0.0]
    if split is not None:
        _timed(exp.controller, "step_tensor", controller_s)
        _timed(exp.plant, "step", plant_s)
    with tempfile.TemporaryDirectory() as tmp:
        logger = TensorBoardLogger(tmp) if tensorboard else None
        t0 = time.perf_counter()
        rec = exp.run(seconds=seconds, logger=logger)
        if logger is not None:
            logger.close()
        wall = time.perf_counter() - t0
    sim = rec.metrics.seconds
    steps = sim / cfg.plant.control_period
    if split is not None:
        split.update(controller_ms=controller_s[0] / steps * 1e3, plant_ms=plant_s[0] / steps * 1e3)
        split["rest_ms"] = wall / steps * 1e3 - split["controller_ms"] - split["plant_ms"]
    return wall / sim, batch * steps / wall


def section_loop(robot: str, seconds: float, compile: bool) -> dict:
    per_s, _ = closed_loop(robot, 1, "float64", seconds, compile, tensorboard=True)
    print(
        f"  closed loop (plant + observer controller + recording + TensorBoard, B = 1): {per_s:.3f} s wall "
        "per simulated s",
        flush=True,
    )
    return {"closed_loop_wall_per_sim_s": per_s, "seconds": seconds, "compiled": compile, "tensorboard": True}


def section_batch(robot: str, batches: list[int], compile: bool) -> dict:
    out: dict = {}
    for dtype in ("float64", "float32"):
        rows = {}
        for B in batches:
            seconds = min(2.0, max(0.05, 200.0 / B))  # about 200 s of robot time per point
            use_compile = compile  # one kernel per batch size (compiled once, then cached)
            split: dict = {}
            _, rate = closed_loop(robot, B, dtype, seconds, use_compile, split)
            rows[str(B)] = {"robot_steps_per_s": rate, "seconds": seconds, "compiled": use_compile, **split}
            print(
                f"  B = {B:>5} {dtype}: {rate:12,.0f} robot-steps/s ({'compiled' if use_compile else 'eager'}); "
                f"per step: controller {split['controller_ms']:.2f} ms, plant {split['plant_ms']:.2f} ms, "
                f"recording and loop {split['rest_ms']:.2f} ms",
                flush=True,
            )
        out[dtype] = rows
    return {"robot_steps_per_s": out, "plant_threads": "1 below 64 robots, else all CPUs"}


# --- threads ------------------------------------------------------------------------------------
def _half_controller(robot: str, batch: int, compile: bool):
    """A zero-argument controller step at ``batch`` robots (the loop's strict call; compiled unless
    ``--no-compile``)."""
    sets = [f"controller.compile={str(compile).lower()}", f"run.batch_size={batch}"]
    cfg = load_config("nn_observer", sets, robot=robot)
    controller = build_controller(cfg)
    traj, path = build_trajectory(cfg, controller.kinematics)
    rows = [controller._check_target(traj.sample(torch.tensor([k * 1e-3], dtype=torch.float64))) for k in range(50)]
    q = path.q[:1].expand(batch, -1).contiguous()
    k = [0]

    def call():
        controller.step_tensor(q, rows[k[0] % 50])
        k[0] += 1

    call()  # compiles (or loads) outside the timing
    return call


def section_threads(robot: str, batch: int, compile: bool, calls: int = 100, rounds: int = 5) -> dict:
    """Median wall times [ms] over ``rounds`` of ``calls`` each: one controller alone, two on two
    threads, a one-thread plant alone, and the plant on another thread beside a controller."""
    from concurrent.futures import ThreadPoolExecutor

    a, b = _half_controller(robot, batch, compile), _half_controller(robot, batch, compile)
    plant = Plant(batch, robot=robot, nthread=1)
    tau = torch.zeros(batch, plant.robot.n_dof, dtype=torch.float64)
    plant.step(tau)

    def repeat(fn):
        for _ in range(calls):
            fn()

    def step_plant():
        plant.step(tau)

    times: dict[str, list[float]] = {k: [] for k in ("one", "two_threads", "plant", "plant_beside")}
    with ThreadPoolExecutor(2) as pool:
        for _ in range(rounds):
            for key, work in (
                ("one", lambda: repeat(a)),
                ("two_threads", lambda: [f.result() for f in (pool.submit(repeat, a), pool.submit(repeat, b))]),
                ("plant", lambda: repeat(step_plant)),
                ("plant_beside", lambda: [pool.submit(repeat, step_plant), repeat(a)][0].result()),
            ):
                t0 = time.perf_counter()
                work()
                times[key].append((time.perf_counter() - t0) / calls * 1e3)
    med = {k: statistics.median(v) for k, v in times.items()}
    out = {
        "threads_batch": batch,
        "controller_ms": med["one"],
        "two_controllers_two_threads_ms": med["two_threads"],
        "controller_thread_speedup": 2 * med["one"] / med["two_threads"],
        "plant_one_thread_ms": med["plant"],
        "plant_beside_controller_ms": med["plant_beside"],
        "plant_controller_overlap": (med["one"] + med["plant"]) / med["plant_beside"],
    }
    print(
        f"  B = {batch}: controller {med['one']:.2f} ms; two on two threads {med['two_threads']:.2f} ms "
        f"(speedup {out['controller_thread_speedup']:.2f}); one-thread plant {med['plant']:.2f} ms, beside a "
        f"controller {med['plant_beside']:.2f} ms ({out['plant_controller_overlap']:.2f}x faster than the two "
        "alone, added)",
        flush=True,
    )
    return out


# --- operation count ----------------------------------------------------------------------------
def operations_per_cycle(n_dof: int = 6, n_hidden: int = 10, m: int = 6) -> dict[str, int]:
    """Arithmetic operations (additions, multiplications, one per exp/division) of one control
    cycle of the four networks: forward passes, the eight updates of eqs. (71)-(78) with their
    Euler step and norm checks, and F = M̂F* + B̂ẋr + ĝ + τ̂ (for comparison with section 7).

    Per network with N1 inputs, N2 hidden nodes and P outputs: Vᵀz 2·N1·N2; sigmoid and σ' 7·N2;
    output 2·N2·P; Ẇ (outer product, leakage, gain) 4·N2·P; back-propagated Wᵀ-sum 2·N2·P; V̇
    4·N1·N2 + N2; Euler steps 2·(N2·P + N1·N2); norms 2·(N2·P + N1·N2); plus 36 for ``s yᵀ`` of
    the matrix networks.
    """
    n_q = 1 + 2 * n_dof
    nets = {"M": (n_q, m * m), "B": (n_q + m, m * m), "g": (n_q, m), "tau": (n_q + n_dof, m)}
    out = {}
    for name, (N1, P) in nets.items():
        N2 = n_hidden
        ops = 2 * N1 * N2 + 7 * N2 + 2 * N2 * P + 4 * N2 * P + 2 * N2 * P + 4 * N1 * N2 + N2
        ops += 4 * (N2 * P + N1 * N2)
        if m * m == P:
            ops += m * m
        out[name] = ops
    out["force"] = 2 * (2 * m * m) + 3 * m
    out["total"] = sum(out.values())
    return out


def section_ops() -> dict:
    ops = operations_per_cycle()
    by_hidden = {h: operations_per_cycle(n_hidden=h)["total"] for h in (10, 50, 100, 108)}
    print(f"  operations per cycle (N2 = 10): {ops['total']:,} (paper, section 7: ~163,800); by N2: {by_hidden}")
    return {"operations_per_cycle": ops, "operations_by_hidden": by_hidden, "paper_operations": 163800}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--robot", default="puma560")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(DEFAULT_SECTIONS))
    ap.add_argument("--split-batch", type=int, default=512, help="robots per half in the threads section")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of the closed-loop timing")
    ap.add_argument("--no-compile", action="store_true", help="eager only (no AOTInductor kernels)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    compile = not args.no_compile
    result: dict = {
        "machine": machine(),
        "robot": args.robot,
        "command": "python scripts/bench.py " + " ".join(os.sys.argv[1:]),
    }
    for name in args.only:
        print(f"[{name}]", flush=True)
        if name == "steps":
            result.update(section_steps(args.robot, compile))
        elif name == "plant":
            result.update(section_plant(args.robot))
        elif name == "loop":
            result.update(section_loop(args.robot, args.seconds, compile))
        elif name == "batch":
            result.update(section_batch(args.robot, args.batches, compile))
        elif name == "threads":
            result.update(section_threads(args.robot, args.split_batch, compile))
        else:
            result.update(section_ops())
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
