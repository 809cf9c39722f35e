"""Does a harness change steer CAPQL? Trace `agent.compare.run_capql` of a checkout, chunk by chunk.

Runs the `run_capql` of the checkout given by `--repo` (this one by default; an older commit in a
`git worktree` for a comparison) with every generator CAPQL draws from seeded the way `pcn compare`
seeds them today: the training environment's reset and action space, Python's `random` (CAPQL's
replay buffer samples from it), numpy's and torch's. Checkouts from before the harness did that
(commits e413743 and 999bdcf) get the same seeding from here, so two checkouts are compared on the
same draws. After every training chunk it prints the step, a hash of the parameters of CAPQL's
policy and Q networks, and the chunk's hypervolume and expected utility. Two checkouts that print
the same lines steer CAPQL along the same course; the first line that differs says where a change
starts to matter. Nothing is drawn for the trace itself, so the run is the one `pcn compare` makes.

`--seeding` seeds less, to compare how CAPQL fares by what is seeded: `torch` seeds torch alone (how
the harness seeded CAPQL until commit e413743), `torch+space` and `torch+reset` add the training
environment's action space or its reset. Those runs draw the rest unseeded, so they do not repeat.

    git worktree add /tmp/old 5595268
    .venv/bin/python bench/capql_trace.py --repo /tmp/old --steps 20000 > old.txt
    .venv/bin/python bench/capql_trace.py --steps 20000 > new.txt && diff old.txt new.txt
"""

from __future__ import annotations

import argparse
import hashlib
import random
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent.parent
SEEDINGS = ("all", "torch", "torch+space", "torch+reset")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repo", type=Path, default=HERE, help="checkout whose agent.compare runs CAPQL")
    parser.add_argument("--env", default="mo-lunar-lander-continuous-deterministic-v0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (pcn compare uses one)")
    parser.add_argument("--seeding", choices=SEEDINGS, default="all", help="what is seeded (default: all)")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(args.repo.resolve()))
    import mo_gymnasium as mo_gym
    import numpy as np
    import torch
    from morl_baselines.multi_policy.capql.capql import CAPQL

    import agent.compare as compare

    if Path(compare.__file__).resolve().parent.parent != args.repo.resolve():
        parser.error(f"agent was imported from {compare.__file__}, not from {args.repo}")
    torch.set_num_threads(args.threads)
    out = sys.__stdout__  # run_capql silences stdout while CAPQL trains
    print(
        f"checkout {args.repo.resolve()}  env {args.env}  seed {args.seed}  steps {args.steps}  seeding {args.seeding}",
        file=out,
    )
    seed_reset = args.seeding in ("all", "torch+reset")
    seed_space = args.seeding in ("all", "torch+space")
    seed_globals = args.seeding == "all"

    make, made = mo_gym.make, []

    def seeded_make(env_id: str, *rest: Any, **kwargs: Any) -> Any:
        env = make(env_id, *rest, **kwargs)
        if not made:  # run_capql makes its training environment first
            if seed_reset:
                env.reset(seed=args.seed)
            if seed_space:
                env.action_space.seed(args.seed)
        made.append(env_id)
        return env

    train = CAPQL.train

    def traced_train(self: Any, *rest: Any, **kwargs: Any) -> Any:
        result = train(self, *rest, **kwargs)
        digest = hashlib.sha1()
        for net in (self.policy, *self.q_nets):
            for parameter in net.parameters():
                digest.update(parameter.detach().cpu().numpy().tobytes())
        print(f"step {self.global_step:>7}  parameters {digest.hexdigest()[:16]}", file=out, flush=True)
        return result

    def seed_generators(seed: int) -> None:
        if seed_globals:
            random.seed(seed)
            np.random.seed(seed)
        torch.manual_seed(seed)

    patched: dict[str, Any] = {"make": (mo_gym, make, seeded_make), "train": (CAPQL, train, traced_train)}
    if hasattr(compare, "_seeded"):  # today's harness seeds by itself: here it seeds only what is asked
        patched["_seeded"] = (compare, compare._seeded, lambda env, seed: env)
        patched["_seed_globals"] = (compare, compare._seed_globals, seed_generators)
    for name, (owner, _, new) in patched.items():
        setattr(owner, name, new)
    seed_generators(args.seed)
    try:
        result = compare.run_capql(args.env, args.seed, args.steps)
    finally:
        for name, (owner, old, _) in patched.items():
            setattr(owner, name, old)
    for entry in result.curve:
        print(
            f"curve step {int(entry['step']):>7}  hypervolume {entry['hypervolume']:.6e}  "
            f"expected utility {entry['expected_utility']:.3f}",
            file=out,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
