"""One training run of this PCN with preset fields changed, printed as one JSON line: the last
evaluation's hypervolume, expected utility, fidelity (commands delivered within 5% of each
objective's range) and mean shortfall, the front's size and its best first objective, and the
curve of (step, hypervolume, fidelity, expected utility) along training.

The quick probes of docs/results.md ("Command fidelity") were measured with it, e.g.

    .venv/bin/python bench/fidelity_probe.py --env mo-mountaincarcontinuous-deterministic-v0 --seed 0 \\
        --steps 100000 --set normalize_observations=false --set front_fraction=0

Values are JSON (`--set action_head='"bins"'`, `--set quantize_actions=true`). `pcn compare
--pcn-set ... --name ...` runs the same variants over seeds into result files.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a PCNConfig field")
    args = parser.parse_args(argv)

    from agent.callbacks import Callback
    from agent.compare import parse_pcn_overrides
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    overrides = parse_pcn_overrides(args.set)
    config = preset_config(args.env, total_timesteps=args.steps, seed=args.seed, **overrides)
    curve: list[tuple[int, float, float, float]] = []

    class Curve(Callback):
        def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
            curve.append(
                (
                    step,
                    round(metrics["hypervolume"], 1),
                    round(metrics["fidelity"], 3),
                    round(metrics["expected_utility"], 2),
                )
            )

    trainer = PCNTrainer(config, [Curve()])
    started = time.perf_counter()
    result = trainer.train()
    wall = time.perf_counter() - started
    trainer.close()
    metrics = result.metrics
    row = {
        "env": args.env,
        "seed": args.seed,
        "set": overrides,
        "wall_seconds": round(wall),
        "hypervolume": metrics["hypervolume"],
        "expected_utility": metrics["expected_utility"],
        "fidelity": metrics["fidelity"],
        "mean_shortfall": metrics["mean_shortfall"],
        "points": len(result.front_points),
        "cardinality": metrics["cardinality"],
        "best_first_objective": max(p["achieved_return"][0] for p in result.front_points),
        "curve": curve,
    }
    sys.stdout.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
