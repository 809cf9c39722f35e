"""bench/run_landings.py counts a run store's landing evaluations and their charged steps."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from agent.store import RunStore


def point(desired: float, achieved: float) -> dict[str, object]:
    return {
        "desired_return": [desired, 1.0, -5.0, 0.0],
        "desired_horizon": 200.0,
        "achieved_returns": [[achieved, 1.0, -5.0, 0.0]],
        "achieved_return": [achieved, 1.0, -5.0, 0.0],
        "length": 200,
    }


def write_run(folder: Path, landing_at_first: bool) -> None:
    folder.mkdir()
    store = RunStore(folder / "store.sqlite")
    run = store.create_run("mo-lunar-lander-continuous-deterministic-v0", {})
    store.log_metrics_many(run, [(100, {"train/episodes": 5.0}), (200, {"train/episodes": 5.0})])
    # the first evaluation took 30 steps after the iteration at 200, the second 10 after the one at 300
    store.log_front(run, 230, [point(100.0, 100.0 if landing_at_first else -100.0), point(-100.0, -100.0)])
    store.log_metrics(run, 230, {"eval/expected_utility": 70.0})
    store.log_metrics(run, 300, {"train/episodes": 5.0})
    # its second front's landing burns more fuel than the reference point allows (-120 below -101)
    outside = point(-100.0, 20.0)
    outside["achieved_return"] = [20.0, 1.0, -120.0, 0.0]
    store.log_front(run, 310, [point(-50.0, -100.0), outside])
    store.log_metrics(run, 310, {"eval/expected_utility": 20.0})
    store.log_metrics(run, 310, {"eval/kept_step": 230.0})
    store.finish_run(run, "finished")


def test_counts_landing_evaluations_the_kept_front_and_the_evaluations_steps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bench_script: Callable[[str], ModuleType]
) -> None:
    bench = bench_script("run_landings")
    write_run(tmp_path / "a", landing_at_first=True)
    write_run(tmp_path / "b", landing_at_first=False)
    run = bench.read_run(tmp_path / "a")
    assert (run.evaluations, run.landing_evaluations, run.counted_evaluations, run.asked, run.landed) == (2, 2, 1, 1, 1)
    assert (run.kept_step, run.kept_lands, run.kept_utility) == (230, True, 70.0)
    assert (run.eval_steps, run.steps) == (40, 310)
    other = bench.read_run(tmp_path / "b")
    # its second evaluation lands (achieved 20 on a crash command), its kept first does not
    assert (other.landing_evaluations, other.counted_evaluations, other.landed) == (1, 0, 0)
    assert (other.kept_lands, other.kept_utility) == (False, 70.0)
    assert bench.main([f"x={tmp_path / 'a'}", f"y={tmp_path / 'b'}"]) == 0
    out = capsys.readouterr().out
    assert "x: fronts landing 1 of 1, evaluations landing 2 (1 inside the reference point) of 2" in out
    assert "y: fronts landing 0 of 1, evaluations landing 1 (0 inside the reference point) of 2" in out
    assert "fronts landing: x 1 of 1, y 0 of 1, two-sided Fisher p = 1.000" in out
    # from step 300 only the second evaluation counts; the kept one and the charged steps stay the run's
    late = bench.read_run(tmp_path / "a", from_step=300)
    assert (late.evaluations, late.landing_evaluations, late.counted_evaluations, late.asked, late.landed) == (
        1,
        1,
        0,
        0,
        0,
    )
    assert (late.kept_step, late.kept_lands, late.eval_steps) == (230, True, 40)
    assert bench.main(["--from-step", "300", f"x={tmp_path / 'a'}"]) == 0
    assert (
        "x: fronts landing 1 of 1, evaluations landing 1 (0 inside the reference point) of 1" in capsys.readouterr().out
    )
    with pytest.raises(SystemExit, match="no run store"):
        bench.read_run(tmp_path / "missing")
