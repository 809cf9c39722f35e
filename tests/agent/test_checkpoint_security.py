"""What a hostile checkpoint cannot do (issue 16): choose code, exhaust memory, lose a save."""

from __future__ import annotations

import pytest

from agent.envs import require_registered_env_id, require_safe_env_kwargs


@pytest.mark.parametrize(
    "env_id",
    ["ccdst-v0", "mo-lunar-lander-continuous-deterministic-v0", "mo-lunar-lander-continuous-v3", "mo-hopper-v5"],
)
def test_registered_ids_are_allowed(env_id: str) -> None:
    assert require_registered_env_id(env_id) == env_id


@pytest.mark.parametrize("env_id", ["this:Nothing-v0", "payload:Env-v0", "agent.envs.ccdst:ContinuousConvexDST"])
def test_ids_with_a_module_part_are_refused(env_id: str) -> None:
    with pytest.raises(ValueError, match="names a module") as info:
        require_registered_env_id(env_id)
    assert "\n" not in str(info.value)


def test_unregistered_ids_are_refused_with_close_matches() -> None:
    with pytest.raises(ValueError, match=r"not registered.*did you mean ccdst-v0") as info:
        require_registered_env_id("ccdst-v1")
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="mo-hopper-v5"):
        require_registered_env_id("mo-hoper-v5")
    with pytest.raises(ValueError, match="not registered"):
        require_registered_env_id("Nothing-v0\nInjected log line")


def test_safe_kwargs_pass_through() -> None:
    kwargs = {"continuous": True, "gravity": -9.8, "max_episode_steps": 200, "dst_map": [[0, 1], [2, None]]}
    assert require_safe_env_kwargs(kwargs) == kwargs


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"env_id": "this:Nothing-v0"}, "str values are not allowed"),
        ({"entry_point": {"a": 1}}, "dict values are not allowed"),
        ({"render_mode": None}, "chosen by the caller"),
        ({"_private": 1}, "not a plain identifier"),
        ({"x y": 1}, "not a plain identifier"),
        ({"big": 10**5000}, "out of range"),
        ({"nan": float("nan")}, "finite"),
        ({"deep": [[[1]]]}, "nest at most"),
        ({"long": [0] * 10_001}, "more than 10000"),
        ({"strings": [1, "os"]}, "str values are not allowed"),
    ],
)
def test_unsafe_kwargs_are_refused(kwargs: dict, fragment: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=fragment):
        require_safe_env_kwargs(kwargs)
