"""Time travel: a recorded run keeps each evaluation's network as a checkpoint folder beside the store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from agent.callbacks import StoreCallback
from agent.checkpoint import WEIGHTS_FILE, load_checkpoint
from agent.config import preset_config
from agent.evaluation import run_episode
from agent.kept_evaluations import evaluations_dir, kept_steps, steps_to_drop
from agent.pcn import PCNTrainer
from agent.store import RunStore


def test_thinning_keeps_the_first_and_the_last_and_spaces_the_rest_evenly() -> None:
    assert steps_to_drop([100, 200, 300, 400, 500], 3) == [200, 400]
    assert steps_to_drop([100, 200, 300], 5) == []
    assert steps_to_drop([100, 200, 300], 1) == [100, 200]
    assert steps_to_drop([100, 200, 300, 400, 500], 3, frozenset({200})) == [300, 400]  # the best stays
    # a long run thinned as it goes: what stays is spread over the whole run, not bunched at its end
    kept: list[int] = []
    for step in range(100, 10_100, 100):
        kept.append(step)
        for gone in steps_to_drop(kept, 6):
            kept.remove(gone)
    assert len(kept) == 6 and kept[0] == 100 and kept[-1] == 10_000
    gaps = np.diff(kept)
    assert gaps.max() <= 3 * gaps.min(), kept


def _train(tmp_path: Path, run_id: str, **overrides: object) -> tuple[RunStore, PCNTrainer]:
    config = preset_config("ccdst-v0", **{"total_timesteps": 700, "seed": 0, "eval_every": 100, **overrides})
    store = RunStore(tmp_path / "store.sqlite")
    store.create_run(config.env_id, config.to_dict(), run_id=run_id)
    trainer = PCNTrainer(config, [StoreCallback(store, run_id)])
    try:
        trainer.train()
        trainer.save(tmp_path / "checkpoint")
    finally:
        trainer.close()
    return store, trainer


def test_each_kept_evaluation_is_a_checkpoint_of_that_evaluations_network(tmp_path: Path) -> None:
    store, trainer = _train(tmp_path, "run-a", keep_evaluations=3, keep_best=False)
    folder = evaluations_dir(store.path, "run-a")
    assert folder == tmp_path / "runs" / "run-a" / "evals"
    fronts = {row.step: row.points for row in store.fronts("run-a")}
    steps = kept_steps(folder)
    assert len(fronts) >= 5 and len(steps) == 3
    assert steps[0] == min(fronts) and steps[-1] == max(fronts)  # thinned from the middle
    env = trainer.eval_env
    for step in steps:
        kept = load_checkpoint(folder / str(step))  # the validated loader: safetensors and JSON
        assert kept.meta.steps == step
        points = kept.front.points
        assert [p.achieved_return for p in points] == [p["achieved_return"] for p in fronts[step]]
        # the kept network is the evaluated one: each command rolls out to the return it logged
        for point in points:
            achieved, length = run_episode(kept.policy, env, np.array(point.desired_return), point.desired_horizon, 0)
            np.testing.assert_allclose(achieved, point.achieved_return, rtol=0, atol=1e-5)
            assert length == point.length
    # the last evaluation is the network the run saved (no keep_best)
    last = load_file(str(folder / str(steps[-1]) / WEIGHTS_FILE))
    final = load_file(str(tmp_path / "checkpoint" / WEIGHTS_FILE))
    assert last.keys() == final.keys() and all(np.array_equal(last[k], final[k]) for k in last)


@pytest.mark.parametrize(("run_id", "limit"), [("run-b", 0), ("../escape", 3)])
def test_nothing_is_kept_when_off_or_for_a_run_id_that_is_not_a_folder_name(
    tmp_path: Path, run_id: str, limit: int
) -> None:
    _train(tmp_path, run_id, keep_evaluations=limit, total_timesteps=300)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("checkpoint.json"))
    assert not (tmp_path.parent / "escape").exists()


def test_a_keep_best_runs_result_is_never_thinned_and_is_its_checkpoint(tmp_path: Path) -> None:
    store, _ = _train(tmp_path, "run-best", keep_evaluations=3, keep_best=True, total_timesteps=900)
    kept_step = next(int(m.value) for m in store.metrics("run-best") if m.name == "eval/kept_step")
    folder = evaluations_dir(store.path, "run-best")
    assert kept_step in kept_steps(folder) and len(kept_steps(folder)) == 3
    best = load_file(str(folder / str(kept_step) / WEIGHTS_FILE))
    final = load_file(str(tmp_path / "checkpoint" / WEIGHTS_FILE))
    assert all(np.array_equal(best[k], final[k]) for k in final)
