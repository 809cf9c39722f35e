"""Human-readable objective names, shown by the dashboard and stored in checkpoints."""

from __future__ import annotations

OBJECTIVE_NAMES: dict[str, list[str]] = {
    "ccdst-v0": ["time", "treasure"],
    "mo-lunar-lander-continuous-deterministic-v0": [
        "landing",
        "shaping",
        "main engine fuel",
        "side engine fuel",
    ],
    "mo-lunar-lander-continuous-v3": ["landing", "shaping", "main engine fuel", "side engine fuel"],
    "mo-mountaincarcontinuous-deterministic-v0": ["time", "fuel"],
    "mo-mountaincarcontinuous-v0": ["time", "fuel"],
    "deep-sea-treasure-v0": ["treasure", "time"],
    "minecart-v0": ["ore 1", "ore 2", "fuel"],
    "minecart-deterministic-v0": ["ore 1", "ore 2", "fuel"],
    "mo-hopper-v5": ["forward", "height", "control cost"],
    "mo-halfcheetah-v5": ["forward", "control cost"],
    "mo-swimmer-v5": ["forward", "control cost"],
}


def objective_names(env_id: str, reward_dim: int) -> list[str]:
    """Known names for the env's objectives, else objective 1..d."""
    names = OBJECTIVE_NAMES.get(env_id)
    if names is not None and len(names) == reward_dim:
        return list(names)
    return [f"objective {i + 1}" for i in range(reward_dim)]
