"""Deterministic variants of two stochastic mo-gymnasium environments, as used in the thesis.

PCN assumes that a command, played again, returns the same return; the thesis therefore also
evaluates on lunar lander and mountain car with their randomness removed (section 2.1.2-2.1.3).

Both variants still honour Gymnasium's seeding contract: ``reset(seed=s)`` seeds ``np_random``
from ``s`` as usual (and ``check_env`` verifies that), but the dynamics never read it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import gymnasium
import numpy as np
from gymnasium.utils import EzPickle, seeding
from mo_gymnasium.envs.continuous_mountain_car.continuous_mountain_car import MOContinuousMountainCar
from mo_gymnasium.envs.lunar_lander.lunar_lander import MOLunarLander

T = TypeVar("T")

#: The seed of the lander's physics: it fixes the terrain, the initial push and the engines'
#: dispersion sequence. Any value gives a deterministic task; 0 is the one this project trains on.
LUNAR_LANDER_PHYSICS_SEED = 0
#: The bottom of the mountain car's valley: the track's height is sin(3x), lowest at x = -pi/6.
VALLEY_BOTTOM = -math.pi / 6.0


class DeterministicMOLunarLander(MOLunarLander):
    """mo-gymnasium's lunar lander with the same terrain and initial push in every episode.

    The parent draws the terrain and the initial push at reset, and the engines' dispersion at
    every step, from ``np_random``. Here all of those come from a separate generator that is
    re-seeded with ``physics_seed`` at each reset, so an action sequence always produces the same
    trajectory and return whatever seed is passed to ``reset``.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        continuous: bool = True,
        gravity: float = -10.0,
        enable_wind: bool = False,
        wind_power: float = 15.0,
        turbulence_power: float = 1.5,
        physics_seed: int = LUNAR_LANDER_PHYSICS_SEED,
    ) -> None:
        super().__init__(
            render_mode=render_mode,
            continuous=continuous,
            gravity=gravity,
            enable_wind=enable_wind,
            wind_power=wind_power,
            turbulence_power=turbulence_power,
        )
        # Re-recorded so that pickling and copying keep physics_seed too.
        EzPickle.__init__(
            self,
            render_mode=render_mode,
            continuous=continuous,
            gravity=gravity,
            enable_wind=enable_wind,
            wind_power=wind_power,
            turbulence_power=turbulence_power,
            physics_seed=physics_seed,
        )
        self.physics_seed = physics_seed
        self._physics_rng, _ = seeding.np_random(physics_seed)
        self._physics_active = False

    def _with_physics_rng(self, call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """`call(*args, **kwargs)` with the parent's code, which reads ``self.np_random``, drawing from
        the physics generator. Plain swap and restore: a generator-based context manager here cost
        8 us of every 77 us step of training."""
        if self._physics_active:  # the parent's reset calls step: already swapped
            return call(*args, **kwargs)
        user_rng, self._np_random, self._physics_active = self._np_random, self._physics_rng, True
        try:
            return call(*args, **kwargs)
        finally:
            self._np_random, self._physics_active = user_rng, False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset to the one fixed terrain and initial push; ``seed`` only seeds ``np_random``."""
        # Seed the user-facing generator here; the parent's reset below then receives no seed, so
        # its own call to Env.reset leaves the generators alone.
        gymnasium.Env.reset(self, seed=seed)
        self._physics_rng, _ = seeding.np_random(self.physics_seed)
        return self._with_physics_rng(super().reset, seed=None, options=options)

    def step(self, action: Any) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:
        """The parent's step, with the engines' dispersion drawn from the physics generator."""
        return self._with_physics_rng(super().step, action)


class DeterministicMOContinuousMountainCar(MOContinuousMountainCar):
    """mo-gymnasium's continuous mountain car, always starting at rest at the valley's bottom.

    The parent starts at a uniformly random position in [-0.6, -0.4]; here it is always
    x = -pi/6 (about -0.5236) with velocity 0, as in the thesis. ``options`` are ignored: the start
    is the point of this variant.
    """

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at the bottom of the valley, at rest; ``seed`` only seeds ``np_random``."""
        # A zero-width reset range makes the parent's uniform draw return exactly the bottom, so
        # its own bookkeeping (seeding, human rendering) runs unchanged.
        return super().reset(seed=seed, options={"low": VALLEY_BOTTOM, "high": VALLEY_BOTTOM})

    def step(self, action: Any) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:
        """The parent's step, returning a copy: the parent hands out its state array itself."""
        observation, reward, terminated, truncated, info = super().step(action)
        return np.array(observation, dtype=np.float32), reward, terminated, truncated, info
