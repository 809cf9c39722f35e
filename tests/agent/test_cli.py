"""The `pcn` command as a user runs it."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from agent.cli import evaluate_checkpoint
from agent.config import PCNConfig
from agent.store import RunStore


def pcn(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "agent.cli", *args], capture_output=True, text=True, timeout=300)


def test_help_lists_the_subcommands() -> None:
    proc = pcn("--help")
    assert proc.returncode == 0
    for command in ("train", "eval", "serve"):
        assert command in proc.stdout
    train_help = pcn("train", "--help").stdout
    for flag in (
        "--learning-rate",
        "--batch-size",
        "--hidden-dim",
        "--num-er-episodes",
        "--num-step-episodes",
        "--num-model-updates",
        "--max-buffer-size",
        "--noise-strategy",
        "--exploration-cutoff",
    ):
        assert flag in train_help


def test_train_writes_checkpoint_and_run_then_eval_json_matches(tmp_path: Path) -> None:
    out, store_path = tmp_path / "ck", tmp_path / "store.sqlite"
    proc = pcn(
        "train",
        "--env",
        "ccdst-v0",
        "--steps",
        "400",
        "--seed",
        "1",
        "--out",
        str(out),
        "--store",
        str(store_path),
        "--run-id",
        "r1",
        "--no-progress",
        "--learning-rate",
        "0.005",
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "model.safetensors").is_file()
    run = RunStore(store_path).get_run("r1")
    assert run is not None and run.status == "finished" and run.checkpoint == str(out.resolve())
    assert run.config["learning_rate"] == 0.005 and run.config["total_timesteps"] == 400
    names = {row.name for row in RunStore(store_path).metrics("r1")}
    assert {"train/loss", "train/steps_per_second", "eval/hypervolume", "eval/igd"} <= names

    proc = pcn("eval", str(out), "--json", "--episodes", "2")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert set(result) >= {"points", "metrics"}
    # every evaluator returns front points: the command, each rollout's return, their mean, the length
    first = result["points"][0]
    assert set(first) == {"desired_return", "desired_horizon", "achieved_returns", "achieved_return", "length"}
    assert len(first["achieved_returns"]) == 2 and 1 <= first["length"] <= 6
    assert 0.0 <= result["metrics"]["fidelity"] <= 1.0 and result["metrics"]["mean_shortfall"] >= 0.0
    # the deterministic env gives the same returns as the in-process evaluator
    again = evaluate_checkpoint(out, episodes=2, seed=0)
    assert again["points"] == result["points"]
    saved = json.loads((out / "checkpoint.json").read_text())["metrics"]["hypervolume"]
    np.testing.assert_allclose(result["metrics"]["hypervolume"], saved, rtol=1e-9)


def test_bad_flags_are_one_line_errors(tmp_path: Path) -> None:
    proc = pcn("train", "--env", "ccdst-v0", "--out", str(tmp_path / "x"), "--no-store", "--batch-size", "0")
    assert proc.returncode == 2 and "batch_size must be positive" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = pcn("train", "--env", "ccdst-v0", "--out", str(tmp_path / "x"), "--no-store", "--front-fraction", "1.5")
    assert proc.returncode == 2 and "front_fraction must be in [0, 1], got 1.5" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x").exists()
    proc = pcn("eval", str(tmp_path / "nothing"))
    assert proc.returncode == 2 and "not a checkpoint folder" in proc.stderr


def test_boolean_flags_follow_the_preset_unless_given() -> None:
    from agent.cli import build_parser, config_from_args

    def config(*flags: str):  # type: ignore[no-untyped-def]
        return config_from_args(build_parser().parse_args(["train", "--out", "x", *flags]))

    assert config("--env", "ccdst-v0").keep_best is True  # the CCDST preset keeps its best evaluation
    assert config("--env", "ccdst-v0", "--no-keep-best").keep_best is False
    # the stochastic mountain car's preset keeps its last evaluation (the deterministic one keeps a best)
    assert config("--env", "mo-mountaincarcontinuous-v0").keep_best is False
    assert config("--env", "mo-mountaincarcontinuous-v0", "--keep-best").keep_best is True
    assert config("--env", "mo-mountaincarcontinuous-deterministic-v0").keep_best is True
    assert config("--env", "mo-mountaincarcontinuous-deterministic-v0", "--no-keep-best").keep_best is False
    assert config("--env", "ccdst-v0").tanh_output is False  # the CCDST preset regresses with a linear head
    assert config("--env", "ccdst-v0").clip_targets is False
    assert config("--env", "ccdst-v0", "--clip-targets").clip_targets is True
    assert (
        config("--env", "mo-mountaincarcontinuous-deterministic-v0").tanh_output is None
    )  # on where the Box is finite
    assert config("--env", "mo-mountaincarcontinuous-deterministic-v0").clip_targets is True
    assert config("--env", "ccdst-v0", "--no-tanh").tanh_output is False
    assert config("--env", "ccdst-v0", "--action-head", "mse", "--no-quantize-actions", "--tanh").tanh_output is True
    assert config("--env", "ccdst-v0", "--no-clip-targets").clip_targets is False
    assert config("--env", "ccdst-v0").command_per_episode is True
    assert config("--env", "ccdst-v0", "--no-command-per-episode").command_per_episode is False


def test_every_config_field_has_a_flag_with_its_docstring_as_help() -> None:
    import dataclasses

    from agent.cli import FIELDS_WITHOUT_FLAGS, FLAG_NAMES, build_parser, config_from_args
    from agent.config import PCNConfig, field_docs

    train = build_parser()._subparsers._group_actions[0].choices["train"]  # type: ignore[union-attr]
    by_dest = {action.dest: action for action in train._actions}
    for f in dataclasses.fields(PCNConfig):
        if f.name in FIELDS_WITHOUT_FLAGS:
            continue
        action = by_dest[f.name]
        assert action.option_strings[0] == FLAG_NAMES.get(f.name, ("--" + f.name.replace("_", "-"),))[0]
        assert field_docs()[f.name] and field_docs()[f.name] in (action.help or "").replace("%%", "%")
    # the three the README promised and the parser had lost, now set from the command line
    config = config_from_args(
        build_parser().parse_args(
            ["train", "--out", "x", "--crowding-threshold", "0.3", "--weight-decay", "1e-4", "--num-eval-weights", "7"]
        )
    )
    assert (config.crowding_threshold, config.weight_decay, config.num_eval_weights) == (0.3, 1e-4, 7)
    # choice fields take their choices from the Literal type, and say so on a bad value
    proc = pcn("train", "--out", "x", "--no-store", "--sample-by", "sometimes")
    assert proc.returncode == 2 and "invalid choice: 'sometimes'" in proc.stderr
    # an unset flag leaves the preset's value (and a config file's) alone
    assert config_from_args(build_parser().parse_args(["train", "--out", "x"])).learning_rate == 1e-2


@dataclass
class ExtendedConfig(PCNConfig):
    """PCNConfig with fields a newcomer might add (module level: annotations resolve here)."""

    dropout_rate: float = 0.0
    """Share of units dropped in each update (a field a test adds)."""
    head_shape: Literal["wide", "deep"] = "wide"
    """Which head to grow (another one)."""
    warm_restart: bool = False
    """Restart the optimiser at each evaluation."""


def test_a_new_config_field_gets_a_flag_with_no_other_edit() -> None:
    from agent.cli import add_config_flags, config_flag_values

    parser = argparse.ArgumentParser()
    add_config_flags(parser, ExtendedConfig)
    help_text = " ".join(parser.format_help().split())
    assert "--dropout-rate X Share of units dropped in each update (a field a test adds)." in help_text
    assert "--head-shape {wide,deep}" in help_text and "--warm-restart, --no-warm-restart" in help_text
    args = parser.parse_args(["--dropout-rate", "0.25", "--head-shape", "deep", "--warm-restart"])
    expected = {"dropout_rate": 0.25, "head_shape": "deep", "warm_restart": True}
    assert config_flag_values(args, ExtendedConfig) == expected
    assert config_flag_values(parser.parse_args([]), ExtendedConfig) == {}


def test_eval_rewrite_front_puts_this_codes_rollouts_into_the_checkpoint(
    ccdst_checkpoint: Path, tmp_path: Path
) -> None:
    """A front saved by older code (here: achieved returns and a hypervolume no rollout gives) is
    re-evaluated in place: same weights and commands, the dots and metrics of today's rollouts."""
    from agent.checkpoint import load_checkpoint, read_front, read_meta, rewrite_front

    folder = tmp_path / "ck"
    shutil.copytree(ccdst_checkpoint, folder)
    meta_path, front_path = folder / "checkpoint.json", folder / "front.json"
    weights_before = (folder / "model.safetensors").read_bytes()
    stale = json.loads(front_path.read_text())
    for point in stale["points"]:
        point["achieved_return"] = [v - 1.0 for v in point["achieved_return"]]
        point["achieved_returns"] = [point["achieved_return"]]
    front_path.write_text(json.dumps(stale))
    meta = json.loads(meta_path.read_text())
    meta["metrics"]["hypervolume"] = 1.0
    meta_path.write_text(json.dumps(meta))

    proc = pcn("eval", str(folder), "--rewrite-front", "--json")
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    front = read_front(folder, 2)
    assert [p.achieved_return for p in front.points] == [p["achieved_return"] for p in printed["points"]]
    assert [p.achieved_return for p in front.points] != [p["achieved_return"] for p in stale["points"]]
    assert read_meta(folder).metrics["hypervolume"] == printed["metrics"]["hypervolume"] != 1.0
    assert (folder / "model.safetensors").read_bytes() == weights_before
    assert load_checkpoint(folder).front.points[0].desired_return == stale["points"][0]["desired_return"]
    # a second evaluation of the rewritten front finds exactly what it holds
    assert evaluate_checkpoint(folder, 1, 0)["points"] == printed["points"]

    other = printed["points"][::-1]
    if len(other) > 1:
        with pytest.raises(ValueError, match="must ask the saved front's commands"):
            rewrite_front(folder, other, printed["metrics"])


