"""Why CCDST fronts swing: replay each non-dominated buffer episode next to the greedy rollout.

Trains this PCN on ccdst-v0 with the preset (plus any `--front-fraction`, and without `keep_best`, so
the network replayed is the one that learned from the final buffer), then, for every
non-dominated episode in the buffer (the commands evaluation asks for), prints the episode's stored
actions, the greedy policy's actions for its return and length, the largest difference between
them, and what each achieved. A command whose rollout takes more steps than its episode fell off the
edge described in docs/results.md ("CCDST ablations"). Last, the front is evaluated the way
morl-baselines' PCN evaluates itself: the top 10, 30 and 100 episodes of the buffer by dominating
score (near-front dominated returns included) as commands.

    .venv/bin/python bench/ccdst_replay.py --steps 100000 --seed 2 --previous-preset
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--front-fraction", type=float, default=0.0)
    parser.add_argument(
        "--previous-preset",
        action="store_true",
        help="the tanh head on clipped targets the diagnosis in docs/results.md was measured with",
    )
    args = parser.parse_args(argv)

    from agent.config import preset_config
    from agent.evaluation import evaluate_commands
    from agent.pcn import PCNTrainer
    from agent.rollout import rollout

    config = preset_config(
        "ccdst-v0",
        total_timesteps=args.steps,
        seed=args.seed,
        eval_every=0,
        front_fraction=args.front_fraction,
        keep_best=False,  # the last network against the last buffer: what the replay diagnoses
        **({"tanh_output": True, "clip_targets": True} if args.previous_preset else {}),
    )
    trainer = PCNTrainer(config)
    result = trainer.train()
    print(f"trained {result.steps} steps, hypervolume / true {result.metrics['hypervolume_ratio']:.3f}")
    longer = 0
    episodes = sorted(trainer.buffer.non_dominated(), key=lambda e: e.length)
    for episode in episodes:
        records = list(rollout(trainer.policy, trainer.eval_env, episode.episode_return, float(episode.length), seed=0))
        greedy = np.array([float(r.action[0]) for r in records])
        stored = episode.actions.reshape(-1).astype(np.float64)
        shared = min(len(greedy), len(stored))
        gap = float(np.max(np.abs(greedy[:shared] - stored[:shared])))
        achieved = records[-1].accrued_return
        longer += len(records) > episode.length
        print(
            f"command {np.round(episode.episode_return, 4).tolist()} in {episode.length}: "
            f"stored {np.round(stored, 5).tolist()} greedy {np.round(greedy, 5).tolist()} "
            f"(largest gap {gap:.1e}) -> {np.round(achieved, 4).tolist()} in {len(records)}"
        )
    print(f"{longer} of {len(episodes)} commands took more steps than their episode")
    # top(n) is a prefix of top(100) (sorted by score), so each command is rolled out once
    top = trainer.buffer.top(100)
    points = evaluate_commands(
        trainer.policy, trainer.eval_env, [(e.episode_return, float(e.length)) for e in top], [0]
    )
    for count in (10, 30, 100):
        metrics = trainer.scorer.score(points[:count])
        print(
            f"top {count} episodes by dominating score as commands: hypervolume / true "
            f"{metrics['hypervolume_ratio']:.3f}, fidelity {metrics['fidelity']:.2f}"
        )
    trainer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
