"""Lunar lander runs read back from their run stores: how often the greedy front lands.

Each run folder holds the run store `pcn train --store FOLDER/store.sqlite` wrote (one run). For
every run: its evaluations, at how many the greedy front held a landing (an achieved first
objective above 0) and at how many one inside the reference point (every objective above it, so
the landing counts in the hypervolume that `keep_best` keeps by; a landing that burns more fuel
than the point allows does not), the landing commands asked (desired first objective above 0) and landed over
all evaluations, the kept evaluation (`keep_best`) and whether its front lands with its expected
utility, and the environment steps the evaluations took, charged to the budget where `keep_best`
is on (an evaluation's cost is its logged step less the last iteration's before it). Runs are
given in groups, `LABEL=FOLDER,FOLDER,...`; after the table each group's totals, and for the first
two groups two-sided Fisher tests of the fronts landing and of the evaluations landing. With
`--from-step S` the evaluation counts (landing, asked and landed) cover only the evaluations at step
S or later, for variants that train as the preset does until S (a schedule that starts late); the
kept evaluation and the charged steps stay the whole run's.

    .venv/bin/python bench/run_landings.py preset=DIR/base/s23,DIR/base/s24 samples=DIR/samp20/s23,DIR/samp20/s24
"""

from __future__ import annotations

import argparse
import bisect
import math
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


@dataclass
class Run:
    name: str
    evaluations: int
    landing_evaluations: int
    counted_evaluations: int
    asked: int
    landed: int
    kept_step: int | None
    kept_lands: bool
    kept_utility: float
    eval_steps: int
    steps: int


def read_run(folder: Path, from_step: int = 0) -> Run:
    import numpy as np

    from agent.envs import REF_POINTS
    from agent.store import RunStore

    path = folder / "store.sqlite" if folder.is_dir() else folder
    if not path.exists():
        raise SystemExit(f"{folder}: no run store at {path}")
    store = RunStore(path, create=False)
    runs = store.list_runs()
    if len(runs) != 1:
        raise SystemExit(f"{path}: {len(runs)} runs, expected one")
    run = runs[0]
    fronts = store.fronts(run.id)
    metrics = store.metrics(run.id)
    iteration_steps = sorted({m.step for m in metrics if m.name == "train/episodes"})
    utility = {m.step: m.value for m in metrics if m.name == "eval/expected_utility"}
    kept = [m.value for m in metrics if m.name == "eval/kept_step" and m.value is not None]
    ref = REF_POINTS[run.env]
    lands: dict[int, bool] = {}
    counted = asked = landed = eval_steps = 0
    for front in fronts:
        before = bisect.bisect_right(iteration_steps, front.step)  # the iterations at or before it
        eval_steps += front.step - iteration_steps[before - 1] if before else 0
        achieved = np.array([p["achieved_return"] for p in front.points], dtype=np.float64).reshape(-1, len(ref))
        landing = achieved[:, 0] > 0
        lands[front.step] = bool(landing.any())
        if front.step < from_step:
            continue
        asking = np.array([p["desired_return"][0] > 0 for p in front.points], dtype=bool)
        counted += bool(np.any(landing & np.all(achieved > ref, axis=1)))
        asked += int(asking.sum())
        landed += int((asking & landing).sum())
    kept_step = int(kept[-1]) if kept else None
    chosen = kept_step if kept_step in lands else (fronts[-1].step if fronts else None)
    value = None if chosen is None else utility.get(chosen)
    return Run(
        name=folder.name,
        evaluations=sum(step >= from_step for step in lands),
        landing_evaluations=sum(hit for step, hit in lands.items() if step >= from_step),
        counted_evaluations=counted,
        asked=asked,
        landed=landed,
        kept_step=kept_step,
        kept_lands=chosen is not None and lands[chosen],
        kept_utility=math.nan if value is None else float(value),
        eval_steps=eval_steps,
        steps=max([f.step for f in fronts] + iteration_steps, default=0),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("groups", nargs="+", help="LABEL=FOLDER,FOLDER,...")
    parser.add_argument(
        "--from-step", type=int, default=0, metavar="S", help="count only the evaluations at step S or later"
    )
    args = parser.parse_args(argv)
    groups: list[tuple[str, list[Run]]] = []
    for spec in args.groups:
        label, sep, folders = spec.partition("=")
        if not sep or not folders:
            parser.error(f"{spec!r}: expected LABEL=FOLDER,FOLDER,...")
        groups.append((label, [read_run(Path(f), args.from_step) for f in folders.split(",") if f]))

    print(
        "| group | run | evaluations landing (inside the reference point) | landing commands landed | kept evaluation "
        "| kept front lands / expected utility | evaluation steps (share of all) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, runs in groups:
        for r in runs:
            print(
                f"| {label} | {r.name} | {r.landing_evaluations} ({r.counted_evaluations}) of {r.evaluations} "
                f"| {r.landed} of {r.asked} "
                f"| {r.kept_step} | {'yes' if r.kept_lands else 'no'} / {r.kept_utility:.1f} "
                f"| {r.eval_steps} ({r.eval_steps / max(r.steps, 1):.0%}) |"
            )
    print()
    for label, runs in groups:
        counted = sum(r.counted_evaluations for r in runs)
        print(
            f"{label}: fronts landing {sum(r.kept_lands for r in runs)} of {len(runs)}, evaluations landing "
            f"{sum(r.landing_evaluations for r in runs)} ({counted} inside the reference point) "
            f"of {sum(r.evaluations for r in runs)}, landing commands "
            f"landed {sum(r.landed for r in runs)} of {sum(r.asked for r in runs)}, median expected utility "
            f"{statistics.median(r.kept_utility for r in runs):.1f}, median evaluation share "
            f"{statistics.median(r.eval_steps / max(r.steps, 1) for r in runs):.0%}"
        )
    if len(groups) >= 2:
        from scipy.stats import fisher_exact

        (la, a), (lb, b) = groups[0], groups[1]
        for what, hit, total in (
            ("fronts landing", lambda r: int(r.kept_lands), lambda r: 1),
            ("evaluations landing", lambda r: r.landing_evaluations, lambda r: r.evaluations),
            (
                "evaluations landing inside the reference point",
                lambda r: r.counted_evaluations,
                lambda r: r.evaluations,
            ),
        ):
            ha, hb = sum(map(hit, a)), sum(map(hit, b))
            na, nb = sum(map(total, a)), sum(map(total, b))
            _, p = fisher_exact([[ha, na - ha], [hb, nb - hb]])
            print(f"{what}: {la} {ha} of {na}, {lb} {hb} of {nb}, two-sided Fisher p = {p:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
