"""Training throughput: this PCN against morl-baselines' PCN and random stepping, side by side.

Runs, one after the other in one process, on the deterministic continuous lunar lander with the same
hyperparameters (batch 256, hidden 64, 20 warm-up episodes, 10 episodes and 50 updates per
iteration, buffer 100, one torch thread, a linear action head trained by MSE as morl-baselines'
is; `--head preset` gives this PCN the lander preset's quantised bins head instead) and the same
step budget (every other field the lander preset sets, its command features, polishing on the
front, noise ladder, settling and the rest, is pinned back to PCNConfig's default, so the network and
the training timed are morl-baselines' whatever the preset gains; `bench_fields`):

1. random-action stepping of the environment (the ceiling for any learner);
2. this PCN (`agent.pcn.PCNTrainer`; one evaluation at the end, included in the time);
3. morl-baselines' PCN as shipped (continuous, log=False): it evaluates up to 100 episodes and
   `torch.save`s the whole module every total/1000 steps, which it cannot be told not to do;
4. morl-baselines' PCN with that periodic evaluation and saving patched out, so the training loops
   themselves are compared.

Run `seed` of morl-baselines' PCN is seeded as `pcn compare` seeds it (`morl_baselines_agent`: the
environment's action space and first reset, Python's, numpy's and torch's global generators), so it
repeats its run; its own `seed` argument seeds none of them, and its warm-up's random actions, drawn
from the unseeded action space, made each invocation of one seed a different run, whose time, mostly
its evaluation of what its buffer holds, varied 1.8x.

Each is repeated `--repeats` times; medians and ratios are printed. Usage:

    .venv/bin/python bench/train_throughput.py --steps 30000 --repeats 3

With `--whole-process` each run is instead a fresh process timed from start to exit, imports,
environment set-up, the final evaluation and writing the result included: `pcn train` itself (with the
hyperparameters above as flags, `--no-store`, the checkpoint written to a temporary folder) against a
child of this script that runs morl-baselines' PCN as shipped. The two alternate run by run (ours,
theirs, ours, ...), so a change in the machine's load falls on both, and each is reported by wall
time and by CPU time (the process's own user and system time, which other jobs on a shared machine
do not inflate):

    .venv/bin/python bench/train_throughput.py --whole-process --steps 100000 --repeats 7 --training-only

`--training-only` adds a third process per run, morl-baselines' PCN with its periodic evaluation and
saving patched out (4. above), so one run shows how much of the as-shipped ratio is the machine's
cost of that evaluation and saving, which moves from machine to machine, and how much the loops'.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

ENV_ID = "mo-lunar-lander-continuous-deterministic-v0"
HYPER = {
    "batch_size": 256,
    "hidden_dim": 64,
    "num_er_episodes": 20,
    "num_step_episodes": 10,
    "num_model_updates": 50,
    "max_buffer_size": 100,
    "learning_rate": 1e-3,
}
MAX_RETURN = [100.0, 150.0, 0.0, 0.0]
SCALING = [0.01, 0.01, 0.01, 0.01, 0.001]
REF_POINT = [-101.0, -1001.0, -101.0, -101.0]
HEADS = {
    # morl-baselines' continuous PCN: a linear output trained by MSE, no bound (like for like)
    "mse": {"action_head": "mse", "tanh_output": False, "quantize_actions": False},
    # the lander preset's: a categorical per action dimension over 21 bins, cross-entropy, quantised
    "preset": {"action_head": "bins", "tanh_output": False, "quantize_actions": True},
}
HEAD = dict(HEADS["mse"])
"""This PCN's action head in the runs (`--head`)."""


def random_stepping(steps: int, seed: int) -> float:
    import agent  # noqa: F401
    from agent.pcn import make_env

    env = make_env(ENV_ID)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def bench_fields(steps: int, seed: int) -> dict[str, Any]:
    """This PCN's configuration in the runs: the hyperparameters above, morl-baselines' noise (a
    Gaussian of 0.1, never decayed), sampling and evaluation, and every other field the lander preset
    sets back at PCNConfig's default, so the network timed is morl-baselines' (its linear command
    embedding, no polishing, no noise ladder, no settling) whatever the preset gains."""
    from agent.config import PRESETS, PCNConfig

    named: dict[str, Any] = {
        "total_timesteps": steps,
        "seed": seed,
        "eval_every": 0,
        "max_return": MAX_RETURN,
        "scaling_factor": SCALING,
        "noise_strategy": "gaussian",
        "noise_start": 0.1,
        "exploration_cutoff": 0,
        "sample_by": "episode",  # as morl-baselines' PCN samples
        "torch_threads": 1,
        **HYPER,
        **HEAD,
    }
    defaults = PCNConfig(env_id=ENV_ID)
    pinned = {name: getattr(defaults, name) for name in PRESETS.get(ENV_ID, {}) if name not in named}
    return {**pinned, **named}


