"""`pcn import morl-baselines`: a briefly trained morl-baselines PCN, saved by its own `save`, imported
through the CLI, acts and returns exactly as morl-baselines' own model does on the same commands."""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.checkpoint import load_checkpoint
from agent.cli import main

pytestmark = pytest.mark.slow


def _train_morl_pcn(env_id: str, scaling: list[float], max_return: list[float], steps: int, workdir: Path):
    import mo_gymnasium as mo_gym
    from morl_baselines.multi_policy.pcn.pcn import PCN

    import agent.envs as envs

    env, eval_env = mo_gym.make(env_id), mo_gym.make(env_id)
    np.random.seed(0)
    torch.manual_seed(0)
    morl = PCN(env, scaling_factor=np.array(scaling), hidden_dim=32, batch_size=64, log=False, seed=0, device="cpu")
    cwd = os.getcwd()
    os.chdir(workdir)  # it prints, and may write ./weights/
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            morl.train(
                total_timesteps=steps,
                eval_env=eval_env,
                ref_point=np.asarray(envs.REF_POINTS[env_id]),
                num_er_episodes=10,
                num_step_episodes=5,
                num_model_updates=10,
                max_return=np.array(max_return, dtype=np.float32),
                max_buffer_size=50,
            )
    finally:
        os.chdir(cwd)
    morl.save(filename="pcn", save_dir=str(workdir))
    return morl, eval_env


def _buffer_commands(morl, count: int) -> list[tuple[np.ndarray, float]]:
    episodes = sorted(morl.experience_replay, key=lambda e: e[1])[-count:]
    return [(np.asarray(e[2][0].reward, dtype=np.float32), float(len(e[2]))) for e in episodes]


def _morl_return(morl, env, desired_return, desired_horizon, max_return) -> np.ndarray:
    transitions = morl._run_episode(env, desired_return, np.float32(desired_horizon), max_return, eval_mode=True)
    return np.sum([t.reward for t in transitions], axis=0)


@pytest.mark.parametrize(
    ("env_id", "scaling", "max_return", "steps"),
    [
        ("deep-sea-treasure-v0", [0.1, 0.1, 0.01], [24.0, -1.0], 1500),  # discrete actions
        ("ccdst-v0", [0.2, 0.2, 0.2], [0.0, 6.0], 600),  # continuous actions
    ],
)
def test_imported_policy_acts_and_returns_as_morl_baselines(tmp_path, env_id, scaling, max_return, steps) -> None:
    morl, env = _train_morl_pcn(env_id, scaling, max_return, steps, tmp_path)
    commands = _buffer_commands(morl, 6)
    commands_file = tmp_path / "commands.json"
    commands_file.write_text(json.dumps([{"desired_return": r.tolist(), "desired_horizon": h} for r, h in commands]))
    out = tmp_path / "imported"
    argv = ["import", "morl-baselines", str(tmp_path / "pcn.pt"), "--env", env_id, "--out", str(out)]
    argv += ["--trust-pickle", "--max-return", ",".join(map(str, max_return)), "--commands", str(commands_file)]
    assert main(argv) == 0

    checkpoint = load_checkpoint(out)
    assert checkpoint.meta.config["imported_from"] == "morl-baselines PCN"
    assert checkpoint.meta.max_return == max_return
    policy = checkpoint.policy

    # the same actions for the buffer's own observations and commands
    observations = np.array([t.observation for e in morl.experience_replay for t in e[2]], dtype=np.float32)[:200]
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(commands), size=len(observations))
    desired = np.stack([commands[i][0] for i in picks])
    horizons = np.array([[commands[i][1]] for i in picks], dtype=np.float32)
    with torch.no_grad():
        theirs = morl.model(torch.from_numpy(observations), torch.from_numpy(desired), torch.from_numpy(horizons))
    ours = policy.act(observations, desired, horizons[:, 0])
    if checkpoint.meta.model.continuous:
        low, high = env.action_space.low, env.action_space.high
        np.testing.assert_allclose(ours, np.clip(theirs.numpy(), low, high), atol=1e-6)
    else:
        np.testing.assert_array_equal(ours, theirs.argmax(dim=1).numpy())
        # The action distributions themselves, not only their argmax: after a short training the greedy
        # action can be the same in every one of these states (morl-baselines' warm-up episodes are not
        # seeded), which would make equal argmaxes say little. morl-baselines' head ends in a log-softmax.
        with torch.no_grad():
            logits = policy.model(torch.from_numpy(observations), torch.from_numpy(desired), torch.from_numpy(horizons))
        log_probabilities = torch.log_softmax(logits, dim=1).numpy()
        np.testing.assert_allclose(log_probabilities, theirs.numpy(), rtol=1e-5, atol=1e-5)
        assert np.ptp(theirs.numpy(), axis=0).max() > 1e-3  # the distributions vary over the states

    # the same returns: morl-baselines' own greedy episode against the imported checkpoint's front
    points = checkpoint.front.points
    assert len(points) == len(commands)
    for (desired_return, horizon), point in zip(commands, points, strict=True):
        assert point.desired_return == pytest.approx(desired_return.tolist())
        expected = _morl_return(morl, env, desired_return, horizon, np.array(max_return, dtype=np.float32))
        np.testing.assert_allclose(point.achieved_return, expected, atol=1e-5)


def test_import_refuses_a_pickle_without_trust_and_unpickles_only_in_a_child(tmp_path, capsys) -> None:
    marker = tmp_path / "ran"
    payload = tmp_path / "evil.pt"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    torch.save({"model": Payload()}, payload)
    argv = ["import", "morl-baselines", str(payload), "--env", "ccdst-v0", "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "out").exists()

    # trusted, it runs in the child process, which finds no torch module: one line, exit 2, nothing written
    assert main([*argv, "--trust-pickle"]) == 2
    err = capsys.readouterr().err.strip()
    assert marker.exists() and len(err.splitlines()) == 1 and "not a torch module" in err
    assert not (tmp_path / "out").exists()


def test_import_refuses_a_network_other_than_morl_baselines_default(tmp_path, capsys) -> None:
    model = torch.nn.Sequential(torch.nn.Linear(2, 4))
    torch.save(model, tmp_path / "other.pt")
    argv = ["import", "morl-baselines", str(tmp_path / "other.pt"), "--env", "ccdst-v0", "--out", str(tmp_path / "o")]
    assert main([*argv, "--trust-pickle"]) == 2
    assert "not morl-baselines' default PCN model" in capsys.readouterr().err


def test_grid_commands_span_reference_point_to_max_return() -> None:
    from agent.importers import grid_commands

    commands = grid_commands(np.array([0.0, -50.0]), np.array([24.0, -1.0]), 4, [100.0])
    assert len(commands) == 16
    returns = np.stack([r for r, _ in commands])
    assert returns[:, 0].min() == pytest.approx(6.0) and returns[:, 0].max() == pytest.approx(24.0)
    assert returns[:, 1].min() == pytest.approx(-37.75) and returns[:, 1].max() == pytest.approx(-1.0)
    assert {h for _, h in commands} == {100.0}
    assert len(grid_commands(np.zeros(2), np.ones(2), 3, [5.0, 10.0])) == 18
