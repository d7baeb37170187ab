"""The "any arm" table of docs/robots.md: ``nnosc compare --robot FILE --passes 2 --seconds 20`` on
four published arms the library was not tuned on, each given only the sidecar keys its file lacks.

    python scripts/any_arm_table.py --shared ../shared/robots --wheel example_robot_data-*.whl --out /tmp/any

The wheel is PyPI's ``example-robot-data`` (``pip download example-robot-data --no-deps``); its two
URDFs are extracted into ``--out`` with their sidecars. Prints the table (markdown) and writes
``--out/any_arm.json`` with every run's metrics and wall time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import zipfile
from pathlib import Path

# the sidecar of each file: only what it lacks (docs/robots.md, "What your file lacks")
URDF_SIDECARS = {
    "ur10_robot.urdf": "home: [0, -1.571, 1.571, -1.571, -1.571, 0]\n",
    "panda.urdf": (
        "lock: {panda_finger_joint1: 0.04, panda_finger_joint2: 0.04}\n"
        "ee: panda_hand\n"
        "home: [0, -0.785, 0, -2.356, 0, 1.571, 0.785]\n"
    ),
}
MJCF = ("ur10e.xml", "xarm7_nohand.xml")


def _urdfs(wheel: Path, out: Path) -> list[Path]:
    paths = []
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            base = Path(name).name
            if base in URDF_SIDECARS and "/urdf/" in name:
                target = out / base
                target.write_bytes(z.read(name))
                target.with_name(target.stem + ".nnosc.yaml").write_text(URDF_SIDECARS[base])
                paths.append(target)
    return paths


def _compare(model: Path, out: Path) -> dict:
    json_path = out / f"{model.stem}.json"
    cmd = ["nnosc", "compare", "--robot", str(model), "--passes", "2", "--seconds", "20", "--quiet"]
    cmd += ["--json", str(json_path), "--overwrite"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (out / f"{model.stem}.log").write_text(proc.stdout + proc.stderr)
    result = json.loads(json_path.read_text()) if json_path.is_file() else {"controllers": {}}
    return {"model": model.name, "exit": proc.returncode, "wall_s": wall, "result": result}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, required=True, help="the folder holding ur10e.xml and xarm7_nohand.xml")
    ap.add_argument("--wheel", type=Path, required=True, help="example-robot-data's wheel")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--only", nargs="*", help="file names to run (default: all four)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    models = [args.shared / m for m in MJCF] + _urdfs(args.wheel, args.out)
    if args.only:
        models = [m for m in models if m.name in args.only]
    rows = []
    for model in models:
        print(f"running {model.name} ...", file=sys.stderr, flush=True)
        rows.append(_compare(model, args.out))
        (args.out / "any_arm.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
    print("| arm | controller | max ‖e_pos‖ mm | max ‖e_ori‖ deg | saturated % | status | wall s |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        for name, r in row["result"].get("controllers", {}).items():
            sat = 100 * float(r.get("saturation_fraction") or (r.get("measured") or {}).get("saturation_fraction") or 0)
            print(
                f"| {row['model']} | {name} | {r['max_pos_mm']:.2f} | {r['max_ori_deg']:.3f} | {sat:.2f} | "
                f"{r['status']} | {row['wall_s']:.0f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
