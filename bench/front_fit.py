"""Can a network of this shape memorise the lander's front at all, and with which command embedding?

Trains this PCN with the environment's preset (without `keep_best`, so the final buffer is the one
training ended with), then fits fresh networks of the preset's shape to that buffer's front, one
per command embedding: the thesis's linear one (`--features 0`) and random Fourier features
(`command_features` N at `command_feature_scale` S, standardised by the buffer's commands). Each is
trained by Adam on batches of the front episodes' steps alone, or with `--mixed` a quarter of each
batch from the front and the rest from the whole buffer (as the preset's `front_fraction` 0.25
samples), and scored on the front by teacher forcing: the share of each front episode's steps on
which the greedy head picks the stored bin on every action dimension, how many episodes it already
misses at step 0 (all start from one state) and how many it would replay whole.

    .venv/bin/python bench/front_fit.py --seed 11 --steps 300000 --variants 0,128x1,128x3,128x10 \\
        --updates 1000,3000,10000 [--mixed]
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
    from agent.buffer import Episode
    from agent.model import PCNModel

ENV_ID = "mo-lunar-lander-continuous-deterministic-v0"


def flatten(episodes: list[Episode]) -> tuple[np.ndarray, ...]:
    """Observations, actions, returns-to-go and horizons of every step of `episodes`."""
    horizons = [np.arange(e.length, 0, -1, dtype=np.float32) for e in episodes]
    return (
        np.concatenate([e.observations for e in episodes]),
        np.concatenate([e.actions.reshape(e.length, -1) for e in episodes]),
        np.concatenate([e.returns_to_go for e in episodes]),
        np.concatenate(horizons).reshape(-1, 1),
    )


def score(model: PCNModel, front: list[Episode], data: tuple[torch.Tensor, ...]) -> str:
    observations, actions, returns, horizons = data
    with torch.no_grad():
        output = model(observations, returns, horizons)
        same = (model.greedy(output) == actions).all(dim=1).numpy()
        loss = float(model.loss(output, actions))
    shares, at_start, whole, offset = [], 0, 0, 0
    for episode in front:
        steps = same[offset : offset + episode.length]
        offset += episode.length
        shares.append(float(steps.mean()))
        at_start += int(not steps[0])
        whole += int(steps.all())
    return (
        f"steps agreeing median {statistics.median(shares):.3f} (mean {np.mean(shares):.3f}); missed at step 0 "
        f"{at_start} of {len(front)}; replayed whole {whole}; front cross-entropy {loss:.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--variants", default="0,128x3,128x10", help="N or NxS: command features N at scale S")
    parser.add_argument("--updates", default="1000,3000,10000", help="cumulative Adam steps to score at")
    parser.add_argument("--mixed", action="store_true", help="a quarter of a batch from the front")
    args = parser.parse_args(argv)

    from agent.config import preset_config
    from agent.model import PCNModel
    from agent.pcn import PCNTrainer

    torch.set_num_threads(1)
    config = preset_config(ENV_ID, seed=args.seed, total_timesteps=args.steps, keep_best=False)
    trainer = PCNTrainer(config)
    start = time.perf_counter()
    trainer.train()
    print(f"{ENV_ID}, seed {args.seed}: trained {trainer.global_step} steps in {time.perf_counter() - start:.0f} s")
    front, everything = trainer.buffer.non_dominated(), list(trainer.buffer.episodes)
    print(f"front: {len(front)} episodes, {sum(e.length for e in front)} steps; buffer {len(everything)} episodes")
    front_data = tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in flatten(front))
    all_data = tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in flatten(everything))
    base_spec = trainer.model.spec
    low, high = trainer.action_low, trainer.action_high
    counts = sorted(int(c) for c in args.updates.split(",") if c)
    for variant in args.variants.split(","):
        features, _, scale = variant.partition("x")
        spec = dataclasses.replace(
            base_spec,
            command_features=int(features),
            command_feature_scale=float(scale or 3.0) if int(features) else 0.0,
        )
        torch.manual_seed(args.seed)
        model = PCNModel(spec, np.asarray(config.scaling_factor), low, high, feature_seed=args.seed)
        if spec.command_features:
            model.set_command_statistics(all_data[2].numpy(), all_data[3].numpy())
        optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        rng = np.random.default_rng(args.seed)
        tag = (
            f"features {spec.command_features} x {spec.command_feature_scale:g}" if spec.command_features else "linear"
        )
        print(f"{tag:>20}, untrained: {score(model, front, front_data)}", flush=True)
        done = 0
        for count in counts:
            for _ in range(count - done):
                if args.mixed:
                    pick = rng.integers(0, len(front_data[0]), 64), rng.integers(0, len(all_data[0]), 192)
                    batch = [torch.cat((f[pick[0]], a[pick[1]])) for f, a in zip(front_data, all_data, strict=True)]
                else:
                    pick_front = rng.integers(0, len(front_data[0]), config.batch_size)
                    batch = [f[pick_front] for f in front_data]
                loss = model.loss(model(batch[0], batch[2], batch[3]), batch[1])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            done = count
            print(f"{tag:>20}, {count:>6} steps: {score(model, front, front_data)}", flush=True)
    trainer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
