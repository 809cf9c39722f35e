"""The throughput benchmark times this PCN in morl-baselines' configuration, whatever the lander preset gains.

Until this test was added the benchmark took every field it did not name from the lander preset, so after the preset
gained command features and polishing it timed a bigger network than the peer's; these tests fail if a
preset field leaks into the benchmark again, or if `pcn train`'s flags and the in-process run disagree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from agent.cli import build_parser, config_from_args
from agent.config import PRESETS, PCNConfig, preset_config


@pytest.fixture(scope="module")
def bench(bench_script: Callable[[str], ModuleType]) -> ModuleType:
    return bench_script("train_throughput")


def test_the_benchmark_pins_every_preset_field_it_does_not_name_to_the_default(bench: ModuleType) -> None:
    fields = bench.bench_fields(1000, 3)
    config = preset_config(bench.ENV_ID, **fields)
    defaults = PCNConfig(env_id=bench.ENV_ID)
    preset = PRESETS[bench.ENV_ID]
    # the preset does set these, so the test would catch them leaking
    assert preset["command_features"] == 128 and preset["polish_updates"] > 0 and preset["noise_ladder"] > 1
    for name in preset:
        expected = fields[name] if name in fields else getattr(defaults, name)
        assert getattr(config, name) == expected, name
    # morl-baselines' PCN: a linear command embedding, no polishing, one noise ratio, no settling,
    # its hyperparameters and its linear MSE head
    assert (config.command_features, config.polish_updates, config.noise_ladder) == (0, 0, 1.0)
    assert (config.settle_rounds, config.keep_best, config.min_exploration_ratio) == (0, False, 0.0)
    assert (config.hidden_dim, config.batch_size, config.num_step_episodes, config.num_model_updates) == (
        64,
        256,
        10,
        50,
    )
    assert (config.action_head, config.tanh_output, config.quantize_actions) == ("mse", False, False)
    assert (config.noise_strategy, config.noise_start, config.exploration_cutoff) == ("gaussian", 0.1, 0)
    assert (config.total_timesteps, config.seed) == (1000, 3)


def test_pcn_train_flags_give_the_in_process_configuration(bench: ModuleType, tmp_path: Path) -> None:
    argv = bench.pcn_train_argv(1000, 3, tmp_path / "ck")
    assert Path(argv[0]).name == "pcn" and argv[1] == "train"
    args = build_parser().parse_args(argv[1:])
    from_flags = dataclasses.asdict(config_from_args(args))
    in_process = dataclasses.asdict(preset_config(bench.ENV_ID, **bench.bench_fields(1000, 3)))
    assert from_flags == in_process
    assert args.out == tmp_path / "ck" and args.no_store


def test_a_seed_of_morl_baselines_pcn_repeats_its_run(bench: ModuleType) -> None:
    """Its `seed` does not seed the action space its warm-up samples; unseeded, two runs of one seed differ
    (and take different times, since its evaluation replays what its buffer holds)."""
    runs = []
    for seed in (3, 3, 4):
        agent_, eval_env = bench.morl_baselines_agent(seed, training_only=True)
        bench.train_morl_baselines(agent_, eval_env, 2500)
        returns = sorted(tuple(float(x) for x in episode[2][0].reward) for episode in agent_.experience_replay)
        runs.append((agent_.global_step, returns))
    assert runs[0][0] > 2500 and len(runs[0][1]) >= 20
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]
