"""PCNConfig.validate names what is wrong; every preset is valid; the field machinery reads the class."""

from __future__ import annotations

from typing import Any

import pytest

from agent.config import NOISE_STRATEGIES, PRESETS, PCNConfig, field_docs, literal_choices, preset_config


@pytest.mark.parametrize("env_id", sorted(PRESETS))
def test_every_preset_is_a_valid_config(env_id: str) -> None:
    config = preset_config(env_id)
    assert config.env_id == env_id
    for name, value in PRESETS[env_id].items():
        assert getattr(config, name) == value


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"noise_strategy": "brown"}, "noise_strategy must be one of ('none', 'mix', "),
        ({"random_episodes_noise": "gaussian"}, "random_episodes_noise must be one of ('uniform', 'pink')"),
        ({"sample_by": "batch"}, "sample_by must be one of ('episode', 'step'), got 'batch'"),
        ({"batch_size": 0}, "batch_size must be positive, got 0"),
        ({"hidden_dim": -1}, "hidden_dim must be positive"),
        ({"max_buffer_size": 0}, "max_buffer_size must be positive"),
        ({"num_model_updates": -1}, "must be >= 0"),
        ({"gamma": 1.5}, "gamma must be in [0, 1]"),
        ({"eval_command_samples": -1}, "eval_command_samples must be >= 0, got -1"),
        ({"front_fraction": 1.5}, "front_fraction must be in [0, 1], got 1.5"),
        ({"polish_updates": -1}, "polish_updates must be >= 0, got -1"),
        ({"settle_rounds": -2}, "settle_rounds must be >= 0, got -2"),
        ({"ema_decay": 1.0}, "ema_decay must be in [0, 1), got 1.0"),
        ({"command_features": 5000}, "command_features must be in [0, 4096], got 5000"),
        ({"command_feature_scale": 0.0}, "command_feature_scale must be in (0, 1000], got 0.0"),
        ({"command_feature_scale": float("inf")}, "command_feature_scale must be in (0, 1000], got inf"),
        ({"learning_rate_schedule": "step"}, "learning_rate_schedule must be one of ('constant', 'linear', 'cosine')"),
        ({"learning_rate_decay_start": 1.0}, "learning_rate_decay_start must be in [0, 1), got 1.0"),
        ({"learning_rate_final": -0.5}, "learning_rate_final must be in [0, 1], got -0.5"),
        ({"learning_rate": 0.0}, "learning_rate must be positive"),
        ({"eval_every_late": -1}, "eval_every and eval_every_late must be >= 0, got 5000 and -1"),
        ({"eval_late_start": 1.5}, "eval_late_start must be in [0, 1], got 1.5"),
    ],
)
def test_validate_rejects_with_the_field_named(changes: dict[str, Any], message: str) -> None:
    config = PCNConfig(**changes)
    with pytest.raises(ValueError) as error:
        config.validate()
    assert message in str(error.value)


def test_a_presets_held_draw_goes_with_its_strategy_when_another_one_is_chosen() -> None:
    lander = "mo-lunar-lander-continuous-deterministic-v0"
    config = preset_config(lander)
    assert (config.noise_strategy, config.noise_hold, config.feedback_gain) == ("feedback", 16, 1.0)
    assert preset_config(lander, noise_strategy="feedback").noise_hold == 16  # the preset's own strategy
    assert preset_config(lander, noise_hold=4).noise_hold == 4
    for strategy in ("mix", "gaussian", "pink", "epsilon"):
        config = preset_config(lander, noise_strategy=strategy)
        assert (config.noise_strategy, config.noise_hold) == (strategy, 1)
    # the preset before the feedback policies: the mix with its draw held, asked for both
    assert preset_config(lander, noise_strategy="mix", noise_hold=16).noise_hold == 16
    # asked for both, the hold and a strategy it does not apply to, it is refused as before
    with pytest.raises(ValueError, match="noise_hold applies to the mix and feedback strategies only, not 'pink'"):
        preset_config(lander, noise_strategy="pink", noise_hold=16)
    # the thesis grid's static Gaussian noise on the lander preset
    assert preset_config(lander, noise_strategy="gaussian", noise_start=0.1).noise_hold == 1
    # a preset without a strategy of its own (CCDST's is gaussian) is unaffected by asking for its own
    assert preset_config("ccdst-v0", noise_strategy="gaussian").noise_hold == 1


def test_only_deterministic_presets_settle_their_fronts() -> None:
    from agent.reliability import DETERMINISTIC_ENV_IDS

    settling = {env_id for env_id in PRESETS if preset_config(env_id).settle_rounds}
    assert settling == {"mo-lunar-lander-continuous-deterministic-v0", "mo-mountaincarcontinuous-deterministic-v0"}
    assert settling <= set(DETERMINISTIC_ENV_IDS)
    # the stochastic lander shares everything else with its deterministic variant but the evaluation cadence
    # and its exploration, the mix drawing afresh every step (the stochastic mountain car does not keep its
    # best evaluation either)
    stochastic = preset_config("mo-lunar-lander-continuous-v3").to_dict()
    deterministic = preset_config("mo-lunar-lander-continuous-deterministic-v0").to_dict()
    differing = {k for k in stochastic if stochastic[k] != deterministic[k]}
    assert differing == {
        "env_id",
        "settle_rounds",
        "settle_horizons",
        "eval_every",
        "noise_strategy",
        "noise_hold",
        "feedback_gain",
        "command_features",
        "command_feature_scale",
        "polish_updates",
        "noise_ladder",
    }
    assert (stochastic["eval_every"], deterministic["eval_every"]) == (20_000, 10_000)
    assert (stochastic["command_features"], deterministic["command_features"]) == (0, 128)
    assert (stochastic["polish_updates"], deterministic["polish_updates"]) == (0, 500)
    assert (stochastic["noise_ladder"], deterministic["noise_ladder"]) == (1.0, 3.0)
    assert (stochastic["noise_strategy"], deterministic["noise_strategy"]) == ("mix", "feedback")
    assert (stochastic["noise_hold"], deterministic["noise_hold"]) == (1, 16)
    assert not preset_config("mo-lunar-lander-continuous-v3").settle_horizons


def test_the_defaults_and_the_edges_of_each_range_are_valid() -> None:
    PCNConfig().validate()
    PCNConfig(gamma=0.0, front_fraction=1.0, ema_decay=0.0, num_model_updates=0, eval_command_samples=0).validate()
    for strategy in NOISE_STRATEGIES:
        PCNConfig(noise_strategy=strategy).validate()


def test_choice_fields_are_literals_and_every_field_is_documented() -> None:
    choices = literal_choices()
    assert (
        choices["noise_strategy"]
        == NOISE_STRATEGIES
        == ("none", "mix", "feedback", "uniform", "gaussian", "epsilon", "pink")
    )
    assert choices["sample_by"] == ("episode", "step") and choices["random_episodes_noise"] == ("uniform", "pink")
    docs = field_docs()
    assert set(docs) == set(PCNConfig.__dataclass_fields__)
    assert docs["crowding_threshold"] == "Episodes whose crowding distance is at most this are penalised when pruning."


def test_from_dict_refuses_unknown_fields_and_round_trips() -> None:
    with pytest.raises(ValueError, match=r"unknown config fields: \['learning_rat'\]"):
        PCNConfig.from_dict({"learning_rat": 0.1})
    config = preset_config("ccdst-v0", seed=3)
    assert PCNConfig.from_dict(config.to_dict()) == config
