"""CCDST: the regression-target and buffer-admission variants of docs/results.md, side by side.

Trains this PCN on ccdst-v0 for each seed with `keep_best` and 10 evaluations (every steps/10, as
`pcn compare` does) and prints, per seed and on average, the kept evaluation's hypervolume / true,
the last evaluation's and the mean of the 10. Variants:

- ``preset``: the CCDST preset (a linear head regressing on the noisy actions before clipping);
- ``previous``: the preset before that (a tanh head regressing on the clipped actions);
- ``admit``: ``previous`` with morl-baselines' buffer admission (each iteration's new episodes are
  always kept; only older ones are pruned by dominating score);
- ``admit-unclipped``: ``preset`` with that admission rule.

The admission rule is an ablation that did not help, so it lives here and not in the agent.
`--set FIELD=VALUE` (JSON values) changes the variant's configuration further, as `pcn compare
--pcn-set` does.

    .venv/bin/python bench/ccdst_variants.py --variant admit --seeds 0,1,2
    .venv/bin/python bench/ccdst_variants.py --seeds 0,1,2 --set 'action_head="bins"' --set quantize_actions=true
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.buffer import EpisodeBuffer
from agent.callbacks import Callback

VARIANTS = ("preset", "previous", "admit", "admit-unclipped")


class AdmittingBuffer(EpisodeBuffer):
    """morl-baselines' heap buffer, in effect: the newest episodes always enter; the lowest-scored
    older ones make room."""

    def prune(self) -> None:
        if len(self.episodes) <= self.max_size:
            return
        steps = np.array([e.step for e in self.episodes])
        newest = steps == steps.max()  # one collection's episodes share the step they were added at
        scores = self.scores()
        older = np.flatnonzero(~newest)
        room = max(self.max_size - int(newest.sum()), 0)
        kept_older = older[np.lexsort((-steps[older], -scores[older]))][:room]
        keep = np.sort(np.concatenate([kept_older, np.flatnonzero(newest)]))
        self.episodes = [self.episodes[i] for i in keep]
        self._flat = self._front = None


class Evaluations(Callback):
    def __init__(self) -> None:
        self.ratios: list[float] = []
        self.fidelities: list[float] = []

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[Any]) -> None:
        self.ratios.append(metrics["hypervolume_ratio"])
        self.fidelities.append(metrics["fidelity"])


def run(
    variant: str, seed: int, steps: int, settings: dict[str, Any] | None = None
) -> tuple[float, float, float, float, float]:
    """The kept, last and mean hypervolume / true of a run's evaluations, then the kept evaluation's
    fidelity and the mean fidelity of them all."""
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    previous = {"tanh_output": True, "clip_targets": True}
    overrides = {**(previous if variant in ("previous", "admit") else {}), **(settings or {})}
    config = preset_config(
        "ccdst-v0",
        **{"total_timesteps": steps, "seed": seed, "eval_every": steps // 10, "keep_best": True, **overrides},
    )
    evaluations = Evaluations()
    trainer = PCNTrainer(config, [evaluations])
    if variant.startswith("admit"):
        trainer.buffer = AdmittingBuffer(config.max_buffer_size, config.gamma, config.crowding_threshold)
    result = trainer.train()
    trainer.close()
    ratios = evaluations.ratios
    kept = result.metrics
    return (
        kept["hypervolume_ratio"],
        ratios[-1],
        float(np.mean(ratios)),
        kept["fidelity"],
        float(np.mean(evaluations.fidelities)),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", choices=VARIANTS, default="preset")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a preset field, as pcn compare --pcn-set"
    )
    args = parser.parse_args(argv)
    from agent.compare import parse_pcn_overrides

    settings = parse_pcn_overrides(args.set)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        kept, last, mean, fidelity, mean_fidelity = run(args.variant, seed, args.steps, settings)
        rows.append((kept, last, mean, fidelity, mean_fidelity))
        summary = f"kept {kept:.3f}  last {last:.3f}  mean of evaluations {mean:.3f}"
        print(
            f"{args.variant} seed {seed}: {summary}  fidelity kept {fidelity:.2f}, mean {mean_fidelity:.2f}", flush=True
        )
    table = np.array(rows)
    print(
        f"{args.variant}, {len(rows)} seeds: kept {table[:, 0].mean():.3f} +- {table[:, 0].std():.3f}  "
        f"last {table[:, 1].mean():.3f}  mean of evaluations {table[:, 2].mean():.3f}  "
        f"fidelity kept {np.median(table[:, 3]):.2f} (median), mean {table[:, 4].mean():.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
