"""Lunar lander: where landings come from, exploration or the greedy policy.

Trains this PCN with the lander preset for each seed and counts, among the episodes collected
during training (warm-up and noisy), those that landed (first objective, the landing/crash
objective, above 0: +100 on landing), those still in the buffer at the end, those among the
commands evaluation asks for, and the greedy evaluation's landings on those commands; and the
exploring episodes by their command: of those asked for a landing (a desired first objective above
0) and of the others, how many landed; and the cheapest landing (the least main-engine fuel; a
landing adds hypervolume in proportion to the fuel it leaves below the reference point's 101) on
the settled front, in the buffer at the end and among all the episodes collected; and the exploring
episodes by their environment's place in a collection, the noisier and the quieter half of a
`noise_ladder` (the first environments after the greedy ones explore with the schedule's ratio, the
last with a ladder-th of it; without a ladder every place has the schedule's ratio, which makes the
halves a control): how many landed, and the cheapest landing's fuel.
Training is the comparison's (`pcn compare` evaluates with the evaluation generator, which does not
change training), so the final front is the comparison's for the same seed.

    .venv/bin/python bench/lander_landings.py --seeds 0,1,2,3,4,5,6,7,8,9 --steps 100000

With `--eval-every N` the run is also evaluated along the way, and the table says at how many of
those evaluations the greedy front held a landing; `--set FIELD=VALUE` (JSON values) changes the
preset as `pcn compare --pcn-set` does, for instance `--set keep_best=true`, with which the final
front is the kept evaluation's.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ENV_ID = "mo-lunar-lander-continuous-deterministic-v0"


def cheapest_landing(returns: list[np.ndarray]) -> float:
    """The least main-engine fuel (minus the third objective) among the landing returns; NaN if none."""
    fuels = [-float(r[2]) for r in returns if r[0] > 0 and math.isfinite(r[2])]
    return min(fuels, default=math.nan)


def run(
    seed: int, steps: int, cutoff: int | None = None, eval_every: int = 0, overrides: dict[str, object] | None = None
) -> dict[str, float]:
    from agent.callbacks import Callback
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    landings_along: list[int] = []

    class Evaluations(Callback):
        def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, object]]) -> None:
            landings_along.append(sum(p["achieved_return"][0] > 0 for p in points))  # type: ignore[index]

    fields: dict[str, object] = {"exploration_cutoff": cutoff} if cutoff is not None else {}
    fields.update(overrides or {})  # --set exploration_cutoff=... as well as --exploration-cutoff
    config = preset_config(ENV_ID, total_timesteps=steps, seed=seed, eval_every=eval_every, **fields)
    trainer = PCNTrainer(config, callbacks=[Evaluations()])
    collected = [0, 0]  # landing episodes collected: all, and those after the first evaluation
    cheapest = [math.nan]  # the least main-engine fuel of a landing collected
    add = trainer.buffer.add

    def counting_add(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray, step: int):  # type: ignore[no-untyped-def]
        episode = add(observations, actions, rewards, step)
        landed = int(episode.episode_return[0] > 0)
        collected[0] += landed
        # up to the first evaluation the network is the same whatever evaluation does (polishing,
        # settling); after it, what the run explores can differ
        collected[1] += landed * bool(landings_along)
        if landed:
            cheapest[0] = float(np.fmin(cheapest[0], -episode.episode_return[2]))
        return episode

    trainer.buffer.add = counting_add  # type: ignore[method-assign]
    # the exploring episodes by what their command asked: a landing (first objective above 0) or not;
    # [episodes, of them landed]
    asked = {True: [0, 0], False: [0, 0]}
    # the exploring episodes by their place on the ladder, the noisier half (0) and the quieter (1):
    # [episodes, of them landed, the cheapest landing's fuel]
    halves: list[list[float]] = [[0, 0, math.nan], [0, 0, math.nan]]
    collect = trainer.collect

    def counting_collect(count: int, commands: tuple[np.ndarray, np.ndarray] | None) -> list[np.ndarray]:
        returns = collect(count, commands)
        if commands is not None:  # the warm-up's random episodes ask nothing
            first = min(trainer.config.greedy_episodes, count)
            for row, (desired, achieved) in enumerate(zip(commands[0][:count], returns, strict=True)):
                tally = asked[bool(desired[0] > 0)]
                tally[0] += 1
                tally[1] += int(achieved[0] > 0)
                if row >= first:  # the ladder's rung k = row - first of count - first
                    half = halves[int(2 * (row - first) >= count - first)]
                    half[0] += 1
                    if achieved[0] > 0:
                        half[1] += 1
                        half[2] = float(np.fmin(half[2], -achieved[2]))
        return returns

    trainer.collect = counting_collect  # type: ignore[method-assign]
    start = time.perf_counter()
    result = trainer.train()
    row = {
        "episodes": float(trainer.episodes_seen),
        "collected": float(collected[0]),
        "collected_after": float(collected[1]),
        "asked_landing": float(asked[True][0]),
        "asked_landing_landed": float(asked[True][1]),
        "asked_other": float(asked[False][0]),
        "asked_other_landed": float(asked[False][1]),
        "noisier": float(halves[0][0]),
        "noisier_landed": float(halves[0][1]),
        "noisier_fuel": halves[0][2],
        "quieter": float(halves[1][0]),
        "quieter_landed": float(halves[1][1]),
        "quieter_fuel": halves[1][2],
        "buffer": float(sum(e.episode_return[0] > 0 for e in trainer.buffer.episodes)),
        "commands": float(sum(e.episode_return[0] > 0 for e in trainer.buffer.non_dominated())),
        "greedy": float(sum(p["achieved_return"][0] > 0 for p in result.front_points)),
        # the cheapest landing's main-engine fuel (third objective, negative: the fuel spent), on the
        # settled front, in the buffer and among all landings collected; NaN where there is none
        "front_fuel": cheapest_landing([np.asarray(p["achieved_return"]) for p in result.front_points]),
        "buffer_fuel": cheapest_landing([e.episode_return for e in trainer.buffer.episodes]),
        "collected_fuel": cheapest[0],
        "evaluations": float(len(landings_along)),
        "evaluations_landing": float(sum(n > 0 for n in landings_along)),
        "expected_utility": result.metrics["expected_utility"],
        "hypervolume": result.metrics["hypervolume"],
        "fidelity": result.metrics["fidelity"],
        # settling (the preset's settle_rounds) keeps the evaluated commands' own share apart
        "buffer_fidelity": result.metrics.get("buffer_fidelity", result.metrics["fidelity"]),
        "seconds": time.perf_counter() - start,
    }
    trainer.close()
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--exploration-cutoff", type=int, help="instead of the preset's (agent/config.py)")
    parser.add_argument("--eval-every", type=int, default=0, help="also evaluate every N steps (0: at the end only)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a preset field, as pcn compare --pcn-set"
    )
    args = parser.parse_args(argv)
    from agent.compare import parse_pcn_overrides

    overrides = parse_pcn_overrides(args.set)
    print(
        "seed  episodes  landed while training (after the first evaluation)  in the buffer  among the commands  "
        "greedy landings  evaluations landing  hypervolume  EU  fidelity (buffer's)  seconds  "
        "asked to land: landed of asked  asked otherwise: landed of asked  "
        "cheapest landing's main-engine fuel: settled front / buffer / collected  "
        "exploring on the ladder's noisier half, quieter half: landed of episodes (the cheapest landing's fuel)"
    )
    for seed in (int(s) for s in args.seeds.split(",")):
        r = run(seed, args.steps, args.exploration_cutoff, args.eval_every, overrides)
        print(
            f"{seed:>4}  {r['episodes']:>8.0f}  {r['collected']:>21.0f} ({r['collected_after']:.0f})  "
            f"{r['buffer']:>13.0f}  "
            f"{r['commands']:>18.0f}  {r['greedy']:>15.0f}  "
            f"{r['evaluations_landing']:>10.0f} of {r['evaluations']:<6.0f}  {r['hypervolume']:.4g}  "
            f"{r['expected_utility']:.1f}  {r['fidelity']:.2f} ({r['buffer_fidelity']:.2f})  {r['seconds']:.0f}  "
            f"{r['asked_landing_landed']:.0f} of {r['asked_landing']:.0f}  "
            f"{r['asked_other_landed']:.0f} of {r['asked_other']:.0f}  "
            f"{r['front_fuel']:.1f} / {r['buffer_fuel']:.1f} / {r['collected_fuel']:.1f}  "
            f"{r['noisier_landed']:.0f} of {r['noisier']:.0f} ({r['noisier_fuel']:.1f}), "
            f"{r['quieter_landed']:.0f} of {r['quieter']:.0f} ({r['quieter_fuel']:.1f})",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
