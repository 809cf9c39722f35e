"""Fidelity of every result file that asked commands: per environment and algorithm, the median
(and range) over seeds of the share of commands delivered within 5% of each objective's range and
of the mean worst shortfall, computed from the files' own desired and achieved returns.

Result files written before fidelity was an indicator hold the commands and the achieved returns,
so this scores them without re-running anything; newer files carry the same figure in `metrics`.

    .venv/bin/python bench/fidelity_table.py [--data docs/results/data]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("docs/results/data"))
    args = parser.parse_args(argv)

    from agent.evaluation import fidelity
    from agent.results import ALGORITHM_LABELS, read_results

    rows: dict[tuple[str, str], list[tuple[int, float, float]]] = defaultdict(list)
    for _, result in read_results(args.data):
        commanded = [p for p in result.points if p.desired_return is not None]
        if not commanded:
            continue  # weight-conditioned (CAPQL, PGMORL): asked no command
        desired = np.array([p.desired_return for p in commanded], dtype=np.float64)
        achieved = np.array([p.achieved_return for p in commanded], dtype=np.float64)
        score = fidelity(desired, achieved)
        rows[(result.env, result.algorithm)].append((result.seed, score["fidelity"], score["mean_shortfall"]))
    print("| environment | algorithm | seeds | commands delivered (median, range) | mean shortfall (median) |")
    print("| --- | --- | --- | --- | --- |")
    for (env, algorithm), values in sorted(rows.items()):
        seeds = sorted(s for s, _, _ in values)
        delivered = np.array([f for _, f, _ in values])
        shortfall = np.array([m for _, _, m in values])
        label = ALGORITHM_LABELS.get(algorithm, algorithm)
        print(
            f"| {env} | {label} | {len(seeds)} ({seeds[0]}-{seeds[-1]}) | {np.median(delivered):.2f} "
            f"({delivered.min():.2f}-{delivered.max():.2f}) | {np.median(shortfall):.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
