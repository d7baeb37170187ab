"""Warm-up training: a thin wrapper over ``nnosc train`` (same options).

python scripts/train.py [--robot R] [--config FILE|PRESET] [--out DIR] [--set KEY=VALUE]... [--resume]
"""

import sys

from torch_nnosc.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["train", *sys.argv[1:]]))
