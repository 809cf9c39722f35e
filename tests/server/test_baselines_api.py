"""Baseline fronts from `pcn compare` result files, for the Compare page."""

from __future__ import annotations

import json
from pathlib import Path

from server_helpers import AppFactory, strict_json


def _result(env: str, algorithm: str, seed: int, returns: list[list[float]]) -> dict[str, object]:
    return {
        "format_version": 1,
        "algorithm": algorithm,
        "env": env,
        "seed": seed,
        "metrics": {"hypervolume": 20.0, "igd": float("nan")},
        "points": [{"desired_return": r, "desired_horizon": 3.0, "achieved_return": r, "length": 3} for r in returns],
    }


def test_lists_result_files_and_skips_broken_ones(make_client: AppFactory, tmp_path: Path) -> None:
    root = tmp_path / "data"
    (root / "ccdst-v0").mkdir(parents=True)
    (root / "mountain").mkdir()
    (root / "ccdst-v0" / "capql-seed1.json").write_text(json.dumps(_result("ccdst-v0", "capql", 1, [[-1, 1], [-3, 5]])))
    (root / "mountain" / "pcn-seed0.json").write_text(
        json.dumps(_result("mo-mountaincarcontinuous-deterministic-v0", "pcn", 0, [[-200, float("inf")]]))
    )
    (root / "ccdst-v0" / "broken.json").write_text("{ nope")
    (root / "ccdst-v0" / "other.json").write_text('{"hello": "world"}')
    client = make_client(baselines_dir=root)
    fronts = strict_json(client.get("/api/baselines").text)
    assert [f["id"] for f in fronts] == ["ccdst-v0/capql-seed1", "mountain/pcn-seed0"]
    capql = fronts[0]
    assert capql["label"] == "CAPQL (seed 1)" and capql["env_id"] == "ccdst-v0" and capql["seed"] == 1
    assert capql["objective_names"] == ["time", "treasure"] and capql["points"] == [[-1, 1], [-3, 5]]
    assert capql["metrics"]["igd"] is None and capql["metrics"]["hypervolume"] == 20.0
    assert fronts[1]["points"] == [[-200, None]]
    only = client.get("/api/baselines", params={"env_id": "ccdst-v0"}).json()
    assert [f["id"] for f in only] == ["ccdst-v0/capql-seed1"]


def test_no_folder_means_no_baselines(make_client: AppFactory, tmp_path: Path) -> None:
    assert make_client(baselines_dir=None).get("/api/baselines").json() == []
    assert make_client(baselines_dir=tmp_path / "missing").get("/api/baselines").json() == []
