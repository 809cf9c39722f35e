"""Checkpoints round-trip exactly, and every kind of broken or hostile folder fails cleanly."""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from agent.checkpoint import CheckpointError, load_checkpoint, read_meta


@pytest.fixture
def copy(ccdst_checkpoint: Path, tmp_path: Path) -> Path:
    target = tmp_path / "ckpt"
    shutil.copytree(ccdst_checkpoint, target)
    return target


def edit_meta(folder: Path, change) -> None:  # type: ignore[no-untyped-def]
    path = folder / "checkpoint.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def rehash(folder: Path) -> None:
    digest = hashlib.sha256((folder / "model.safetensors").read_bytes()).hexdigest()
    edit_meta(folder, lambda m: m.update(weights_sha256=digest))


def test_save_then_load_gives_identical_actions(ccdst_checkpoint: Path) -> None:
    from agent.config import PCNConfig
    from agent.pcn import PCNTrainer

    meta = read_meta(ccdst_checkpoint)
    config = PCNConfig.from_dict(meta.config)
    trainer = PCNTrainer(config)  # a fresh model, then the saved weights
    loaded = load_checkpoint(ccdst_checkpoint)
    trainer.model.load_state_dict(loaded.policy.model.state_dict())
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 4, (64, 2)).astype(np.float32)
    desired = np.column_stack([-rng.integers(1, 7, 64), rng.uniform(0, 6, 64)]).astype(np.float32)
    horizon = rng.integers(1, 7, 64).astype(np.float32)
    np.testing.assert_array_equal(trainer.policy.act(obs, desired, horizon), loaded.policy.act(obs, desired, horizon))
    trainer.close()


def test_checkpoint_metadata_is_complete(ccdst_checkpoint: Path) -> None:
    meta = read_meta(ccdst_checkpoint)
    assert meta.env.id == "ccdst-v0" and meta.format_version == 3
    assert meta.spaces.objective_names == ["time", "treasure"]
    assert meta.steps >= 1_500 and meta.seed == 0 and meta.wall_time > 0
    assert meta.command.startswith("test fixture")
    assert set(meta.versions) >= {"torch", "gymnasium", "pcn-explorer"}
    assert meta.metrics["hypervolume"] is not None and meta.metrics["hypervolume"] > 0
    front = json.loads((ccdst_checkpoint / "front.json").read_text())
    assert len(front["points"]) == meta.metrics["cardinality"] or len(front["points"]) >= meta.metrics["cardinality"]


def test_save_is_atomic_and_replaces(ccdst_checkpoint: Path, tmp_path: Path) -> None:
    from agent.checkpoint import save_checkpoint

    loaded = load_checkpoint(ccdst_checkpoint)
    meta = json.loads((ccdst_checkpoint / "checkpoint.json").read_text())
    for key in ("format_version", "model", "versions", "created", "weights_sha256"):
        meta.pop(key)
    points = [p.model_dump() for p in loaded.front.points]
    out = tmp_path / "out"
    save_checkpoint(out, loaded.policy.model, meta, points)
    save_checkpoint(out, loaded.policy.model, meta, points[:1])  # overwrite in place
    assert len(load_checkpoint(out).front.points) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging or retired folders left


def expect_error(folder: Path, *fragments: str) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(folder)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_truncated_weights(copy: Path) -> None:
    weights = copy / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    expect_error(copy, "model.safetensors", "sha256")
    rehash(copy)  # even with a matching hash, the file does not parse
    expect_error(copy, "model.safetensors", "not a readable safetensors file")


def test_wrong_shapes(copy: Path) -> None:
    state = {k: v.clone() for k, v in load_checkpoint(copy).policy.model.state_dict().items()}
    state["head.0.weight"] = torch.zeros(3, 3)
    save_file(state, str(copy / "model.safetensors"))
    rehash(copy)
    expect_error(copy, "model.safetensors", "head.0.weight", "shape")


def test_command_features_declared_without_their_tensors(copy: Path) -> None:
    # a format-3 checkpoint.json naming command features whose weights file lacks their tensors
    edit_meta(copy, lambda m: m["model"].update(command_features=8, command_feature_scale=3.0))
    expect_error(copy, "model.safetensors", "tensors missing", "command_frequencies", "command_shift")
    edit_meta(copy, lambda m: m["model"].update(command_features=10**6))
    expect_error(copy, "checkpoint.json", "model.command_features")
    edit_meta(copy, lambda m: m["model"].update(command_features=8, command_feature_scale=-1.0))
    expect_error(copy, "checkpoint.json", "model.command_feature_scale")
    edit_meta(copy, lambda m: m["model"].update(command_features=0, command_feature_scale=3.0))
    expect_error(copy, "checkpoint.json", "field 'model'", "only for command_features > 0")


def test_missing_field(copy: Path) -> None:
    edit_meta(copy, lambda m: m["model"].pop("hidden_dim"))
    expect_error(copy, "checkpoint.json", "model.hidden_dim", "Field required")


def test_unknown_format_version(copy: Path) -> None:
    edit_meta(copy, lambda m: m.update(format_version=99))
    expect_error(copy, "checkpoint.json", "format_version", "unknown format_version 99")


def test_inconsistent_dimensions(copy: Path) -> None:
    edit_meta(copy, lambda m: m.update(max_return=[0.0, 1.0, 2.0]))
    expect_error(copy, "checkpoint.json", "max_return")


def test_hostile_json_values(copy: Path) -> None:
    edit_meta(copy, lambda m: m["model"].update(hidden_dim=10**9))  # would allocate terabytes
    expect_error(copy, "model.hidden_dim")
    (copy / "checkpoint.json").write_text("{not json")
    expect_error(copy, "checkpoint.json", "not valid JSON")


def test_front_with_wrong_length_vectors(copy: Path) -> None:
    path = copy / "front.json"
    front = json.loads(path.read_text())
    front["points"][0]["desired_return"] = [1.0, 2.0, 3.0]
    path.write_text(json.dumps(front))
    expect_error(copy, "front.json", "points.0")


class _Payload:
    """Unpickling this writes a marker file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.write_text, (self.marker, "pwned"))


def test_pickle_payload_renamed_to_weights_never_executes(copy: Path, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    (copy / "model.safetensors").write_bytes(pickle.dumps(_Payload(marker)))
    rehash(copy)  # the attacker controls the whole folder, hash included
    expect_error(copy, "model.safetensors")
    torch_pickle = tmp_path / "torch.pt"
    torch.save({"x": _Payload(marker)}, torch_pickle)
    shutil.copy(torch_pickle, copy / "model.safetensors")
    rehash(copy)
    expect_error(copy, "model.safetensors")
    assert not marker.exists()


def test_cli_reports_a_broken_checkpoint_in_one_line(copy: Path) -> None:
    edit_meta(copy, lambda m: m.update(format_version=99))
    proc = subprocess.run(
        [sys.executable, "-m", "agent.cli", "eval", str(copy)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "format_version" in lines[0] and "Traceback" not in proc.stderr
