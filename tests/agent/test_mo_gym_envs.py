"""mo-gymnasium's environments through this project's doors: ids, defaults, known fronts, presets, MuJoCo."""

from __future__ import annotations

import base64
import io
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

import agent.envs as envs
from agent.cli import main
from agent.config import PRESETS, preset_config
from agent.envs.mo_gym import return_bounds
from agent.store import RunStore


def _make(env_id: str):
    from agent.pcn import make_env

    return make_env(env_id)


# --------------------------------------------------------------------------- ids
def test_an_unknown_id_is_one_line_with_close_matches_exit_2_and_no_run(tmp_path: Path, capsys) -> None:
    store = tmp_path / "store.sqlite"
    argv = ["train", "--env", "deep-sea-treasur-v0", "--steps", "100", "--out", str(tmp_path / "c")]
    code = main([*argv, "--store", str(store), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "deep-sea-treasure-v0" in err, err
    assert not (tmp_path / "c").exists()
    if store.exists():  # nothing recorded, not even a failed run
        with sqlite3.connect(store) as db:
            assert db.execute("select count(*) from runs").fetchone()[0] == 0


def test_compare_refuses_an_unknown_id_in_one_line(tmp_path: Path, capsys) -> None:
    code = main(["compare", "--envs", "mo-hoper-v5", "--seeds", "0", "--steps", "10", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "mo-hopper-v5" in err, err
    assert list(tmp_path.iterdir()) == []


def test_mo_gymnasium_ids_are_made_without_importing_it_first() -> None:
    env = _make("minecart-deterministic-v0")  # registered by mo-gymnasium's import, done by make_env
    assert env.unwrapped.reward_space.shape == (3,)
    env.close()


# --------------------------------------------------------------------------- defaults
def test_defaults_derived_from_the_reward_space_and_time_limit() -> None:
    env = _make("four-room-v0")  # rewards in [0, 1] on three objectives, 200 steps, no preset or point
    bounds = return_bounds(env)
    assert bounds is not None and bounds.horizon == 200
    np.testing.assert_array_equal(bounds.worst, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(bounds.best, [200.0, 200.0, 200.0])
    defaults = envs.return_defaults("four-room-v0", env)
    np.testing.assert_array_equal(defaults.ref_point, [-1.0, -1.0, -1.0])
    np.testing.assert_array_equal(defaults.max_return, [200.0, 200.0, 200.0])
    np.testing.assert_allclose(defaults.scaling_factor, [1 / 200, 1 / 200, 1 / 200, 1 / 200])
    env.close()

    # a step cost (-1 every step, as Deep Sea Treasure's time): at best -1, at worst -100
    env = _make("deep-sea-treasure-v0")
    bounds = return_bounds(env)
    np.testing.assert_array_equal(bounds.worst, [0.0, -100.0])
    np.testing.assert_allclose(bounds.best, [2370.0, -1.0], rtol=1e-6)
    # the documented reference point wins over the derived one
    np.testing.assert_array_equal(envs.return_defaults("deep-sea-treasure-v0", env).ref_point, [0.0, -50.0])
    env.close()


def test_a_value_that_cannot_be_derived_names_its_flag(tmp_path: Path, capsys) -> None:
    # water-reservoir-v0: rewards unbounded below and no time limit, no preset
    store = tmp_path / "store.sqlite"
    argv = ["train", "--env", "water-reservoir-v0", "--steps", "100", "--out", str(tmp_path / "c")]
    argv += ["--store", str(store), "--no-progress"]
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--max-return" in err and len(err.splitlines()) == 1, err
    code = main([*argv, "--max-return", "0,0", "--scaling-factor", "0.01,0.01,0.01"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--ref-point" in err, err
    # nothing was trained, so nothing is recorded (the store may not even exist)
    assert not store.exists() or RunStore(store).list_runs() == []
    assert not (tmp_path / "c").exists()


# --------------------------------------------------------------------------- known fronts
def test_known_fronts_come_from_mo_gymnasium() -> None:
    dst = envs.known_front("deep-sea-treasure-v0")
    assert dst.shape == (10, 2)
    assert {tuple(p) for p in dst.tolist()} >= {(0.7, -1.0), (23.7, -19.0)}
    minecart = envs.known_front("minecart-deterministic-v0")
    assert minecart.shape[1] == 3 and np.all(minecart[:, 2] < 0)
    dst[0, 0] = 99.0  # a copy: the cached front does not move
    assert envs.known_front("deep-sea-treasure-v0")[0, 0] == 0.7
    assert envs.known_front("mo-hopper-v5") is None


def test_checkpoint_front_api_serves_the_known_front(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    folder = tmp_path / "checkpoints"
    out = folder / "dst"
    assert (
        main(
            [
                "train",
                "--env",
                "deep-sea-treasure-v0",
                "--steps",
                "600",
                "--out",
                str(out),
                "--no-store",
                "--no-progress",
            ]
        )
        == 0
    )
    settings = Settings(
        checkpoints_dir=folder,
        store_path=tmp_path / "s.sqlite",
        frontend_dir=tmp_path / "none",
        allowed_hosts=["testserver"],
    )
    with TestClient(create_app(settings)) as client:
        body = client.get("/api/checkpoints/dst/front").json()
    assert body["true_front"] == envs.known_front("deep-sea-treasure-v0").tolist()


@pytest.mark.slow
def test_deep_sea_treasure_preset_learns_most_of_the_true_front() -> None:
    from agent.pcn import PCNTrainer

    trainer = PCNTrainer(preset_config("deep-sea-treasure-v0", total_timesteps=8_000, seed=0, eval_every=0))
    result = trainer.train()
    trainer.close()
    # the ratio is computed against mo-gymnasium's true front; a random policy scores about 0.1
    assert result.metrics["hypervolume_ratio"] > 0.9, result.metrics  # 0.996 measured
    assert result.metrics["igd"] >= 0.0


def test_presets_cover_the_benchmarks_with_the_right_sizes() -> None:
    for env_id, reward_dim in (
        ("deep-sea-treasure-v0", 2),
        ("minecart-v0", 3),
        ("minecart-deterministic-v0", 3),
        ("mo-hopper-v5", 3),
        ("mo-halfcheetah-v5", 2),
        ("mo-swimmer-v5", 2),
    ):
        config = preset_config(env_id)
        assert len(config.max_return) == reward_dim and len(config.scaling_factor) == reward_dim + 1
        assert len(envs.REF_POINTS[env_id]) == reward_dim
    assert PRESETS["mo-hopper-v5"]["hidden_dim"] == 256


# --------------------------------------------------------------------------- MuJoCo (the extra)
@pytest.mark.slow
def test_mujoco_trains_and_streams_frames(tmp_path: Path) -> None:
    pytest.importorskip("mujoco", reason="the mujoco extra (make test installs it)")
    from fastapi.testclient import TestClient
    from PIL import Image

    from agent.checkpoint import load_checkpoint
    from server.app import create_app
    from server.settings import Settings

    folder = tmp_path / "checkpoints"
    argv = ["train", "--env", "mo-hopper-v5", "--steps", "1500", "--eval-every", "0", "--out", str(folder / "hop")]
    assert main([*argv, "--num-model-updates", "5", "--eval-max-points", "3", "--no-store", "--no-progress"]) == 0
    checkpoint = load_checkpoint(folder / "hop")
    assert checkpoint.meta.model.obs_dim == 11 and checkpoint.meta.model.action_dim == 3
    point = checkpoint.front.points[0]

    settings = Settings(
        checkpoints_dir=folder,
        store_path=tmp_path / "s.sqlite",
        frontend_dir=tmp_path / "none",
        allowed_hosts=["testserver"],
    )
    with TestClient(create_app(settings)) as client, client.websocket_connect("/ws/rollout") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        start = {"type": "start", "checkpoint": "hop", "desired_return": point.desired_return}
        ws.send_text(json.dumps({**start, "desired_horizon": int(point.desired_horizon), "frames": True, "seed": 0}))
        messages = []
        while not messages or messages[-1]["type"] not in ("done", "error"):
            messages.append(json.loads(ws.receive_text()))
    assert messages[-1]["type"] == "done", messages[-1]
    frames = [m for m in messages if m["type"] == "frame"]
    steps = [s for m in messages if m["type"] == "steps" for s in m["steps"]]
    assert frames and len(frames) == len(steps)
    image = Image.open(io.BytesIO(base64.b64decode(frames[0]["data"])))
    pixels = np.asarray(image)
    assert image.format == "JPEG" and pixels.std() > 5  # a rendered scene, not a blank frame
    # the streamed episode is the one the rollout generator runs in-process from the same seed
    from agent.evaluation import run_episode

    env = checkpoint.make_env()
    achieved, length = run_episode(checkpoint.policy, env, np.array(point.desired_return), point.desired_horizon, 0)
    env.close()
    assert len(steps) == length
    np.testing.assert_allclose(messages[-1]["achieved_return"], achieved, rtol=1e-5, atol=1e-4)


def test_compare_rolls_morl_baselines_pcn_out_on_a_discrete_task() -> None:
    import mo_gymnasium as mo_gym
    from morl_baselines.multi_policy.pcn.pcn import PCN

    from agent.compare import MorlPCNPolicy
    from agent.evaluation import run_episode

    env = mo_gym.make("deep-sea-treasure-v0")
    morl = PCN(env, scaling_factor=np.array([0.1, 0.1, 0.01]), log=False, seed=0, device="cpu")
    policy = MorlPCNPolicy(morl, np.array([24.0, -1.0]), None, None)
    assert not policy.continuous
    rng = np.random.default_rng(0)
    for _ in range(20):
        observation = rng.integers(0, 10, size=2).astype(np.float32)
        desired, horizon = rng.uniform([0, -20], [24, -1]).astype(np.float32), float(rng.integers(1, 20))
        action = policy.act(observation[None], desired[None], np.array([horizon], np.float32))[0]
        assert action == morl._act(observation, desired, np.float32(horizon), eval_mode=True)
    achieved, length = run_episode(policy, env, np.array([8.2, -3.0]), 3, seed=0)
    assert 1 <= length <= 100 and achieved[1] == -length  # DST's time objective counts the steps
