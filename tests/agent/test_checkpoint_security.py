"""What a hostile checkpoint cannot do (issue 16): choose code, exhaust memory, lose a save."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from agent.checkpoint import (
    MAX_PARAMETERS,
    CheckpointError,
    load_checkpoint,
    recover_interrupted_saves,
)
from agent.envs import require_registered_env_id, require_safe_env_kwargs


@pytest.mark.parametrize(
    "env_id",
    ["ccdst-v0", "mo-lunar-lander-continuous-deterministic-v0", "mo-lunar-lander-continuous-v3", "mo-hopper-v5"],
)
def test_registered_ids_are_allowed(env_id: str) -> None:
    assert require_registered_env_id(env_id) == env_id


@pytest.mark.parametrize("env_id", ["this:Nothing-v0", "payload:Env-v0", "agent.envs.ccdst:ContinuousConvexDST"])
def test_ids_with_a_module_part_are_refused(env_id: str) -> None:
    with pytest.raises(ValueError, match="names a module") as info:
        require_registered_env_id(env_id)
    assert "\n" not in str(info.value)


def test_unregistered_ids_are_refused_with_close_matches() -> None:
    with pytest.raises(ValueError, match=r"not registered.*did you mean ccdst-v0") as info:
        require_registered_env_id("ccdst-v1")
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="mo-hopper-v5"):
        require_registered_env_id("mo-hoper-v5")
    with pytest.raises(ValueError, match="not registered"):
        require_registered_env_id("Nothing-v0\nInjected log line")


def test_safe_kwargs_pass_through() -> None:
    kwargs = {"continuous": True, "gravity": -9.8, "max_episode_steps": 200, "dst_map": [[0, 1], [2, None]]}
    assert require_safe_env_kwargs(kwargs) == kwargs


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"env_id": "this:Nothing-v0"}, "str values are not allowed"),
        ({"entry_point": {"a": 1}}, "dict values are not allowed"),
        ({"render_mode": None}, "chosen by the caller"),
        ({"_private": 1}, "not a plain identifier"),
        ({"x y": 1}, "not a plain identifier"),
        ({"big": 10**5000}, "out of range"),
        ({"nan": float("nan")}, "finite"),
        ({"deep": [[[1]]]}, "nest at most"),
        ({"long": [0] * 10_001}, "more than 10000"),
        ({"strings": [1, "os"]}, "str values are not allowed"),
    ],
)
def test_unsafe_kwargs_are_refused(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        require_safe_env_kwargs(kwargs)


# ----------------------------------------------------------------------------- checkpoints from data


REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def copy(ccdst_checkpoint: Path, tmp_path: Path) -> Path:
    target = tmp_path / "ckpt"
    shutil.copytree(ccdst_checkpoint, target)
    return target


def edit_meta(folder: Path, change) -> None:
    path = folder / "checkpoint.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def test_a_module_part_in_the_env_id_never_runs(copy: Path, tmp_path: Path) -> None:
    """The probe of issue 16: `payload:Env-v0` with a payload.py beside the checkpoint, loaded by
    `pcn eval` from that folder, used to import (run) payload.py."""
    marker = tmp_path / "ran"
    (tmp_path / "payload.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    edit_meta(copy, lambda m: m["env"].update(id="payload:Env-v0"))
    with pytest.raises(CheckpointError, match=r"checkpoint.json: field 'env.id'.*names a module"):
        load_checkpoint(copy)
    result = subprocess.run(
        [sys.executable, "-m", "agent.cli", "eval", str(copy)],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert not marker.exists()
    assert result.returncode == 2, result.stderr
    assert "names a module" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_an_unregistered_env_id_is_a_broken_checkpoint(copy: Path) -> None:
    edit_meta(copy, lambda m: m["env"].update(id="ccdst-v9"))
    with pytest.raises(CheckpointError, match=r"field 'env.id'.*not registered.*did you mean ccdst-v0"):
        load_checkpoint(copy)


def test_string_env_kwargs_are_refused(copy: Path) -> None:
    edit_meta(copy, lambda m: m["env"].update(kwargs={"env_id": "this:Nothing-v0"}))
    with pytest.raises(CheckpointError, match=r"field 'env.kwargs'.*str values are not allowed"):
        load_checkpoint(copy)


def test_make_env_checks_an_unvalidated_meta_too(copy: Path) -> None:
    loaded = load_checkpoint(copy)
    bad_env = loaded.meta.env.model_construct(id="this:Nothing-v0", kwargs={})
    loaded.meta = loaded.meta.model_construct(**{**dict(loaded.meta), "env": bad_env})
    with pytest.raises(ValueError, match="names a module"):
        loaded.make_env()


def rehash(folder: Path) -> None:
    digest = hashlib.sha256((folder / "model.safetensors").read_bytes()).hexdigest()
    edit_meta(folder, lambda m: m.update(weights_sha256=digest))


def _peak_rss_kb(code: str) -> tuple[int, str]:
    """Run `code` in a fresh interpreter and return its peak RSS (kB) and stderr."""
    script = (
        code + "\nimport resource, sys\nsys.stderr.write(f'RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}')\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=REPO)
    rss = int(result.stderr.rsplit("RSS ", 1)[1])
    return rss, result.stderr


def test_declared_shapes_are_checked_before_allocating(copy: Path) -> None:
    """Issue 16 item 4: obs_dim 100000 and hidden 8192 in a 32 KB checkpoint.json made the loader
    build a 3.5 GB model before comparing shapes. Now the header is compared first."""

    def enlarge(meta: dict) -> None:
        meta["model"].update(obs_dim=100_000, hidden_dim=8192)
        meta["spaces"]["observation"]["shape"] = [100_000]

    edit_meta(copy, enlarge)
    code = textwrap.dedent(f"""
        import sys
        from agent.checkpoint import CheckpointError, load_checkpoint
        try:
            load_checkpoint({str(copy)!r})
        except CheckpointError as exc:
            sys.stderr.write(str(exc) + "\\n")
    """)
    rss_kb, stderr = _peak_rss_kb(code)
    assert f"at most {MAX_PARAMETERS:,} are allowed" in stderr
    assert rss_kb < 1_000_000, f"peak RSS {rss_kb} kB"  # torch alone is ~350 MB; the model would be 3.5 GB


def test_a_header_that_disagrees_is_refused_before_loading(copy: Path) -> None:
    """A model within the parameter bound, whose weights file declares other shapes."""
    edit_meta(copy, lambda m: m["model"].update(hidden_dim=m["model"]["hidden_dim"] * 2))
    with pytest.raises(
        CheckpointError, match=r"model.safetensors: tensor '.*' has shape \[.*\], checkpoint.json implies"
    ):
        load_checkpoint(copy)


def test_a_huge_header_length_is_refused(copy: Path) -> None:
    weights = copy / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes((2**40).to_bytes(8, "little") + data[8:])
    rehash(copy)
    with pytest.raises(CheckpointError, match="header of 1099511627776 bytes is too large"):
        load_checkpoint(copy)


def test_saved_files_are_readable_by_others(copy: Path, tmp_path: Path) -> None:
    """Issue 16 item 10: safetensors writes 0600 while the folder is 0755."""
    out = _resave(copy, tmp_path / "shared")
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    for name in ("model.safetensors", "checkpoint.json", "front.json"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644, name


_RESAVE_SOURCE = """
import json
from agent.checkpoint import load_checkpoint, save_checkpoint

