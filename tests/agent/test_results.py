"""One schema for `pcn compare`'s result files: what it writes is what the dashboard and reports read."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from agent.results import (
    ALGORITHM_LABELS,
    ResultError,
    ResultFile,
    read_result,
    read_results,
    result_path,
    write_result,
)

BUNDLED = Path(__file__).resolve().parents[2] / "docs" / "results" / "data"


def test_every_bundled_result_reads_and_writes_back_unchanged(tmp_path: Path) -> None:
    results = list(read_results(BUNDLED))
    assert len(results) >= 40 and {r.algorithm for _, r in results} <= set(ALGORITHM_LABELS)
    for path, result in results:
        copy = write_result(tmp_path / path.relative_to(BUNDLED), result)
        original, again = json.loads(path.read_text()), json.loads(copy.read_text())
        assert again == original and list(again) == list(original), path
        assert [list(p) for p in again["points"]] == [list(p) for p in original["points"]]


def test_written_files_carry_the_version_and_refuse_nan(tmp_path: Path) -> None:
    result = ResultFile.model_validate(
        {
            "algorithm": "capql",
            "env": "ccdst-v0",
            "seed": 2,
            "points": [{"weight": [0.5, 0.5], "achieved_return": [-3, 4], "length": 3}],
        }
    )
    path = write_result(result_path(tmp_path, "capql", "ccdst-v0", 2), result)
    assert path == tmp_path / "ccdst-v0" / "capql-seed2.json"
    assert json.loads(path.read_text()) == {
        "format_version": 1,
        "algorithm": "capql",
        "env": "ccdst-v0",
        "seed": 2,
        "points": [{"weight": [0.5, 0.5], "achieved_return": [-3, 4], "length": 3}],
    }
    assert read_result(path).label == "CAPQL (seed 2)"
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        write_result(path, result.model_copy(update={"metrics": {"igd": float("nan")}}))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"format_version": 2, "algorithm": "pcn", "env": "ccdst-v0", "seed": 0, "points": []}', "'format_version'"),
        ('{"format_version": 1, "algorithm": "pcn", "env": "ccdst-v0", "seed": 0}', "field 'points'"),
        (
            '{"format_version": 1, "algorithm": "pcn", "env": "e", "seed": 0, "points": [{"length": 1}]}',
            "points.0.achieved_return",
        ),
        (
            '{"format_version": 1, "algorithm": "pcn", "env": "e", "seed": 0, "points": [], "colour": 1}',
            "field 'colour'",
        ),
        ("{ nope", "not a readable JSON file"),
    ],
)
def test_a_bad_file_is_named_with_its_field(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "ccdst-v0" / "pcn-seed0.json"
    path.parent.mkdir()
    path.write_text(text)
    with pytest.raises(ResultError) as error:
        read_result(path)
    assert message in str(error.value) and str(path) in str(error.value)
    assert list(read_results(tmp_path)) == []  # a reader of the folder skips it


def test_the_baselines_endpoint_does_not_load_the_comparison_harness() -> None:
    code = "import sys, server.routers.baselines\nassert 'agent.compare' not in sys.modules, 'agent.compare imported'\n"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_report_draws_one_curve_figure_per_budget_in_distinct_colours(
    tmp_path: Path, bench_script: Callable[[str], ModuleType]
) -> None:
    report = bench_script("report")
    env = "mo-lunar-lander-continuous-deterministic-v0"
    for algorithm, budget, seed in [("pcn", 100_000, 0), ("capql", 100_000, 0), ("pcn-300k", 300_000, 0)]:
        point = {"achieved_return": [-100.0, 50.0, -3.0, -1.0], "length": 80}
        curve = [{"step": float(s), "hypervolume": 1e7 + s, "expected_utility": 5.0} for s in (budget // 2, budget)]
        result = ResultFile(
            algorithm=algorithm,
            env=env,
            seed=seed,
            budget=budget,
            steps=budget,
            train_seconds=1.0,
            steps_per_second=float(budget),
            metrics={"hypervolume": 1e7, "expected_utility": 5.0},
            points=[point],
            curve=curve,
        )
        write_result(result_path(tmp_path / "data", algorithm, env, seed), result)
    out = tmp_path / "out"
    out.mkdir()
    subprocess.run(
        [sys.executable, report.__file__, "--data", str(tmp_path / "data"), "--out", str(out)],
        check=True,
        timeout=120,
        capture_output=True,
    )
    # the 100k runs keep the plain name; the 300k run gets its own figure rather than squeezing them
    assert sorted(p.name for p in out.glob("*-curves*.png")) == [f"{env}-curves-300k.png", f"{env}-curves.png"]
    generated = (out / "generated.md").read_text()
    assert f"out/{env}-curves.png" in generated and f"out/{env}-curves-300k.png" in generated
    assert "pcn-explorer PCN, 300k steps" in generated
    # more algorithms than tab10 has colours still get one colour each
    many = list(ALGORITHM_LABELS)
    assert len(many) > 10 and len(set(report.colours(many).values())) == len(many)
