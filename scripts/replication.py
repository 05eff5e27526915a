"""Table 1's verdicts from two runs of notebook 00 on different seeds, side by side: how stable a verdict is.

    python -m vlaos_core reproduce --profile quick --notebooks 00 --seeds 3,4,5
    python scripts/replication.py figures/quick figures/quick-seeds345

reads each folder's table1_runs.csv (the records table notebook 00 writes), writes replication.csv (every
comparison's difference, interval and verdict in both, and whether the verdicts agree) and replication.md (the
same as a table, with the share that agrees) into the second folder, and prints the table.
"""
import argparse
import sys
from pathlib import Path

import pandas as pd

from vlaos_core.atomic import atomic_write_text
from vlaos_core.report.plots import table1_agreement


def markdown(agreement: pd.DataFrame, first: Path, second: Path) -> str:
    def cell(row, name):
        return (f"{row[f'{name}_diff_pp']:+.1f} [{row[f'{name}_low_pp']:+.1f}, {row[f'{name}_high_pp']:+.1f}]: "
                f"{row[f'{name}_verdict']}")

    same = int(agreement["same_verdict"].sum())
    lines = [f"Table 1's comparisons in `{first.name}` and its replication `{second.name}` (points, 95% interval "
             f"with the seeds as units): {same} of {len(agreement)} verdicts agree.", "",
             f"| comparison | suite | {first.name} | {second.name} | same verdict |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {r['comparison']} | {r['suite']} | {cell(r, 'first')} | {cell(r, 'replication')} | "
              f"{'yes' if r['same_verdict'] else 'no'} |" for _, r in agreement.iterrows()]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("first", type=Path, help="figures folder of the first run, e.g. figures/quick")
    p.add_argument("replication", type=Path, help="figures folder of the replication, e.g. figures/quick-seeds345")
    args = p.parse_args(argv)
    tables = []
    for folder in (args.first, args.replication):
        path = folder / "table1_runs.csv"
        if not path.is_file():
            print(f"error: {path} does not exist; expected a figures folder notebook 00 has written", file=sys.stderr)
            return 2
        tables.append(pd.read_csv(path))
    agreement = table1_agreement(*tables)
    atomic_write_text(args.replication / "replication.csv", agreement.to_csv(index=False))
    text = markdown(agreement, args.first, args.replication)
    atomic_write_text(args.replication / "replication.md", text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
