"""Settling saved fronts on what the policy delivers (a probe, not a test).

For each checkpoint folder: its front's commands rolled out as saved (the buffer's commands, the
fidelity `pcn eval` reports), then settled with each count of --rounds
(`agent.evaluation.settle_commands`, as `pcn eval --settle N` and `settle_rounds` do): fidelity,
hypervolume, expected utility, how many outcomes have a first objective above 0 (the lander's
landings) and the environment steps the settling took; then the medians over the folders.

    .venv/bin/python bench/settle_front.py --rounds 4,8,16 checkpoints/lunar-lander /tmp/exp/settle/lander-s*
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--rounds", default="4,8,16", help="settling rounds to compare")
    args = parser.parse_args(argv)

    import agent.envs as envs
    from agent.checkpoint import load_checkpoint
    from agent.evaluation import Scorer, evaluate_commands, settle_commands

    counts = [int(r) for r in args.rounds.split(",") if r]
    columns: dict[str, list[float]] = {}
    print("| checkpoint | rounds | fidelity | hypervolume | expected utility | first objective > 0 | settling steps |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for folder in args.checkpoints:
        checkpoint = load_checkpoint(folder)
        meta = checkpoint.meta
        weights = meta.config.get("num_eval_weights", 50)
        scorer = Scorer(np.array(meta.ref_point), weights, envs.known_front(meta.env.id))
        commands = [(np.array(p.desired_return), p.desired_horizon) for p in checkpoint.front.points]
        env = checkpoint.make_env()
        points = evaluate_commands(checkpoint.policy, env, commands, [0])
        rows = [("as saved", points, 0)]
        for rounds in counts:
            _, settled, spent = settle_commands(
                checkpoint.policy, env, commands, points, lambda _: [0], rounds, ref_point=scorer.ref_point
            )
            rows.append((f"{rounds}", settled, spent))
        env.close()
        for label, front, spent in rows:
            metrics = scorer.score(front)
            positive = sum(p.achieved_return[0] > 0 for p in front)
            print(
                f"| {folder.name} | {label} | {metrics['fidelity']:.2f} | {metrics['hypervolume']:.4g} | "
                f"{metrics['expected_utility']:.1f} | {positive} | {spent} |",
                flush=True,
            )
            for name, value in (("fidelity", metrics["fidelity"]), ("hypervolume", metrics["hypervolume"])):
                columns.setdefault(f"{label} {name}", []).append(value)
    print()
    for label in ["as saved", *map(str, counts)]:
        fid, hv = columns[f"{label} fidelity"], columns[f"{label} hypervolume"]
        print(
            f"{label:>9}: median fidelity {statistics.median(fid):.2f} (min {min(fid):.2f}, max {max(fid):.2f}), "
            f"median hypervolume {statistics.median(hv):.4g}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
