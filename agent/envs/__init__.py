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
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from agent.envs.front import CCDST_REF_POINT, CCDST_TRUE_HYPERVOLUME, ccdst_true_front

CCDST_ID = "ccdst-v0"
LUNAR_LANDER_DETERMINISTIC_ID = "mo-lunar-lander-continuous-deterministic-v0"
MOUNTAIN_CAR_DETERMINISTIC_ID = "mo-mountaincarcontinuous-deterministic-v0"
LUNAR_LANDER_ID = "mo-lunar-lander-continuous-v3"
MOUNTAIN_CAR_ID = "mo-mountaincarcontinuous-v0"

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
}


def known_front(env_id: str) -> np.ndarray | None:
    """The true Pareto front of ``env_id`` as (n, objectives), or None where it is not known.

    Only CCDST's front is known exactly (derived in ``agent.envs.front``); IGD and additive epsilon
    need it, hypervolume does not.
    """
    if env_id == CCDST_ID:
        return ccdst_true_front()
    return None


__all__ = [
    "CCDST_ID",
    "CCDST_REF_POINT",
    "CCDST_TRUE_HYPERVOLUME",
    "ENV_IDS",
    "LUNAR_LANDER_DETERMINISTIC_ID",
    "LUNAR_LANDER_ID",
    "MOUNTAIN_CAR_DETERMINISTIC_ID",
    "MOUNTAIN_CAR_ID",
    "REF_POINTS",
    "known_front",
    "register_envs",
]