def test_eval_of_an_empty_front_reports_no_commands(ccdst_checkpoint: Path, tmp_path: Path) -> None:
    folder = tmp_path / "ck"
    shutil.copytree(ccdst_checkpoint, folder)
    front = json.loads((folder / "front.json").read_text())
    front["points"] = []
    (folder / "front.json").write_text(json.dumps(front))
    proc = pcn("eval", str(folder), "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["points"] == [] and result["shortfalls"] == []
    assert result["metrics"]["hypervolume"] == 0.0 and result["metrics"]["cardinality"] == 0.0
    assert result["metrics"]["expected_utility"] is None and result["metrics"]["fidelity"] is None
    table = pcn("eval", str(folder)).stdout
    assert table.startswith("ccdst-v0: 0 commands\n") and "expected_utility: n/a" in table
    assert "missed" not in table


def test_eval_settles_a_front_on_request(tmp_path: Path) -> None:
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    config = preset_config(
        "ccdst-v0", total_timesteps=1_500, seed=0, eval_every=0, action_head="mse", quantize_actions=False
    )
    trainer = PCNTrainer(config)
    trainer.train()
    folder = trainer.save(tmp_path / "ck")
    trainer.close()
    saved = (folder / "front.json").read_text()
    plain = json.loads(pcn("eval", str(folder), "--json").stdout)
    proc = pcn("eval", str(folder), "--json", "--settle", "4")
    assert proc.returncode == 0, proc.stderr
    settled = json.loads(proc.stdout)
    # measured (tests/agent/test_pcn.py has the same run): 5 of 6 delivered as saved, 6 of 6 settled
    assert plain["metrics"]["fidelity"] == pytest.approx(5 / 6) and "buffer_fidelity" not in plain["metrics"]
    assert settled["metrics"]["fidelity"] == 1.0
    assert settled["metrics"]["buffer_fidelity"] == plain["metrics"]["fidelity"]
    assert settled["metrics"]["hypervolume"] == pytest.approx(plain["metrics"]["hypervolume"])
    assert sum(a != b for a, b in zip(plain["points"], settled["points"], strict=True)) == 1
    # Asked as it is at nearby horizons first (measured: at the sixth, horizon 1 for its 4), the missed
    # command is delivered as the buffer gave it, a trade-off lowering gives up: a larger hypervolume.
    far = json.loads(pcn("eval", str(folder), "--json", "--settle", "4", "--settle-horizons", "8").stdout)
    assert far["metrics"]["fidelity"] == 1.0 and far["metrics"]["hypervolume"] > settled["metrics"]["hypervolume"]
    kept = [a["desired_return"] == b["desired_return"] for a, b in zip(plain["points"], far["points"], strict=True)]
    moved = [a["desired_horizon"] != b["desired_horizon"] for a, b in zip(plain["points"], far["points"], strict=True)]
    assert all(kept) and sum(moved) == 1
    short = json.loads(pcn("eval", str(folder), "--json", "--settle", "4", "--settle-horizons", "4").stdout)
    assert short["points"] == settled["points"]  # four horizons find none: lowering settles it as without
    table = pcn("eval", str(folder), "--settle", "4").stdout
    assert "buffer_fidelity: 0.833333" in table and table.count(": delivered") == 6
    assert "commands missed" not in table
    # Per objective, as fidelity measures it: below the command, over the spread of the commands.
    assert plain["objectives"] == ["time", "treasure"]
    desired = np.array([p["desired_return"] for p in plain["points"]])
    achieved = np.array([p["achieved_return"] for p in plain["points"]])
    by_hand = np.maximum(desired - achieved, 0) / (desired.max(axis=0) - desired.min(axis=0))
    np.testing.assert_allclose(plain["shortfalls"], by_hand)
    (missed,) = np.flatnonzero(by_hand.max(axis=1) > 0.05)
    short = [(by_hand[missed, j], name) for j, name in enumerate(plain["objectives"]) if by_hand[missed, j] > 0.05]
    table = pcn("eval", str(folder)).stdout
    line = next(row for row in table.splitlines() if "short by" in row)
    on = ", ".join(f"{name} {v:.0%}" for v, name in sorted(short, reverse=True))
    assert line.endswith(f"short by {max(short)[0]:.0%} of a range ({on})"), line
    counts = ", ".join(f"{name} 1" for j, name in enumerate(plain["objectives"]) if by_hand[missed, j] > 0.05)
    assert f"  1 of 6 commands missed; short on {counts}\n" in table
    assert table.count(": delivered") == 5
    for flags, message in (
        (("--settle", "-1"), "--settle must be at least 0"),
        (("--settle", "2", "--rewrite-front"), "a settled front asks others"),
        (("--settle", "2", "--settle-horizons", "-1"), "--settle-horizons must be at least 0"),
        (("--settle-horizons", "3"), "give --settle ROUNDS too"),
    ):
        proc = pcn("eval", str(folder), *flags)
        assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert (folder / "front.json").read_text() == saved  # nothing rewritten
    # a checkpoint whose own settle_horizons is not a count is refused by name, not followed
    meta_text = (folder / "checkpoint.json").read_text()
    meta = json.loads(meta_text)
    meta["config"]["settle_horizons"] = "40; rm -rf /"
    (folder / "checkpoint.json").write_text(json.dumps(meta))
    proc = pcn("eval", str(folder), "--settle", "2")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "ck: settle_horizons must be a whole number >= 0, got '40; rm -rf /'" in proc.stderr
    (folder / "checkpoint.json").write_text(meta_text)
