"""The paper's experiment for all three controllers: Table 1 beside the paper's figures.

A thin wrapper over ``nnosc compare`` (torch_nnosc.workflow.experiment.run_table1), same options:

    python scripts/table1.py [--robot puma560|ur5e|panda|PATH] [--passes 5] [--seconds 60] [--json table1.json]
                             [--shape circle] [--size 0.075] [--period 2] [--offset X Y Z]
                             [--payload KG] [--payload-at S] [--controllers ...]
"""

import sys

from torch_nnosc.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["compare", *sys.argv[1:]]))
