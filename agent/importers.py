"""`pcn import morl-baselines MODEL --env ID --out DIR`: a model saved by morl-baselines' PCN as this
project's checkpoint folder.

morl-baselines' `PCN.save` pickles the whole torch module (`torch.save(model)`), and unpickling runs
whatever code the file names. So:

- nothing is unpickled without `--trust-pickle`;
- even then it happens in a child process (`python -I -m agent.importers`, in a scratch folder),
  which hands back only tensors (safetensors) and the module's outputs on probe inputs (JSON); this
  process never unpickles, and the server and `pcn eval` never do at all;
- the tensors must be morl-baselines' default PCN architecture, which is this project's `PCNModel`
  with the regression head (continuous, no tanh) or the discrete head (its log-softmax has the same
  argmax and the same softmax as our logits): `s_emb.0`, `c_emb.0`, `fc.0`, `fc.2` and
  `scaling_factor` map onto `state_embedding.0`, `command_embedding.0`, `head.0`, `head.2` and the
  scaling buffer, and the import is refused unless the mapped network reproduces the pickled
  module's outputs on the probes (to 1e-5).

The saved file holds neither the buffer nor `max_return` (the cap training used on desired
returns). `--max-return` gives it (default: the environment's preset, else what its reward space
implies); the front of the checkpoint comes from rolling out commands: those in `--commands FILE`
(a JSON list of {"desired_return": [...], "desired_horizon": h}), all kept, or a grid of
`--grid N` values per objective from the reference point to `max_return`, each at every horizon of
`--horizon H1,H2,...` (default: the environment's time limit), whose distinct non-dominated
results are kept.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

logger = logging.getLogger(__name__)

#: morl-baselines' parameter names -> this project's PCNModel's.
MORL_PCN_KEYS = {
    "scaling_factor": "scaling_factor",
    "s_emb.0.weight": "state_embedding.0.weight",
    "s_emb.0.bias": "state_embedding.0.bias",
    "c_emb.0.weight": "command_embedding.0.weight",
    "c_emb.0.bias": "command_embedding.0.bias",
    "fc.0.weight": "head.0.weight",
    "fc.0.bias": "head.0.bias",
    "fc.2.weight": "head.2.weight",
    "fc.2.bias": "head.2.bias",
}
PROBES = 64
PROBE_TOLERANCE = 1e-5
MAX_GRID_COMMANDS = 2_000
WEIGHTS = "weights.safetensors"
REPORT = "report.json"


class ModelImportError(Exception):
    """The model cannot be imported; the message says why (shown as one line by the CLI)."""


# --------------------------------------------------------------------------- the child process
def _probe_inputs(obs_dim: int, reward_dim: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations, desired returns and horizons both processes feed the network."""
    rng = np.random.default_rng(seed)
    observations = rng.normal(0.0, 2.0, size=(PROBES, obs_dim)).astype(np.float32)
    returns = rng.normal(0.0, 10.0, size=(PROBES, reward_dim)).astype(np.float32)
    horizons = rng.integers(1, 200, size=(PROBES, 1)).astype(np.float32)
    return observations, returns, horizons


def unpickle_in_child(model_path: Path, out_dir: Path) -> None:
    """Run in the child: load the pickled module, write its tensors and its outputs on the probes."""
    from safetensors.torch import save_file

    model = torch.load(model_path, map_location="cpu", weights_only=False)
    if not isinstance(model, torch.nn.Module):
        raise TypeError(f"{model_path} holds a {type(model).__name__}, not a torch module")
    state = {k: v.detach().contiguous().cpu().float() for k, v in model.state_dict().items()}
    report: dict[str, Any] = {"class": f"{type(model).__module__}.{type(model).__qualname__}", "outputs": None}
    if "s_emb.0.weight" in state and "c_emb.0.weight" in state:
        obs, ret, hor = _probe_inputs(state["s_emb.0.weight"].shape[1], state["c_emb.0.weight"].shape[1] - 1)
        with torch.no_grad():
            out = model.eval()(torch.from_numpy(obs), torch.from_numpy(ret), torch.from_numpy(hor))
        report["outputs"] = out.float().numpy().tolist()
    save_file(state, str(out_dir / WEIGHTS))
    (out_dir / REPORT).write_text(json.dumps(report))


