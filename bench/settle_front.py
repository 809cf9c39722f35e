"""Settling saved fronts on what the policy delivers (a probe, not a test).

For each checkpoint folder: its front's commands rolled out as saved (the buffer's commands, the
fidelity `pcn eval` reports), then settled with each count of --rounds
(`agent.evaluation.settle_commands`, as `pcn eval --settle N` and `settle_rounds` do): fidelity,
hypervolume, expected utility, how many outcomes have a first objective above 0 (the lander's
landings), how many of the saved commands' desired returns the settled front still delivers (its
own trade-offs kept) and the environment steps the settling took; then the medians over the folders.
With --horizons, each count of nearby horizons tried first ("20h+32": 20 horizons, then 32 rounds).

    .venv/bin/python bench/settle_front.py --rounds 4,8,16 checkpoints/lunar-lander /tmp/exp/settle/lander-s*
    .venv/bin/python bench/settle_front.py --rounds 32 --horizons 0,10,20 /tmp/exp/settle/lander-s*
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
    parser.add_argument(
        "--horizons", default="0", help="nearby horizons tried first (settle_horizons), each with every --rounds"
    )
    parser.add_argument(
        "--envs", type=int, default=8, help="environments stepped in lock-step (the same rollouts as on one)"
    )
    args = parser.parse_args(argv)

    import agent.envs as envs
    from agent.checkpoint import load_checkpoint
    from agent.evaluation import FIDELITY_TOLERANCE, Scorer, evaluate_commands, settle_commands, worst_shortfalls

    counts = [int(r) for r in args.rounds.split(",") if r]
    horizon_counts = [int(h) for h in args.horizons.split(",") if h]

    def label_of(rounds: int, horizons: int) -> str:
        return f"{rounds}" if not horizons else f"{horizons}h+{rounds}"

    columns: dict[str, list[float]] = {}
    print(
        "| checkpoint | rounds | fidelity | hypervolume | expected utility | first objective > 0 "
        "| saved trade-offs delivered | settling steps |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for folder in args.checkpoints:
        checkpoint = load_checkpoint(folder)
        meta = checkpoint.meta
        weights = meta.config.get("num_eval_weights", 50)
        scorer = Scorer(np.array(meta.ref_point), weights, envs.known_front(meta.env.id))
        commands = [(np.array(p.desired_return), p.desired_horizon) for p in checkpoint.front.points]
        env = [checkpoint.make_env() for _ in range(max(1, args.envs))]
        points = evaluate_commands(checkpoint.policy, env, commands, [0])
        rows = [("as saved", points, 0)]
        for horizons in horizon_counts:
            for rounds in counts:
                _, settled, spent = settle_commands(
                    checkpoint.policy,
                    env,
                    commands,
                    points,
                    lambda _: [0],
                    rounds,
                    ref_point=scorer.ref_point,
                    horizons=horizons,
                )
                rows.append((label_of(rounds, horizons), settled, spent))
        for each in env:
            each.close()
        for label, front, spent in rows:
            metrics = scorer.score(front)
            positive = sum(p.achieved_return[0] > 0 for p in front)
            # the saved commands' own desired returns the settled outcomes still deliver (their ranges)
            kept = int(
                np.sum(
                    worst_shortfalls(
                        np.array([c for c, _ in commands], dtype=np.float64),
                        np.array([p.achieved_return for p in front], dtype=np.float64),
                    )
                    <= FIDELITY_TOLERANCE
                )
            )
            print(
                f"| {folder.name} | {label} | {metrics['fidelity']:.2f} | {metrics['hypervolume']:.4g} | "
                f"{metrics['expected_utility']:.1f} | {positive} | {kept} of {len(front)} | {spent} |",
                flush=True,
            )
            for name, value in (
                ("fidelity", metrics["fidelity"]),
                ("hypervolume", metrics["hypervolume"]),
                ("expected utility", metrics["expected_utility"]),
                ("landings", positive),
                ("kept", kept),
                ("steps", spent),
            ):
                columns.setdefault(f"{label} {name}", []).append(value)
    print()
    for label in ["as saved", *(label_of(r, h) for h in horizon_counts for r in counts)]:
        fid, hv = columns[f"{label} fidelity"], columns[f"{label} hypervolume"]
        print(
            f"{label:>9}: median fidelity {statistics.median(fid):.2f} (min {min(fid):.2f}, max {max(fid):.2f}), "
            f"median hypervolume {statistics.median(hv):.4g}, median expected utility "
            f"{statistics.median(columns[f'{label} expected utility']):.1f}, first objective > 0 "
            f"{sum(columns[f'{label} landings'])} in all, saved trade-offs delivered {sum(columns[f'{label} kept'])} "
            f"in all, median settling steps {statistics.median(columns[f'{label} steps']):.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
