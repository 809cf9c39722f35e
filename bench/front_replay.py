"""Can the network replay its own front? Teacher-forced agreement on the front's episodes, before
and after polishing (a probe, not a test).

Trains this PCN with the environment's preset (without `keep_best`, so the final network and the
final buffer belong together), then for every non-dominated episode of the buffer feeds the
network the episode's own states, returns-to-go and horizons and counts the steps at which its
greedy action equals the stored one on every action dimension (exactly, for the quantised bins
head; within --tolerance otherwise), and the first step at which it does not. Then polishes
(`PCNTrainer.update(polish=True)`, the steps `polish_updates` takes before each evaluation) up to
each count of --polish and measures again, with the fidelity of a greedy evaluation each time.

    .venv/bin/python bench/front_replay.py --env mo-lunar-lander-continuous-deterministic-v0 --seed 11 \\
        --steps 300000 --polish 1000,3000,6000

`--polish-lr` polishes at another learning rate than training's (does the front fit at all, given
steps enough?).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

if TYPE_CHECKING:
    from agent.pcn import PCNTrainer


def agreement(trainer: PCNTrainer, tolerance: float) -> tuple[list[float], list[int], list[int], list[float]]:
    """Per front episode: the share of steps whose greedy action is the stored one, the first step
    where it is not (the length if none), the length and the training loss on its steps."""
    model = trainer.acting_model
    shares, firsts, lengths, losses = [], [], [], []
    for episode in trainer.buffer.non_dominated():
        length = episode.length
        horizons = torch.arange(length, 0, -1, dtype=torch.float32).reshape(-1, 1)
        with torch.no_grad():
            output = model(torch.from_numpy(episode.observations), torch.from_numpy(episode.returns_to_go), horizons)
            greedy = model.greedy(output).numpy().reshape(length, -1)
            losses.append(float(model.loss(output, torch.from_numpy(episode.actions))))
        same = np.all(np.abs(greedy - episode.actions.reshape(length, -1)) <= tolerance, axis=1)
        shares.append(float(same.mean()))
        firsts.append(length if same.all() else int(np.argmin(same)))
        lengths.append(length)
    return shares, firsts, lengths, losses


def report(tag: str, trainer: PCNTrainer, tolerance: float) -> None:
    shares, firsts, lengths, losses = agreement(trainer, tolerance)
    longest = int(np.argmax(lengths))
    metrics, _ = trainer.evaluate()
    at_start = sum(first == 0 for first in firsts)
    print(
        f"{tag:>14}: {len(shares)} front episodes ({min(lengths)}-{max(lengths)} steps); steps agreeing "
        f"median {statistics.median(shares):.3f}, min {min(shares):.3f}, max {max(shares):.3f}; "
        f"first mismatch at step 0 on {at_start}; whole episode replayed on "
        f"{sum(first == length for first, length in zip(firsts, lengths, strict=True))}; "
        f"loss median {statistics.median(losses):.3f}, on the longest {losses[longest]:.3f}; "
        f"fidelity {metrics['fidelity']:.2f}, hypervolume {metrics['hypervolume']:.4g}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--polish", default="1000,3000,6000", help="cumulative polishing step counts")
    parser.add_argument("--tolerance", type=float, default=1e-5, help="per action dimension")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a PCNConfig field")
    parser.add_argument("--polish-lr", type=float, help="the learning rate while polishing (default: training's)")
    args = parser.parse_args(argv)

    from agent.compare import parse_pcn_overrides
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    overrides = {"keep_best": False, **parse_pcn_overrides(args.set)}
    config = preset_config(args.env, seed=args.seed, total_timesteps=args.steps, **overrides)
    trainer = PCNTrainer(config)
    start = time.perf_counter()
    trainer.train()
    # the reports' evaluations must not polish on their own: the counts below are the only polishing
    trainer.config = dataclasses.replace(trainer.config, polish_updates=0)
    seconds = time.perf_counter() - start
    spec = trainer.acting_model.spec
    if spec.action_head == "bins":
        print(f"(a uniform guess over {spec.action_bins} bins has a cross-entropy of {np.log(spec.action_bins):.3f})")
    print(f"{args.env}, seed {args.seed}: trained {trainer.global_step} steps in {seconds:.0f} s", flush=True)
    report("trained", trainer, args.tolerance)
    if args.polish_lr is not None:
        trainer.optimizer.lr = args.polish_lr
        print(f"polishing at a learning rate of {args.polish_lr:g} (training's: {config.learning_rate:g})")
    done = 0
    for count in sorted(int(c) for c in args.polish.split(",") if c):
        for _ in range(count - done):
            trainer.update(polish=True)
        done = count
        report(f"polished {count}", trainer, args.tolerance)
    trainer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
