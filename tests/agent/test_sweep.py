"""`pcn sweep`: the sweep file's validation, the thesis grids, and a real two-trial Ray Tune sweep."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agent.checkpoint import load_checkpoint
from agent.cli import main
from agent.store import RunStore
from agent.sweep import BUNDLED_SWEEPS, SweepError, load_sweep, resolve_sweep_path

TINY = BUNDLED_SWEEPS / "tiny-ccdst.yaml"


def write_sweep(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- the sweep file
@pytest.mark.parametrize(
    ("name", "env", "trials", "params"),
    [
        ("ccdst-thesis-grid", "ccdst-v0", 48, 5),
        ("lunar-lander-thesis-grid", "mo-lunar-lander-continuous-deterministic-v0", 64, 6),
        ("mountain-car-thesis-grid", "mo-mountaincarcontinuous-deterministic-v0", 1728, 9),
    ],
)
def test_thesis_grids_have_the_sizes_of_appendix_b(name: str, env: str, trials: int, params: int) -> None:
    spec = load_sweep(resolve_sweep_path(name))
    assert (spec.env, spec.num_trials(), len(spec.params)) == (env, trials, params)


def test_mountain_car_grid_maps_noise_and_cutoff_to_their_fields() -> None:
    spec = load_sweep(resolve_sweep_path("mountain-car-thesis-grid"))
    assert spec.params["noise_start"] == [0.1, 0.3, 0.0]
    assert spec.params["exploration_cutoff"] == [100_000, 300_000, 1_000_000]


def test_random_search_counts_samples_times_seeds_and_coerces_yaml_numbers(tmp_path: Path) -> None:
    spec = load_sweep(
        write_sweep(
            tmp_path,
            """
env: ccdst-v0
seeds: [0, 1, 2]
search: random
num_samples: 4
params:
  learning_rate: {low: 1e-4, high: 1e-2, log: true}
  batch_size: [64, 256]
fixed:
  eval_every: 1e3
""",
        )
    )
    assert spec.num_trials() == 12
    assert spec.params["learning_rate"] == {"low": 1e-4, "high": 1e-2, "log": True}  # YAML reads 1e-4 as text
    assert spec.fixed["eval_every"] == 1000 and isinstance(spec.fixed["eval_every"], int)
    assert spec.name == "sweep"  # the file's stem


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("env: ccdst-v0\nparams: {learning_rat: [0.1]}\n", "params.learning_rat: not a PCNConfig field"),
        ("env: ccdst-v0\nfixed: {seed: 3}\n", "fixed.seed: set it with the top-level `seeds`"),
        ("env: ccdst-v0\nparams: {learning_rate: 0.1}\n", "a single value belongs in `fixed`"),
        ("env: ccdst-v0\nparams: {learning_rate: {low: 0.1, high: 1}}\n", "expected a list of values"),
        ("env: ccdst-v0\nparams: {batch_size: [64, -1]}\n", "params.batch_size = -1: batch_size must be positive"),
        ("env: ccdst-v0\nparams: {hidden_dim: [64, wide]}\n", "expected an integer"),
        ("env: ccdst-v0\nmetric: hypervolume\n", "`metric` must be eval/<indicator>"),
        ("env: ccdst-v0\nsearch: bayes\n", "`search` must be one of"),
        ("env: ccdst-v0\nsteps: 100\nstep: 5\n", "unknown keys ['step']"),
        ("params: {}\n", "`env` is required"),
    ],
)
def test_mistakes_in_a_sweep_file_are_one_line_errors(tmp_path: Path, body: str, message: str) -> None:
    with pytest.raises(SweepError) as raised:  # the spec knows nothing of the CLI; pcn sweep shows it
        load_sweep(write_sweep(tmp_path, body))
    assert message in str(raised.value) and str(tmp_path) in str(raised.value)


def test_igd_is_minimised_unless_told_otherwise(tmp_path: Path) -> None:
    assert load_sweep(write_sweep(tmp_path, "env: ccdst-v0\nmetric: eval/igd\n")).mode == "min"
    assert load_sweep(write_sweep(tmp_path, "env: ccdst-v0\nmetric: eval/igd\nmode: max\n")).mode == "max"


def test_importing_and_registering_the_command_does_not_import_ray() -> None:
    code = (
        "import argparse, sys\n"
        "import agent.sweep.cli, agent.sweep.spec\n"
        "agent.sweep.cli.register(argparse.ArgumentParser().add_subparsers())\n"
        "assert 'ray' not in sys.modules, 'ray imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.sweep
def test_random_ranges_become_tune_domains_with_inclusive_integer_bounds(tmp_path: Path) -> None:
    pytest.importorskip("ray.tune")
    from ray.tune.search.sample import Categorical, Float, Integer

    from agent.sweep import param_space

    spec = load_sweep(
        write_sweep(
            tmp_path,
            """