def _resave(source, out, steps=None):
    loaded = load_checkpoint(source)
    meta = json.loads((source / "checkpoint.json").read_text())
    for key in ("format_version", "model", "versions", "created", "weights_sha256"):
        meta.pop(key)
    if steps is not None:
        meta["steps"] = steps
    return save_checkpoint(out, loaded.policy.model, meta, [p.model_dump() for p in loaded.front.points])
"""
_namespace: dict = {}
exec(_RESAVE_SOURCE, _namespace)  # the same function here and in the killed child processes
_resave = _namespace["_resave"]


def _killed_save(source: Path, out: Path, kill_at: str, exchange: bool) -> subprocess.CompletedProcess[str]:
    """Save `source` over `out` in a child process that SIGKILLs itself at `kill_at`: 'cleanup'
    (right after the new folder is in place) or 'second-rename' (between the two renames of a
    file system without an atomic swap)."""
    code = textwrap.dedent(f"""
        import os, signal
        from pathlib import Path
        import agent.checkpoint as ck
        {{RESAVE}}
        if not {exchange!r}:
            ck._exchange = lambda first, second: False
        real_replace, real_rmtree = os.replace, ck.shutil.rmtree
        calls = []
        def replace(src, dst):
            calls.append(1)
            if {kill_at!r} == "second-rename" and len(calls) == 2:
                os.kill(os.getpid(), signal.SIGKILL)
            real_replace(src, dst)
        def rmtree(path, *args, **kwargs):
            if {kill_at!r} == "cleanup":
                os.kill(os.getpid(), signal.SIGKILL)
            real_rmtree(path, *args, **kwargs)
        ck.os.replace = replace
        ck.shutil.rmtree = rmtree
        _resave(Path({str(source)!r}), Path({str(out)!r}), steps=123456)
    """).replace("{RESAVE}", _RESAVE_SOURCE)
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_save_killed_after_the_swap_leaves_the_new_checkpoint(copy: Path, tmp_path: Path) -> None:
    out = _resave(copy, tmp_path / "store" / "ccdst")
    old_steps = load_checkpoint(out).meta.steps
    result = _killed_save(copy, out, "cleanup", exchange=True)
    assert result.returncode == -9, result.stderr
    assert load_checkpoint(out).meta.steps == 123456 != old_steps  # the new one, complete
    (leftover,) = _hidden(out.parent)  # the old copy, left by the killed process
    assert recover_interrupted_saves(out.parent) == [f"removed {leftover}"]
    assert _hidden(out.parent) == []


def test_a_save_killed_between_two_renames_is_recovered(copy: Path, tmp_path: Path) -> None:
    """Issue 16 item 5: where no atomic swap exists, a kill between the renames used to leave no
    checkpoint at all and the old one as a hidden folder nothing restored."""
    out = _resave(copy, tmp_path / "store" / "ccdst")
    old_steps = load_checkpoint(out).meta.steps
    result = _killed_save(copy, out, "second-rename", exchange=False)
    assert result.returncode == -9, result.stderr
    assert not out.exists() and len(_hidden(out.parent)) == 2  # the old copy and the unrenamed new one
    lines = recover_interrupted_saves(out.parent)
    assert sorted(line.split()[0] for line in lines) == ["removed", "restored"]
    assert load_checkpoint(out).meta.steps == old_steps
    assert _hidden(out.parent) == []


def test_the_next_save_cleans_up_and_the_swap_is_used(copy: Path, tmp_path: Path) -> None:
    out = _resave(copy, tmp_path / "store" / "ccdst")
    _killed_save(copy, out, "cleanup", exchange=True)
    assert len(_hidden(out.parent)) == 1
    inode = out.stat().st_ino
    _resave(copy, out, steps=7)
    assert _hidden(out.parent) == [] and load_checkpoint(out).meta.steps == 7
    assert out.stat().st_ino != inode


def test_a_live_processs_leftovers_are_left_alone(tmp_path: Path) -> None:
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        leftover = tmp_path / f".ccdst.tmp-{sleeper.pid}-0123abcd"
        leftover.mkdir()
        assert recover_interrupted_saves(tmp_path) == []
        assert leftover.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert recover_interrupted_saves(tmp_path) == [f"removed {leftover.name}"]


def _pcn_eval(folder: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agent.cli", "eval", str(folder)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[" * 100_000 + "]" * 100_000, "not valid JSON (nested too deeply)"),
        ('{"format_version": ' + "9" * 5000 + "}", "not valid JSON (Exceeds the limit"),
    ],
    ids=["deeply-nested", "5000-digit-integer"],
)
def test_pcn_eval_reports_hostile_json_in_one_line(copy: Path, text: str, fragment: str) -> None:
    """Item 6: these printed 32-47 lines of traceback with exit 1."""
    (copy / "checkpoint.json").write_text(text)
    with pytest.raises(CheckpointError, match=r"checkpoint.json: " + re.escape(fragment)):
        load_checkpoint(copy)
    result = _pcn_eval(copy)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and fragment in result.stderr, result.stderr


def test_pcn_eval_reports_an_unknown_env_id_in_one_line(copy: Path) -> None:
    edit_meta(copy, lambda m: m["env"].update(id="mo-mountaincarcontinuous-v9"))
    result = _pcn_eval(copy)
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("pcn eval: error: ") and "did you mean mo-mountaincarcontinuous-v0" in line


def test_pcn_eval_reports_an_environment_that_cannot_be_made_in_one_line(copy: Path) -> None:
    """Keyword arguments that are plain data but that the environment does not take."""
    edit_meta(copy, lambda m: m["env"].update(kwargs={"no_such_option": 1}))
    with pytest.raises(
        CheckpointError, match=r"^ckpt/checkpoint.json: field 'env': ccdst-v0 cannot be made \(TypeError"
    ):
        load_checkpoint(copy).make_env()
    result = _pcn_eval(copy)
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("pcn eval: error: ckpt/checkpoint.json: field 'env'") and "no_such_option" in line
