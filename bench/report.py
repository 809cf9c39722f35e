"""Tables and plots from the result files `pcn compare` writes.

Reads docs/results/data/<env>/<algorithm>-seed<k>.json and writes
docs/results/generated.md (tables: mean ± standard deviation over seeds, medians of speed) and
docs/results/<env>-curves.png / <env>-fronts.png (curves of runs with a larger budget than the
smallest in <env>-curves-<budget>.png, e.g. -300k). docs/results.md includes the tables by copy.

    .venv/bin/python bench/report.py
"""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agent.compare import ALGORITHMS
from agent.results import ALGORITHM_LABELS, read_results

ORDER = list(ALGORITHMS) + [name for name in ALGORITHM_LABELS if name not in ALGORITHMS]
LABELS = ALGORITHM_LABELS
ENV_LABELS = {
    "ccdst-v0": "CCDST",
    "mo-lunar-lander-continuous-deterministic-v0": "Lunar lander (deterministic)",
    "mo-mountaincarcontinuous-deterministic-v0": "Mountain car (deterministic)",
}


def load(folder: Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    results: dict[str, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for _, result in read_results(folder):  # validated by agent/results.py's schema
        data = result.model_dump(exclude_unset=True)
        results[data["env"]][data["algorithm"]].append(data)
    return results


def spread(values: list[float]) -> str:
    if not values:
        return "n/a"
    mean = statistics.fmean(values)
    std = statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{mean:.4g} ± {std:.2g}"


def table(env: str, by_algorithm: dict[str, list[dict[str, Any]]]) -> list[str]:
    header = (
        "| algorithm | seeds | steps | hypervolume | expected utility | cardinality | commands delivered "
        "(median) | extra | wall time (s) | steps/s |"
    )
    lines = [f"### {ENV_LABELS.get(env, env)} (`{env}`)", "", header, "| --- " * 10 + "|"]
    for algorithm in [a for a in ORDER if a in by_algorithm]:
        runs = sorted(by_algorithm[algorithm], key=lambda r: r["seed"])

        def metric(name: str, runs: list[dict[str, Any]] = runs) -> list[float]:
            return [r["metrics"][name] for r in runs if r["metrics"].get(name) is not None]

        extra = ""
        if metric("hypervolume_ratio"):
            extra = f"HV / true HV {spread(metric('hypervolume_ratio'))}"
        elif env.startswith("mo-lunar"):
            # One landing multiplies the hypervolume by about 100, so the mean is one seed's story:
            # the medians and the count of seeds that land tell the rest.
            landed = sum(max(p["achieved_return"][0] for p in r["points"]) > 0 for r in runs)
            extra = (
                f"lands on {landed} of {len(runs)} seeds; median hypervolume "
                f"{statistics.median(metric('hypervolume')):.4g}, median expected utility "
                f"{statistics.median(metric('expected_utility')):.3g}"
            )
        elif env.startswith("mo-mountaincar"):
            fastest = [max(p["achieved_return"][0] for p in r["points"]) for r in runs]
            extra = f"best time objective {spread(fastest)} (goal reached if > -999)"
        delivered = [fidelity(r) for r in runs]
        delivered_text = f"{statistics.median(delivered):.2f}" if all(d is not None for d in delivered) else "n/a"
        before = metric("buffer_fidelity")
        if before and len(before) == len(runs):  # a settled front: the share of the buffer's commands too
            delivered_text += f" (settled; of the buffer's commands {statistics.median(before):.2f})"
        wall = statistics.median(r["train_seconds"] for r in runs)
        rate = statistics.median(r["steps_per_second"] for r in runs)
        steps = sorted({r["budget"] for r in runs})
        lines.append(
            f"| {LABELS[algorithm]} | {', '.join(str(r['seed']) for r in runs)} | {steps[0]:,} | "
            f"{spread(metric('hypervolume'))} | {spread(metric('expected_utility'))} | "
            f"{spread(metric('cardinality'))} | {delivered_text} | {extra} | {wall:.0f} | {rate:.0f} |"
        )
    return lines


def fidelity(run: dict[str, Any]) -> float | None:
    """Share of the run's commands delivered (agent/evaluation.py), from its points, so files written
    before fidelity was an indicator count too; None for weight-conditioned algorithms."""
    from agent.evaluation import fidelity as score

    commanded = [p for p in run["points"] if p.get("desired_return") is not None]
    if not commanded:
        return None
    desired = np.array([p["desired_return"] for p in commanded], dtype=np.float64)
    achieved = np.array([p["achieved_return"] for p in commanded], dtype=np.float64)
    return score(desired, achieved)["fidelity"]


def save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def colours(algorithms: list[str]) -> dict[str, Any]:
    """One distinct colour per algorithm of a figure, in ORDER (tab10, then tab20's lighter shades,
    then tab20b's and tab20c's: 60 in all)."""
    palette = [plt.get_cmap("tab10")(i) for i in range(10)] + [plt.get_cmap("tab20")(2 * i + 1) for i in range(10)]
    palette += [plt.get_cmap(name)(i) for name in ("tab20b", "tab20c") for i in range(20)]
    present = [a for a in ORDER if a in algorithms]
    return {a: palette[i % len(palette)] for i, a in enumerate(present)}


def budget_suffix(budget: int, smallest: int) -> str:
    """The curves of the smallest budget keep the plain file name; others are named by their budget."""
    return "" if budget == smallest else f"-{budget // 1000}k" if budget % 1000 == 0 else f"-{budget}"


def plot_curves(env: str, by_algorithm: dict[str, list[dict[str, Any]]], out: Path) -> list[Path]:
    """One figure of learning curves per budget (runs of 300k steps would squeeze those of 100k)."""
    by_budget: dict[int, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for algorithm, runs in by_algorithm.items():
        for run in runs:
            if run["curve"]:
                by_budget[run["budget"]][algorithm].append(run)
    paths = []
    for budget in sorted(by_budget):
        with_curves = by_budget[budget]
        colour = colours(list(with_curves))
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
        for algorithm in [a for a in ORDER if a in with_curves]:
            for k, run in enumerate(sorted(with_curves[algorithm], key=lambda r: r["seed"])):
                steps = [p["step"] for p in run["curve"]]
                for ax, name in zip(axes, ("hypervolume", "expected_utility", "fidelity"), strict=True):
                    if any(p.get(name) is None for p in run["curve"]):
                        continue  # curves written before fidelity was recorded, or without commands
                    ax.plot(
                        steps,
                        [p[name] for p in run["curve"]],
                        color=colour[algorithm],
                        alpha=0.8,
                        label=LABELS.get(algorithm, algorithm) if k == 0 else None,
                    )
        for ax, name in zip(axes, ("hypervolume", "expected utility", "commands delivered"), strict=True):
            ax.set_xlabel("environment steps")
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8, frameon=False)
        fig.suptitle(f"{ENV_LABELS.get(env, env)}, {budget:,} steps: evaluation during training (one line per seed)")
        fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 2) // 3 + 1), 1, 1))
        path = out / f"{env}-curves{budget_suffix(budget, min(by_budget))}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_fronts(env: str, by_algorithm: dict[str, list[dict[str, Any]]], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    colour = colours(list(by_algorithm))
    for algorithm in [a for a in ORDER if a in by_algorithm]:
        run = min(by_algorithm[algorithm], key=lambda r: r["seed"])
        points = np.array([p["achieved_return"] for p in run["points"]])
        ax.scatter(
            points[:, 0],
            points[:, 1],
            s=22,
            alpha=0.8,
            label=f"{LABELS[algorithm]} (seed {run['seed']})",
            color=colour[algorithm],
        )
    ax.set_xlabel("objective 1")
    ax.set_ylabel("objective 2")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{ENV_LABELS.get(env, env)}: achieved returns (first two objectives)")
    return save(fig, out / f"{env}-fronts.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("docs/results/data"))
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    results = load(args.data)
    lines = ["<!-- generated by bench/report.py from docs/results/data; do not edit -->", ""]
    for env in [e for e in ENV_LABELS if e in results]:
        lines += table(env, results[env])
        lines.append("")
        curves = plot_curves(env, results[env], args.out)
        fronts = plot_fronts(env, results[env], args.out)
        for curve in curves:
            lines.append(f"![learning curves]({curve.relative_to(args.out.parent)})")
        lines.append(f"![fronts]({fronts.relative_to(args.out.parent)})")
        lines.append("")
    (args.out / "generated.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