def this_pcn(steps: int, seed: int) -> float:
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    config = preset_config(ENV_ID, **bench_fields(steps, seed))
    trainer = PCNTrainer(config)
    start = time.perf_counter()
    result = trainer.train()
    elapsed = time.perf_counter() - start
    trainer.close()
    return result.steps / elapsed


def morl_baselines_agent(seed: int, training_only: bool = False) -> tuple[Any, Any]:
    """morl-baselines' PCN as its users build it, on this benchmark's hyperparameters, and its evaluation
    environment, seeded as `pcn compare` seeds it (`agent.compare.seeded_envs`; why: the module's
    docstring); with `training_only` its periodic evaluation and saving are patched out."""
    from morl_baselines.multi_policy.pcn.pcn import PCN

    from agent.compare import seeded_envs

    env, eval_env = seeded_envs(ENV_ID, seed)
    agent_ = PCN(
        env,
        scaling_factor=np.array(SCALING),
        learning_rate=HYPER["learning_rate"],
        batch_size=HYPER["batch_size"],
        hidden_dim=HYPER["hidden_dim"],
        noise=0.1,
        log=False,
        seed=seed,
        device="cpu",
    )
    if training_only:
        agent_.evaluate = lambda *a, **k: ([], None, None)
        agent_.save = lambda *a, **k: None
    return agent_, eval_env


def train_morl_baselines(agent_: Any, eval_env: Any, steps: int) -> float:
    """Train a `morl_baselines_agent` for `steps` environment steps; returns the seconds it took."""
    # It prints a line per iteration and writes ./weights/ into the working directory: contain both.
    with tempfile.TemporaryDirectory() as workdir, contextlib.redirect_stdout(io.StringIO()):
        cwd = os.getcwd()
        os.chdir(workdir)
        try:
            start = time.perf_counter()
            agent_.train(
                total_timesteps=steps,
                eval_env=eval_env,
                ref_point=np.array(REF_POINT),
                num_er_episodes=HYPER["num_er_episodes"],
                num_step_episodes=HYPER["num_step_episodes"],
                num_model_updates=HYPER["num_model_updates"],
                max_return=np.array(MAX_RETURN),
                max_buffer_size=HYPER["max_buffer_size"],
            )
            return time.perf_counter() - start
        finally:
            os.chdir(cwd)


def morl_baselines_pcn(steps: int, seed: int, training_only: bool) -> float:
    agent_, eval_env = morl_baselines_agent(seed, training_only)
    elapsed = train_morl_baselines(agent_, eval_env, steps)
    return float(agent_.global_step / elapsed)


def pcn_train_argv(steps: int, seed: int, out: Path) -> list[str]:
    """`pcn train` with this benchmark's configuration (`bench_fields`), as a user would type it."""
    from agent.cli import FLAG_NAMES

    argv = [str(Path(sys.executable).with_name("pcn")), "train", f"--env={ENV_ID}"]
    for name, value in bench_fields(steps, seed).items():
        flag = FLAG_NAMES.get(name, ("--" + name.replace("_", "-"),))[0]
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, list):
            argv.append(f"{flag}={','.join(str(x) for x in value)}")
        elif value is not None:  # a None default is PCNConfig's "derive it", which an unset flag also gives
            argv.append(f"{flag}={value}")
    return [*argv, f"--out={out}", "--no-store", "--no-progress"]


