"""Does a front's command, asked at another horizon, deliver what it asks? (a probe, not a test)

For each checkpoint folder, every command of its saved front is asked its own desired return at
its own horizon plus each offset of --offsets (in environment steps, horizons below one dropped),
one greedy rollout each (seed 0, in lock-step over --envs environments). Printed per folder, and
summed: how many commands are delivered (fidelity's test, on the saved commands' ranges) as asked
and at one offset or more; and of the commands whose first objective is above 0 (the lander's
landing commands), how many land (first objective above 0) and are delivered, as asked and at some
offset. The settling search (`agent.evaluation.nearby_horizons`, `settle_horizons`) tries these
horizons in order until one is taken; this asks them all.

    .venv/bin/python bench/horizon_probe.py --offsets=-40:40:4 DIR/s0 ... DIR/s9
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def parse_offsets(text: str) -> list[int]:
    """ "-40:40:4" (first:last:step, both ends included) or a comma list; 0 is always asked."""
    if ":" in text:
        first, last, step = (int(v) for v in text.split(":"))
        if step <= 0:
            raise argparse.ArgumentTypeError("the step of --offsets must be positive")
        values = list(range(first, last + 1, step))
    else:
        values = [int(v) for v in text.split(",") if v]
    return sorted(set(values) | {0})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--offsets", type=parse_offsets, default=parse_offsets("-20:20:2"))
    parser.add_argument("--envs", type=int, default=8, help="environments stepped in lock-step")
    args = parser.parse_args(argv)

    from agent.checkpoint import load_checkpoint
    from agent.evaluation import FIDELITY_TOLERANCE, evaluate_commands, objective_range, worst_shortfalls

    offsets = args.offsets
    asked = offsets.index(0)
    totals = np.zeros(7, dtype=int)
    print(
        "| checkpoint | commands | delivered as asked | at some offset | landing commands | land as asked | "
        "land at some offset | delivered landing at some offset |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for folder in args.checkpoints:
        checkpoint = load_checkpoint(folder)
        points = checkpoint.front.points
        desired = np.array([p.desired_return for p in points], dtype=np.float64).reshape(len(points), -1)
        # (command, offset) pairs asked; a horizon below one step is not asked and counts as neither
        jobs = [(i, j) for i, p in enumerate(points) for j, d in enumerate(offsets) if p.desired_horizon + d >= 1.0]
        envs = [checkpoint.make_env() for _ in range(max(1, args.envs))]
        try:
            outcomes = evaluate_commands(
                checkpoint.policy, envs, [(desired[i], points[i].desired_horizon + offsets[j]) for i, j in jobs], [0]
            )
        finally:
            for env in envs:
                env.close()
        delivered = np.zeros((len(points), len(offsets)), dtype=bool)
        lands = np.zeros_like(delivered)
        achieved = np.array([o.achieved_return for o in outcomes], dtype=np.float64).reshape(len(jobs), -1)
        rows, cols = np.array(jobs, dtype=int).reshape(-1, 2).T
        # fidelity's test on the saved commands' own ranges, as `pcn eval` judges them
        worst = worst_shortfalls(desired[rows], achieved, objective_range(desired))
        delivered[rows, cols] = worst <= FIDELITY_TOLERANCE
        lands[rows, cols] = achieved[:, 0] > 0
        landing = desired[:, 0] > 0
        row = np.array(
            [
                len(points),
                delivered[:, asked].sum(),
                delivered.any(axis=1).sum(),
                landing.sum(),
                lands[landing, asked].sum(),
                lands[landing].any(axis=1).sum(),
                (delivered & lands)[landing].any(axis=1).sum(),
            ]
        )
        totals += row
        print(f"| {folder.name} | " + " | ".join(str(v) for v in row) + " |", flush=True)
    print(
        f"\nin all: {totals[1]} of {totals[0]} commands delivered as asked, {totals[2]} at some offset; "
        f"{totals[3]} landing commands, {totals[4]} land as asked, {totals[5]} at some offset, "
        f"{totals[6]} delivered landing at some offset"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
