"""What the command features cost: gradient steps and acting passes, with and without them.

Builds the lander preset's trainer (the quantised bins head, hidden 256, batch 256) with
`command_features` 0 (the thesis's linear command embedding) and each count of --features, fills
each one's buffer with the same warm-up episodes, then times, in alternating rounds so a change in
the machine's load falls on all of them: `--updates` gradient steps (`PCNTrainer.update`, what
training spends its time on besides the environment) and `--acts` greedy acting passes on 64 rows
(the collection's lock-step batch). Prints the median of `--rounds` rounds per contender and its
ratio to the linear embedding's. One torch thread, as training runs.

    .venv/bin/python bench/command_features_cost.py --features 32,128 --rounds 5
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ENV_ID = "mo-lunar-lander-continuous-deterministic-v0"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--features", default="32,128", help="command feature counts to time beside 0")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--updates", type=int, default=500, help="gradient steps per round")
    parser.add_argument("--acts", type=int, default=2000, help="acting passes per round")
    args = parser.parse_args(argv)

    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    torch.set_num_threads(1)
    counts = [0, *(int(c) for c in args.features.split(",") if c)]
    trainers = {}
    for count in counts:
        config = preset_config(ENV_ID, seed=0, command_features=count)
        trainer = PCNTrainer(config)
        trainer.collect(config.num_er_episodes, commands=None)  # the same seed: the same warm-up episodes
        if count:
            trainer._fix_command_statistics()
        trainers[count] = trainer
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 8)).astype(np.float32)
    returns = rng.uniform([-100, 0, -50, -20], [100, 200, 0, 0], size=(64, 4)).astype(np.float32)
    horizons = rng.uniform(1, 1000, size=64).astype(np.float32)
    times: dict[int, dict[str, list[float]]] = {c: {"update": [], "act": []} for c in counts}
    for _ in range(args.rounds):
        for count, trainer in trainers.items():
            start = time.perf_counter()
            for _ in range(args.updates):
                trainer.update()
            times[count]["update"].append((time.perf_counter() - start) / args.updates)
            start = time.perf_counter()
            for _ in range(args.acts):
                trainer.policy.act(obs, returns, horizons)
            times[count]["act"].append((time.perf_counter() - start) / args.acts)
    base = {kind: statistics.median(times[0][kind]) for kind in ("update", "act")}
    print(f"{ENV_ID} preset, one torch thread, median of {args.rounds} rounds")
    print("command_features  gradient step (ms)  ratio  acting pass, 64 rows (ms)  ratio")
    for count in counts:
        update, act = (statistics.median(times[count][kind]) for kind in ("update", "act"))
        update_ratio, act_ratio = update / base["update"], act / base["act"]
        print(f"{count:>16}  {update * 1e3:>18.3f}  {update_ratio:>5.2f}  {act * 1e3:>25.3f}  {act_ratio:>5.2f}")
    for trainer in trainers.values():
        trainer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