def timed_process(argv: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of running `argv` from start to exit (it must succeed). The CPU
    time (user + system of the child) is what the process itself spent: on a machine shared with
    other jobs the wall time also counts the time other processes held the cores."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def whole_processes(steps: int, repeats: int, training_only: bool = False) -> dict[str, float]:
    """Fresh processes, alternating run by run: `pcn train`, morl-baselines' PCN as shipped and, with
    `training_only`, morl-baselines' PCN with its periodic evaluation and saving patched out (how
    much of the as-shipped ratio is that machine's evaluation and disk, and how much the loops')."""
    runs: dict[str, list[tuple[float, float]]] = {"ours": [], "morl_baselines": []}
    if training_only:
        runs["morl_baselines_training_only"] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(repeats):
            runs["ours"].append(timed_process(pcn_train_argv(steps, seed, Path(tmp) / f"ck{seed}")))
            child = [sys.executable, __file__, "--child-morl", "--steps", str(steps), "--seed", str(seed)]
            runs["morl_baselines"].append(timed_process(child))
            if training_only:
                runs["morl_baselines_training_only"].append(timed_process([*child, "--child-training-only"]))
            line = ", ".join(
                f"{name} {timings[-1][0]:.1f} s wall, {timings[-1][1]:.1f} s CPU" for name, timings in runs.items()
            )
            print(f"seed {seed}: {line}", flush=True)
    figures: dict[str, float] = {}
    for name, timings in runs.items():
        figures[f"{name}_wall"] = steps / statistics.median(wall for wall, _ in timings)
        figures[f"{name}_cpu"] = steps / statistics.median(cpu for _, cpu in timings)
    for kind in ("wall", "cpu"):
        for peer in [name for name in runs if name != "ours"]:
            figures[f"ours_vs_{peer}_{kind}"] = figures[f"ours_{kind}"] / figures[f"{peer}_{kind}"]
            print(
                f"{kind:>4}: pcn train {figures[f'ours_{kind}']:.0f} steps/s, {peer} "
                f"{figures[f'{peer}_{kind}']:.0f} steps/s (medians), ratio {figures[f'ours_vs_{peer}_{kind}']:.1f}x"
            )
    return figures


def measure(name: str, run: Callable[[int, int], float], steps: int, repeats: int) -> float:
    rates = [run(steps, seed) for seed in range(repeats)]
    median = statistics.median(rates)
    print(f"{name:<42} median {median:9.0f} steps/s   runs: " + ", ".join(f"{r:.0f}" for r in rates), flush=True)
    return median


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=30_000, help="environment steps per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per contender (seeds 0..repeats-1)")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--whole-process", action="store_true", help="time fresh processes, start to exit")
    parser.add_argument(
        "--head",
        choices=sorted(HEADS),
        default="mse",
        help="this PCN's action head: mse, morl-baselines' own (default), or preset, the lander preset's bins",
    )
    parser.add_argument(
        "--training-only",
        action="store_true",
        help="with --whole-process: also time morl-baselines' PCN with its periodic evaluation and saving patched out",
    )
    parser.add_argument("--child-morl", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--child-training-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    HEAD.update(HEADS[args.head])
    if args.child_morl:  # one run of morl-baselines' PCN as shipped, for --whole-process
        morl_baselines_pcn(args.steps, args.seed, training_only=args.child_training_only)
        return
    if args.whole_process:
        print(
            f"{ENV_ID}, {args.steps} steps per run, {args.repeats} runs each, whole processes, "
            f"this PCN's head: {args.head}",
            flush=True,
        )
        figures = {
            "head": args.head,
            "steps": args.steps,
            "repeats": args.repeats,
            **whole_processes(args.steps, args.repeats, args.training_only),
        }
        if args.json:
            args.json.write_text(json.dumps(figures, indent=2))
        return
    print(
        f"{ENV_ID}, {args.steps} steps per run, {args.repeats} runs each, torch threads 1, "
        f"this PCN's head: {args.head}",
        flush=True,
    )
    random_rate = measure("random-action stepping", random_stepping, args.steps, args.repeats)
    ours = measure("pcn-explorer PCN", this_pcn, args.steps, args.repeats)
    theirs = measure(
        "morl-baselines PCN (as shipped, log=False)",
        lambda s, seed: morl_baselines_pcn(s, seed, training_only=False),
        args.steps,
        args.repeats,
    )
    theirs_train = measure(
        "morl-baselines PCN (eval/save patched out)",
        lambda s, seed: morl_baselines_pcn(s, seed, training_only=True),
        args.steps,
        args.repeats,
    )
    ratios = {
        "ours_vs_morl_baselines": ours / theirs,
        "ours_vs_morl_baselines_training_only": ours / theirs_train,
        "ours_vs_random_stepping": ours / random_rate,
    }
    print(f"ratio pcn-explorer / morl-baselines (as shipped):      {ratios['ours_vs_morl_baselines']:.1f}x")
    training_only = ratios["ours_vs_morl_baselines_training_only"]
    print(f"ratio pcn-explorer / morl-baselines (training only):   {training_only:.1f}x")
    print(f"ratio pcn-explorer / random stepping:                  {ratios['ours_vs_random_stepping']:.2f}")
    if args.json:
        figures = {
            "head": args.head,
            "steps": args.steps,
            "repeats": args.repeats,
            "random": random_rate,
            "ours": ours,
            "morl_baselines": theirs,
            "morl_baselines_training_only": theirs_train,
            **ratios,
        }
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