env: ccdst-v0
search: random
params:
  learning_rate: {low: 0.0001, high: 0.01, log: true}
  num_model_updates: {low: 10, high: 50}
  hidden_dim: [32, 64]
""",
        )
    )
    space = param_space(spec)
    assert isinstance(space["learning_rate"], Float) and space["learning_rate"].upper == 0.01
    assert isinstance(space["num_model_updates"], Integer) and space["num_model_updates"].upper == 51
    assert isinstance(space["hidden_dim"], Categorical)
    assert space["torch_threads"] == 1 and space["env_id"] == "ccdst-v0"


# --------------------------------------------------------------------------- the driver's callback
class FakeTrial:
    """What the driver callback reads from a Tune trial."""

    def __init__(self, trial_id: str, error: str = "") -> None:
        self.trial_id = trial_id
        self.config = {"env_id": "ccdst-v0", "learning_rate": 0.01, "seed": 3, "torch_threads": 1}
        self.last_result: dict = {}
        self.checkpoint = None
        self.error = error

    def get_error(self) -> str:
        return self.error


def driver_settings(tmp_path: Path) -> object:
    from agent.sweep import DriverSettings

    return DriverSettings("demo", "ccdst-v0", str(tmp_path / "store.sqlite"), 2, "hypervolume", progress=False)


@pytest.mark.sweep
def test_driver_writes_results_failures_and_restarted_attempts_into_the_store(tmp_path: Path) -> None:
    pytest.importorskip("ray.tune")
    from agent.sweep import driver_callback_class

    driver = driver_callback_class()(driver_settings(tmp_path))
    driver.setup()
    trial = FakeTrial("abcde_00000", error="Traceback ...\n  ...\nValueError: max_return needs 2 values\n")
    driver.on_trial_start(0, [], trial)
    result = {"train": [[60, {"loss": 0.5}], [120, {"loss": 0.25}]], "evals": [[120, {"hypervolume": 7.5}, []]]}
    driver.on_trial_result(1, [], trial, result)
    driver.on_trial_result(1, [], trial, {"status": "finished", "kept": [130, 120]})  # keep_best's choice
    driver.on_trial_error(2, [], trial)
    store = driver.store
    run = store.get_run("demo-abcde_00000")
    assert (run.sweep, run.status, run.error) == ("demo", "failed", "ValueError: max_return needs 2 values")
    assert run.config["learning_rate"] == 0.01 and run.config["seed"] == 3
    assert [(m.step, m.name, m.value) for m in store.metrics(run.id)] == [
        (60, "train/loss", 0.5),
        (120, "train/loss", 0.25),
        (120, "eval/hypervolume", 7.5),
        (130, "eval/kept_step", 120.0),
    ]

    cut_off = FakeTrial("abcde_00001")
    driver.on_trial_start(3, [], cut_off)
    driver.close("driver interrupted")
    assert store.get_run("demo-abcde_00001").status == "stopped"
    resumed = driver_callback_class()(driver_settings(tmp_path))  # a new driver process, same store
    resumed.on_trial_start(0, [], cut_off)
    assert store.get_run("demo-abcde_00001-2").status == "running"
    assert "restarted as demo-abcde_00001-2" in store.get_run("demo-abcde_00001").error


@pytest.mark.sweep
def test_a_pickled_driver_callback_comes_back_as_the_live_one(tmp_path: Path) -> None:
    """Tune restores callbacks from tuner.pkl; the restored sweep must report through today's driver."""
    pytest.importorskip("ray.tune")
    import pickle

    from agent.sweep.driver import _ACTIVE_DRIVERS, driver_callback_class

    driver = driver_callback_class()(driver_settings(tmp_path))
    frozen = pickle.dumps(driver)
    _ACTIVE_DRIVERS["demo"] = driver
    try:
        assert pickle.loads(frozen) is driver
    finally:
        del _ACTIVE_DRIVERS["demo"]
    thawed = pickle.loads(frozen)
    assert thawed is not driver and thawed.settings == driver.settings