def _run_child(model_path: Path, scratch: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Unpickle `model_path` in a child process; read back only its tensors and report."""
    from safetensors.torch import load_file

    command = [sys.executable, "-I", "-m", "agent.importers", str(model_path.resolve()), str(scratch)]
    done = subprocess.run(command, cwd=scratch, capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ModelImportError(f"{model_path}: unpickling failed in the child process: {last}")
    return load_file(str(scratch / WEIGHTS)), json.loads((scratch / REPORT).read_text())


# --------------------------------------------------------------------------- mapping
def map_morl_pcn_state(state: dict[str, torch.Tensor], source: str) -> dict[str, torch.Tensor]:
    """morl-baselines' default PCN parameters renamed to `PCNModel`'s; refuses any other network."""
    if set(state) != set(MORL_PCN_KEYS):
        extra, missing = sorted(set(state) - set(MORL_PCN_KEYS)), sorted(set(MORL_PCN_KEYS) - set(state))
        raise ModelImportError(
            f"{source}: not morl-baselines' default PCN model (unexpected {extra[:4]}, missing {missing[:4]})"
        )
    return {MORL_PCN_KEYS[k]: v for k, v in state.items()}


def build_model(
    state: dict[str, torch.Tensor], continuous: bool, action_low: np.ndarray | None, action_high: np.ndarray | None
) -> Any:
    """A `PCNModel` holding morl-baselines' weights (regression head without tanh, or discrete)."""
    from agent.model import ModelSpec, PCNModel

    hidden, obs_dim = state["state_embedding.0.weight"].shape
    reward_dim = state["command_embedding.0.weight"].shape[1] - 1
    action_dim = state["head.2.weight"].shape[0]
    spec = ModelSpec(int(obs_dim), int(action_dim), int(reward_dim), int(hidden), continuous, tanh_output=False)
    model = PCNModel(spec, state["scaling_factor"].numpy(), action_low, action_high)
    own = model.state_dict()
    own.update(state)
    model.load_state_dict(own)
    return model.eval()


def check_probes(model: Any, report: dict[str, Any], source: str) -> float:
    """The largest difference between the pickled module's outputs and the mapped model's."""
    if report.get("outputs") is None:
        raise ModelImportError(f"{source}: the child could not run the model on probe inputs")
    spec = model.spec
    obs, ret, hor = _probe_inputs(spec.obs_dim, spec.reward_dim)
    with torch.no_grad():
        out = model(torch.from_numpy(obs), torch.from_numpy(ret), torch.from_numpy(hor))
        if not spec.continuous:  # morl-baselines' discrete head ends in a log-softmax
            out = torch.log_softmax(out, dim=-1)
    theirs = np.asarray(report["outputs"], dtype=np.float64)
    if theirs.shape != tuple(out.shape):
        raise ModelImportError(f"{source}: the model's outputs have shape {theirs.shape}, expected {tuple(out.shape)}")
    gap = float(np.max(np.abs(theirs - out.numpy())))
    if not gap <= PROBE_TOLERANCE:
        raise ModelImportError(
            f"{source}: the mapped network differs from the pickled module by {gap:.3g} on probe inputs "
            f"({report.get('class')}: a forward pass other than morl-baselines' default PCN)"
        )
    return gap


# --------------------------------------------------------------------------- commands and front
def read_commands(path: Path, reward_dim: int) -> list[tuple[np.ndarray, float]]:
    from agent.rollout import validate_command

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelImportError(f"{path}: {exc}") from None
    if not isinstance(data, list) or not data:
        raise ModelImportError(f"{path}: expected a non-empty list of {{desired_return, desired_horizon}}")
    commands = []
    for k, item in enumerate(data):
        try:
            desired = np.asarray(item["desired_return"], dtype=np.float32)
            horizon = float(item["desired_horizon"])
            validate_command(desired, horizon, reward_dim)
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelImportError(f"{path}: command {k}: {exc}") from None
        commands.append((desired, horizon))
    return commands


def grid_commands(
    low: np.ndarray, high: np.ndarray, per_objective: int, horizons: list[float]
) -> list[tuple[np.ndarray, float]]:
    """`per_objective` values per objective, from just above `low` (the reference point) to `high`,
    each at every horizon of `horizons`."""
    axes = [np.linspace(lo, hi, per_objective + 1)[1:] for lo, hi in zip(low, high, strict=True)]
    count = per_objective ** len(axes) * len(horizons)
    if count > MAX_GRID_COMMANDS:
        raise ModelImportError(f"the grid is {count} commands (at most {MAX_GRID_COMMANDS}); pass a smaller --grid")
    return [
        (np.array(values, dtype=np.float32), float(horizon))
        for values in itertools.product(*axes)
        for horizon in horizons
    ]


def front_of(points: list[Any]) -> list[Any]:
    """The points whose achieved returns are distinct and non-dominated."""
    from agent.buffer import non_dominated_mask

    achieved = np.array([p.achieved_return for p in points], dtype=np.float64)
    seen: set[bytes] = set()
    kept = []
    for i in np.flatnonzero(non_dominated_mask(achieved)):
        key = np.round(achieved[i], 9).tobytes()
        if key not in seen:
            seen.add(key)
            kept.append(points[i])
    return kept


# --------------------------------------------------------------------------- the import
def _resolve(
    name: str, given: list[float] | None, preset: list[float] | None, derived: np.ndarray | None, env_id: str
) -> np.ndarray:
    import agent.envs as envs

    for value in (given, preset, derived):
        if value is not None:
            return np.asarray(value, dtype=np.float64)
    raise ModelImportError(envs.missing_value_message(env_id, name))


def import_morl_pcn(
    model_path: Path,
    env_id: str,
    out: Path,
    max_return: list[float] | None = None,
    ref_point: list[float] | None = None,
    commands_file: Path | None = None,
    grid: int = 5,
    horizons: list[float] | None = None,
    seeds: tuple[int, ...] = (0,),
    command: str = "",
) -> Path:
    """Import a morl-baselines PCN model file into a checkpoint folder at `out` (the caller has
    accepted that unpickling `model_path` runs its code, in a child process)."""
    import gymnasium as gym

    import agent.envs as envs
    from agent import checkpoint as ckpt
    from agent.config import PRESETS
    from agent.evaluation import Scorer, evaluate_commands, point_dicts
    from agent.model import Policy
    from agent.objectives import objective_names
    from agent.pcn import finite_bounds, make_env

    if not model_path.is_file():
        raise ModelImportError(f"{model_path}: no such file")
    started = time.perf_counter()
    try:
        env = make_env(env_id)
    except ValueError as exc:
        raise ModelImportError(str(exc)) from None
    with tempfile.TemporaryDirectory(prefix="pcn-import-") as scratch:
        raw, report = _run_child(model_path, Path(scratch))
    source = str(model_path)
    state = map_morl_pcn_state(raw, source)
    continuous = isinstance(env.action_space, gym.spaces.Box)
    low, high = finite_bounds(env.action_space)
    model = build_model(state, continuous, low, high)
    spec = model.spec
    reward_dim = int(env.unwrapped.reward_space.shape[0])  # type: ignore[attr-defined]
    obs_dim = int(np.prod(env.observation_space.shape))  # type: ignore[arg-type]
    action_dim = int(np.prod(env.action_space.shape)) if continuous else int(env.action_space.n)  # type: ignore[arg-type, attr-defined]
    if (spec.obs_dim, spec.action_dim, spec.reward_dim) != (obs_dim, action_dim, reward_dim):
        raise ModelImportError(
            f"{source}: the model has {spec.obs_dim} observations, {spec.action_dim} actions and "
            f"{spec.reward_dim} objectives; {env_id} has {obs_dim}, {action_dim} and {reward_dim}"
        )
    gap = check_probes(model, report, source)

    preset = PRESETS.get(env_id, {})
    defaults = envs.return_defaults(env_id, env)
    cap = _resolve("max_return", max_return, preset.get("max_return"), defaults.max_return, env_id)
    ref = _resolve("ref_point", ref_point, preset.get("ref_point"), defaults.ref_point, env_id)
    for name, values in (("max_return", cap), ("ref_point", ref)):
        if values.shape != (reward_dim,):
            raise ModelImportError(f"{name} needs {reward_dim} values for {env_id}, got {values.size}")
    if commands_file is not None:
        commands = read_commands(commands_file, reward_dim)
    else:
        limit = getattr(env.spec, "max_episode_steps", None) or 100
        for value in horizons or []:
            if not (value >= 1 and float(value) == int(value)):
                raise ModelImportError(f"--horizon: horizons are positive integers, got {value}")
        commands = grid_commands(ref, cap, grid, horizons or [float(limit)])

    policy = Policy(model, cap.astype(np.float32), low, high)
    points = evaluate_commands(policy, env, commands, list(seeds))
    if commands_file is None:
        points = front_of(points)
    scorer = Scorer(ref, 50, envs.known_front(env_id))
    metrics = scorer.score(points)
    sha = hashlib.sha256(model_path.read_bytes()).hexdigest()
    meta = {
        "env": {"id": env_id, "kwargs": {}},
        "spaces": ckpt.describe_spaces(env, objective_names(env_id, reward_dim)),
        "scaling_factor": [float(x) for x in model.scaling_factor.tolist()],
        "max_return": [float(x) for x in cap],
        "ref_point": [float(x) for x in ref],
        "config": {
            "env_id": env_id,
            "imported_from": "morl-baselines PCN",
            "source_file": model_path.name,
            "source_sha256": sha,
            "source_class": report.get("class"),
            "probe_max_difference": gap,
            "hidden_dim": spec.hidden_dim,
            "front_commands": "file" if commands_file is not None else f"grid {grid} per objective",
            "num_eval_weights": 50,
        },
        "steps": 0,  # the file does not say how long it trained
        "seed": int(seeds[0]),
        "wall_time": float(time.perf_counter() - started),
        "command": command,
        "metrics": {k: (float(v) if np.isfinite(v) else None) for k, v in metrics.items()},
    }
    env.close()
    return ckpt.save_checkpoint(out, model, meta, point_dicts(points))


# --------------------------------------------------------------------------- CLI
def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import",
        help="turn another library's saved model into a checkpoint folder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    kinds = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    m = kinds.add_parser("morl-baselines", help="a model saved by morl-baselines' PCN (PCN.save, a pickled module)")
    m.add_argument("model", type=Path, help="the .pt file PCN.save wrote")
    m.add_argument("--env", required=True, help="the environment id it was trained on")
    m.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    m.add_argument(
        "--trust-pickle",
        action="store_true",
        help="required: unpickling runs code from the file (done in a child process); only for files you trust",
    )
    m.add_argument("--max-return", type=_floats, help="the max_return it was trained with (default: the preset's)")
    m.add_argument("--ref-point", type=_floats, help="hypervolume reference point (default: the documented one)")
    m.add_argument("--commands", type=Path, help="JSON list of {desired_return, desired_horizon} to roll out")
    m.add_argument("--grid", type=int, default=5, help="grid values per objective without --commands (default 5)")
    m.add_argument(
        "--horizon", type=_floats, help="comma-separated desired horizons of the grid (default: the time limit)"
    )
    m.add_argument("--seeds", default="0", help="comma-separated rollout seeds per command (default 0)")
    p.set_defaults(handler=run_import)


def run_import(args: argparse.Namespace) -> int:
    import shlex

    from agent.cli import CLIError

    if not args.trust_pickle:
        raise CLIError(
            f"{args.model} is a pickle, and unpickling runs code from it; "
            "pass --trust-pickle if you trust where it came from (it is unpickled in a child process)"
        )
    if args.grid < 1:
        raise CLIError("--grid must be at least 1")
    try:
        seeds = tuple(int(s) for s in str(args.seeds).split(",") if s.strip())
    except ValueError:
        raise CLIError(f"--seeds: expected comma-separated integers, got {args.seeds!r}") from None
    command = "pcn " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        out = import_morl_pcn(
            args.model,
            args.env,
            args.out,
            args.max_return,
            args.ref_point,
            args.commands,
            args.grid,
            args.horizon,
            seeds or (0,),
            command,
        )
    except ModelImportError as exc:
        raise CLIError(str(exc)) from None
    sys.stdout.write(f"imported {args.model} -> {out}\n")
    return 0


if __name__ == "__main__":  # the child process: `python -I -m agent.importers MODEL OUT_DIR`
    if len(sys.argv) != 3:
        sys.stderr.write("usage: python -m agent.importers MODEL OUT_DIR (run by pcn import)\n")
        raise SystemExit(2)
    os.umask(0o077)
    unpickle_in_child(Path(sys.argv[1]), Path(sys.argv[2]))
