"""Lunar lander: when were the episodes behind a run's commands collected?

Trains this PCN with the deterministic lander preset (plus `--set` fields, as `pcn compare
--pcn-set`) and, at every evaluation, records the buffer's non-dominated episodes, the ones its
commands come from: how many there are, how many were collected at or after step `--from` (for
instance the `noise_hold_until` of the run, from which exploring episodes are one feedback policy
each), the median step they were collected at, and how many land. Then prints the kept evaluation
and its share of the buffer's commands delivered (before settling).

    .venv/bin/python bench/front_ages.py --seed 0 --from 150000 --set noise_hold_until=150000
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ENV_ID = "mo-lunar-lander-continuous-deterministic-v0"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--from", dest="since", type=int, default=0, help="count episodes collected from this step")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a preset field, as pcn compare --pcn-set"
    )
    args = parser.parse_args(argv)
    from agent.callbacks import Callback
    from agent.compare import parse_pcn_overrides
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    fronts: dict[int, list[tuple[int, float]]] = {}

    class Fronts(Callback):
        def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, object]]) -> None:
            fronts[step] = [(int(e.step), float(e.episode_return[0])) for e in trainer.buffer.non_dominated()]

    config = preset_config(
        ENV_ID,
        total_timesteps=args.steps,
        seed=args.seed,
        eval_every=args.eval_every,
        **parse_pcn_overrides(args.set),
    )
    trainer = PCNTrainer(config, callbacks=[Fronts()])
    result = trainer.train()
    kept = trainer.best.step if trainer.best is not None else None
    print("evaluation step  episodes behind the commands  collected from --from  median step collected  landing")
    for step in sorted(fronts):
        episodes = fronts[step]
        late = sum(s >= args.since for s, _ in episodes)
        median = statistics.median(s for s, _ in episodes) if episodes else float("nan")
        landing = sum(r > 0 for _, r in episodes)
        mark = "  (kept)" if step == kept else ""
        print(f"{step:>15}  {len(episodes):>28}  {late:>21}  {median:>21.0f}  {landing:>7}{mark}")
    fidelity = result.metrics.get("buffer_fidelity", result.metrics["fidelity"])
    print(f"kept evaluation: step {kept}; the buffer's commands delivered {fidelity:.2f}")
    trainer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