# --------------------------------------------------------------------------- a real sweep
def final_value(store: RunStore, run_id: str, name: str) -> float:
    rows = [m for m in store.metrics(run_id) if m.name == name]
    assert rows, f"{run_id} has no {name} rows"
    return max(rows, key=lambda m: (m.step, m.id)).value  # type: ignore[return-value]


@pytest.mark.sweep
@pytest.mark.slow
def test_tiny_sweep_records_both_trials_saves_the_best_and_resumes_without_rerunning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ray = pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)  # anything relative lands in the test's folder
    store_path, checkpoints = tmp_path / "store.sqlite", tmp_path / "checkpoints"
    argv = [
        "sweep",
        str(TINY),
        "--store",
        str(store_path),
        "--storage",
        str(tmp_path / "sweeps"),
        "--checkpoints",
        str(checkpoints),
        "--max-concurrent",
        "2",
        "--no-progress",
    ]
    try:
        assert main(argv) == 0
        assert not ray.is_initialized()
        store = RunStore(store_path)
        runs = store.list_runs()
        assert len(runs) == 2 and {r.sweep for r in runs} == {"tiny-ccdst"}
        assert {r.status for r in runs} == {"finished"}
        assert sorted(r.config["learning_rate"] for r in runs) == [0.001, 0.01]
        assert {r.config["torch_threads"] for r in runs} == {1}
        for run in runs:
            names = {m.name for m in store.metrics(run.id)}
            assert {"eval/hypervolume", "eval/expected_utility", "train/loss", "eval/kept_step"} <= names
            assert store.fronts(run.id)
            assert max(m.step for m in store.metrics(run.id)) >= 400

        finals = {r.id: final_value(store, r.id, "eval/hypervolume") for r in runs}
        best_id = max(finals, key=finals.__getitem__)
        best = load_checkpoint(checkpoints / "tiny-ccdst-best")
        assert best.meta.metrics["hypervolume"] == pytest.approx(finals[best_id])
        assert store.get_run(best_id).checkpoint == str((checkpoints / "tiny-ccdst-best").resolve())
        other = next(r for r in runs if r.id != best_id)
        assert load_checkpoint(other.checkpoint).meta.metrics["hypervolume"] == pytest.approx(finals[other.id])

        rows_before = {r.id: len(store.metrics(r.id)) for r in runs}
        assert main([*argv, "--resume"]) == 0
        assert not ray.is_initialized()
        assert {r.id: len(store.metrics(r.id)) for r in store.list_runs()} == rows_before
        assert {r.status for r in store.list_runs()} == {"finished"}
        assert load_checkpoint(checkpoints / "tiny-ccdst-best").meta.metrics["hypervolume"] == pytest.approx(
            finals[best_id]
        )
    finally:
        ray.shutdown()


def test_pcn_sweep_shows_a_bad_file_as_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_sweep(tmp_path, "env: ccdst-v0\nsearch: bayes\n")
    assert main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "`search` must be one of" in err and str(path) in err and "Traceback" not in err
