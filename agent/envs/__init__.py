"""The thesis environments, registered with Gymnasium on import.

After ``import agent`` (or ``import agent.envs``), ``gymnasium.make(id)`` and
``mo_gymnasium.make(id)`` both work for every id in ENV_IDS:

- ``ccdst-v0``: the continuous convex Deep Sea Treasure (``agent.envs.ccdst``), 2 objectives;
- ``mo-lunar-lander-continuous-deterministic-v0``: mo-gymnasium's continuous lunar lander with a
  fixed terrain, initial push and engine dispersion (``agent.envs.deterministic``), 4 objectives;
- ``mo-mountaincarcontinuous-deterministic-v0``: mo-gymnasium's continuous mountain car started at
  rest at the valley's bottom, 2 objectives.

Registration uses entry-point strings, so importing this package loads neither Box2D nor
mo-gymnasium's environment zoo; they load when an environment is made.

Every other mo-gymnasium id works too: ``require_registered_env_id`` (which every door calls before
making an id) imports mo_gymnasium, whose import registers its ids. Reference points, known fronts
and the defaults a bounded reward space implies are here and in ``agent.envs.mo_gym``.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np

from agent.envs.front import CCDST_REF_POINT, CCDST_TRUE_HYPERVOLUME, ccdst_true_front
from agent.envs.mo_gym import (
    DEEP_SEA_TREASURE_ID,
    MINECART_DETERMINISTIC_ID,
    MINECART_ID,
    mo_gym_known_front,
    return_bounds,
)

CCDST_ID = "ccdst-v0"
LUNAR_LANDER_DETERMINISTIC_ID = "mo-lunar-lander-continuous-deterministic-v0"
MOUNTAIN_CAR_DETERMINISTIC_ID = "mo-mountaincarcontinuous-deterministic-v0"
LUNAR_LANDER_ID = "mo-lunar-lander-continuous-v3"
MOUNTAIN_CAR_ID = "mo-mountaincarcontinuous-v0"
HOPPER_ID = "mo-hopper-v5"
HALF_CHEETAH_ID = "mo-halfcheetah-v5"
SWIMMER_ID = "mo-swimmer-v5"
#: mo-gymnasium's MuJoCo tasks with presets; they need the `mujoco` extra (pcn-explorer[mujoco]).
MUJOCO_IDS: tuple[str, ...] = (HOPPER_ID, HALF_CHEETAH_ID, SWIMMER_ID)

#: The environments this package registers.
ENV_IDS: tuple[str, ...] = (CCDST_ID, LUNAR_LANDER_DETERMINISTIC_ID, MOUNTAIN_CAR_DETERMINISTIC_ID)

# The vector reward would make Gymnasium's passive checker warn on every make; mo-gymnasium's own
# make disables it for the same reason, so these registrations do too. The time limits are the
# ones mo-gymnasium registers for the stochastic originals. CCDST has none: its six-step horizon
# is part of the MDP and ends episodes with terminated=True.
_REGISTRATIONS: dict[str, dict[str, Any]] = {
    CCDST_ID: {
        "entry_point": "agent.envs.ccdst:ContinuousConvexDST",
        "disable_env_checker": True,
    },
    LUNAR_LANDER_DETERMINISTIC_ID: {
        "entry_point": "agent.envs.deterministic:DeterministicMOLunarLander",
        "max_episode_steps": 1000,
        "kwargs": {"continuous": True},
        "disable_env_checker": True,
    },
    MOUNTAIN_CAR_DETERMINISTIC_ID: {
        "entry_point": "agent.envs.deterministic:DeterministicMOContinuousMountainCar",
        "max_episode_steps": 999,
        "disable_env_checker": True,
    },
}


def register_envs() -> None:
    """Register ENV_IDS with Gymnasium; safe to call again (already registered ids are skipped)."""
    for env_id, spec in _REGISTRATIONS.items():
        if env_id not in gymnasium.envs.registry:
            gymnasium.register(id=env_id, **spec)


register_envs()

# MuJoCo picks its OpenGL backend from MUJOCO_GL when gymnasium's renderer first imports it. Without a
# display glfw opens no window and osmesa fails here, so headless frames default to EGL.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"


def _register_known_envs() -> None:
    """Register this project's environments and mo-gymnasium's (its import registers them)."""
    register_envs()
    import mo_gymnasium  # noqa: F401  (registers mo-gymnasium's ids; loads no environment module)


def require_registered_env_id(env_id: str) -> str:
    """Return ``env_id`` if Gymnasium may make it from untrusted data (a checkpoint, a request).

    Only ids already in Gymnasium's registry (this project's, mo-gymnasium's, Gymnasium's own) are
    allowed, and none with a module part: ``gymnasium.make("module:Env-v0")`` imports ``module``,
    so an id like that would let a file choose code. Raises ValueError with a one-line message
    that names close matches.
    """
    if not isinstance(env_id, str) or not env_id or len(env_id) > 200:
        raise ValueError(f"environment id {str(env_id)[:60]!r} is not a registered id")
    printable = env_id.encode("unicode_escape").decode("ascii")
    if ":" in env_id:
        raise ValueError(
            f"environment id {printable!r} names a module (the part before ':'); "
            "only registered ids without a module part may be made"
        )
    _register_known_envs()
    registry = gymnasium.envs.registry
    if env_id not in registry:
        close = difflib.get_close_matches(env_id, list(registry), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"environment id {printable!r} is not registered with Gymnasium{hint}")
    return env_id


#: Most list elements (nested lists counted) one environment keyword argument may hold.
MAX_ENV_KWARG_ITEMS = 10_000
_MAX_ENV_KWARG_DEPTH = 2
_MAX_ENV_KWARG_INT = 10**12


def _check_kwarg_value(name: str, value: Any, depth: int, budget: list[int]) -> None:
    if value is None or isinstance(value, bool):
        return
    if isinstance(value, int):
        if abs(value) > _MAX_ENV_KWARG_INT:
            raise ValueError(f"environment keyword '{name}': integer out of range")
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"environment keyword '{name}': values must be finite")
        return
    if isinstance(value, list):
        if depth >= _MAX_ENV_KWARG_DEPTH:
            raise ValueError(f"environment keyword '{name}': lists nest at most {_MAX_ENV_KWARG_DEPTH} deep")
        budget[0] -= len(value)
        if budget[0] < 0:
            raise ValueError(f"environment keyword '{name}': more than {MAX_ENV_KWARG_ITEMS} values")
        for item in value:
            _check_kwarg_value(name, item, depth + 1, budget)
        return
    # Strings are refused on purpose: an environment or wrapper may treat one as an entry point,
    # a module or a path (shimmy's compatibility envs make an env from a string id, for example).
    raise ValueError(
        f"environment keyword '{name}': {type(value).__name__} values are not allowed "
        "(only numbers, booleans, null and lists of them)"
    )


def require_safe_env_kwargs(kwargs: Any) -> dict[str, Any]:
    """Return ``kwargs`` if they may be passed to ``gymnasium.make`` from untrusted data.

    Allowed: keys that are Python identifiers not starting with '_' (``render_mode`` is the
    caller's to choose); values that are null, booleans, finite numbers (integers up to 1e12 in
    magnitude) or lists of them, nested at most two deep and holding at most MAX_ENV_KWARG_ITEMS
    values in all. No strings and no objects: nothing in the data can name code. Raises ValueError
    with a one-line message.
    """
    if not isinstance(kwargs, dict):
        raise ValueError("environment keywords must be an object")
    if len(kwargs) > 64:
        raise ValueError("environment keywords: more than 64 keys")
    budget = [MAX_ENV_KWARG_ITEMS]
    for name, value in kwargs.items():
        if not isinstance(name, str) or not name.isidentifier() or name.startswith("_") or len(name) > 64:
            raise ValueError(f"environment keyword {str(name)[:64]!r} is not a plain identifier")
        if name == "render_mode":
            raise ValueError("environment keyword 'render_mode' is chosen by the caller, not the data")
        _check_kwarg_value(name, value, 0, budget)
    return dict(kwargs)


def _frozen(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)  # shared module state: nobody may move a reference point
    return array


#: Hypervolume reference points (maximisation), from DESIGN.md; the stochastic originals share
#: their deterministic variants' points so results on both are comparable.
REF_POINTS: dict[str, np.ndarray] = {
    CCDST_ID: CCDST_REF_POINT,
    LUNAR_LANDER_DETERMINISTIC_ID: _frozen([-101.0, -1001.0, -101.0, -101.0]),
    LUNAR_LANDER_ID: _frozen([-101.0, -1001.0, -101.0, -101.0]),
    MOUNTAIN_CAR_DETERMINISTIC_ID: _frozen([-1000.0, -1000.0]),
    MOUNTAIN_CAR_ID: _frozen([-1000.0, -1000.0]),
    # The original PCN's benchmarks, with the points its paper and morl-baselines' examples use:
    # (treasure, time) and (ore 1, ore 2, fuel).
    DEEP_SEA_TREASURE_ID: _frozen([0.0, -50.0]),
    MINECART_ID: _frozen([0.0, 0.0, -200.0]),
    MINECART_DETERMINISTIC_ID: _frozen([0.0, 0.0, -200.0]),
    # MuJoCo (1,000-step limit): -100 on velocity and height, as morl-baselines' MuJoCo examples use,
    # and the exact worst return on a control-cost objective: minus the squared action bounds (1 per
    # actuator) summed over 1,000 steps; hopper's cost carries its +1 survival bonus, so at worst -2
    # a step.
    HOPPER_ID: _frozen([-100.0, -100.0, -2000.0]),
    HALF_CHEETAH_ID: _frozen([-100.0, -6000.0]),
    SWIMMER_ID: _frozen([-100.0, -2000.0]),
}


def known_front(env_id: str) -> np.ndarray | None:
    """The true Pareto front of ``env_id`` as (n, objectives), or None where it is not known.

    CCDST's front is derived in ``agent.envs.front``; Deep Sea Treasure's and Minecart's come from
    mo-gymnasium's ``pareto_front`` (``agent.envs.mo_gym``). IGD, additive epsilon and the
    hypervolume ratio need it, hypervolume does not.
    """
    if env_id == CCDST_ID:
        return ccdst_true_front()
    front = mo_gym_known_front(env_id)
    return None if front is None else front.copy()


@dataclass(frozen=True)
class ReturnDefaults:
    """What a run on an environment uses when the config leaves ref_point, max_return or
    scaling_factor unset: the documented value, else the one derived from the reward space
    (``agent.envs.mo_gym``), else None (the caller must ask for the flag)."""

    ref_point: np.ndarray | None
    max_return: np.ndarray | None
    scaling_factor: np.ndarray | None


#: The flag of `pcn train` that sets each value a run needs.
RETURN_DEFAULT_FLAGS = {"ref_point": "--ref-point", "max_return": "--max-return", "scaling_factor": "--scaling-factor"}


def return_defaults(env_id: str, env: gymnasium.Env) -> ReturnDefaults:
    """The reference point, max return and scaling factor `env` implies (see ``agent.envs.mo_gym``)."""
    bounds = return_bounds(env)
    documented = REF_POINTS.get(env_id)
    return ReturnDefaults(
        ref_point=documented.copy() if documented is not None else (bounds.ref_point() if bounds else None),
        max_return=bounds.max_return() if bounds else None,
        scaling_factor=bounds.scaling_factor() if bounds else None,
    )


def missing_value_message(env_id: str, name: str) -> str:
    """One line saying which flag to pass where a value cannot be derived for `env_id`."""
    return (
        f"{env_id}: cannot derive {name} (its reward space or time limit is unbounded); "
        f"pass {RETURN_DEFAULT_FLAGS[name]}"
    )


__all__ = [
    "CCDST_ID",
    "CCDST_REF_POINT",
    "CCDST_TRUE_HYPERVOLUME",
    "DEEP_SEA_TREASURE_ID",
    "ENV_IDS",
    "HALF_CHEETAH_ID",
    "HOPPER_ID",
    "LUNAR_LANDER_DETERMINISTIC_ID",
    "LUNAR_LANDER_ID",
    "MINECART_DETERMINISTIC_ID",
    "MINECART_ID",
    "MOUNTAIN_CAR_DETERMINISTIC_ID",
    "MOUNTAIN_CAR_ID",
    "MUJOCO_IDS",
    "REF_POINTS",
    "RETURN_DEFAULT_FLAGS",
    "SWIMMER_ID",
    "ReturnDefaults",
    "known_front",
    "missing_value_message",
    "register_envs",
    "require_registered_env_id",
    "require_safe_env_kwargs",
    "return_defaults",
]
