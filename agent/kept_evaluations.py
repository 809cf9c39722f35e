"""Time travel through training: every evaluation of a recorded run keeps its network.

Each kept evaluation is a checkpoint folder (written by `agent.checkpoint.save_checkpoint`, so it
is safetensors and JSON, atomic, and loads through the same validated loader) in the run's folder
next to the run store:

    <store dir>/runs/<run id>/evals/<step>/{model.safetensors, checkpoint.json, front.json}

`step` is the environment step of the evaluation (a plain decimal number), `front.json` the front
that evaluation measured and `checkpoint.json` the run's metadata at that step (its `steps` is the
step, its `metrics` the evaluation's indicators). A retention limit (`PCNConfig.keep_evaluations`)
bounds how many a run keeps: past it the evaluation whose removal leaves the smallest gap between
its neighbours is removed (the first, the latest and the best by hypervolume so far stay), which
thins old evaluations evenly as a run goes on. Removal renames the folder to a hidden name first, so a reader sees a
kept evaluation whole or not at all.

The folder is written before the evaluation's front reaches the run store (the trainer calls
`on_evaluated_network` before `on_evaluation`), so a front that a monitor shows live already has
its network on disk.
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import shutil
from pathlib import Path
from typing import Any

from agent.checkpoint import save_checkpoint
from agent.model import PCNModel

logger = logging.getLogger(__name__)

RUNS_FOLDER = "runs"
EVALS_FOLDER = "evals"
RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,127}$")
"""Run ids whose evaluations can be kept: the checkpoint registry's id rule (no path separators,
no leading dot), so a run id names one folder and never a path."""
STEP_PATTERN = re.compile(r"^(0|[1-9][0-9]{0,14})$")
"""A kept evaluation's folder name: its step, in decimal without leading zeros."""
DEFAULT_KEEP_EVALUATIONS = 20
_DROPPED = ".dropped-"


def runs_root(store_path: str | Path) -> Path:
    """The folder holding every run's own folder: `runs/` next to the store file."""
    return Path(store_path).parent / RUNS_FOLDER


def evaluations_dir(store_path: str | Path, run_id: str) -> Path:
    """Where run `run_id`'s kept evaluations live; ValueError for a run id that is not one folder name."""
    if not RUN_ID_PATTERN.fullmatch(run_id):
        raise ValueError(f"run id {run_id!r} cannot name a folder (letters, digits and . _ + - only, at most 128)")
    return runs_root(store_path) / run_id / EVALS_FOLDER


def kept_steps(folder: str | Path) -> list[int]:
    """The steps of the kept evaluations in an evals folder, ascending (hidden and stray names skipped)."""
    try:
        names = [entry.name for entry in os.scandir(folder) if entry.is_dir(follow_symlinks=False)]
    except OSError:
        return []
    return sorted(int(name) for name in names if STEP_PATTERN.fullmatch(name))


def steps_to_drop(steps: list[int], limit: int, protected: frozenset[int] = frozenset()) -> list[int]:
    """Which of `steps` (ascending) to remove so at most `limit` remain, thinning evenly: each time
    the interior step whose neighbours are closest together goes (the older one on a tie); the
    first and the last stay while `limit` >= 2, and so do `protected` steps (the best evaluation so
    far) as long as something else can go. `limit` 0 keeps none, 1 only the last."""
    kept = list(steps)
    dropped: list[int] = []
    if limit <= 0:
        return kept
    while len(kept) > limit:
        if limit == 1:
            return dropped + kept[:-1]
        gaps = [(kept[i + 1] - kept[i - 1], i) for i in range(1, len(kept) - 1) if kept[i] not in protected]
        if not gaps:  # everything in between is protected: thin those too
            gaps = [(kept[i + 1] - kept[i - 1], i) for i in range(1, len(kept) - 1)]
        dropped.append(kept.pop(min(gaps)[1]))
    return dropped


class EvaluationKeeper:
    """Writes each evaluation's network into a run's evals folder and keeps at most `limit` of them;
    the one with the highest hypervolume so far is not thinned (a keep_best run's result)."""

    def __init__(self, folder: Path, limit: int = DEFAULT_KEEP_EVALUATIONS) -> None:
        self.folder = Path(folder)
        self.limit = limit
        self.best: tuple[float, int] | None = None

    def keep(self, step: int, model: PCNModel, meta: dict[str, Any], points: list[dict[str, Any]]) -> Path | None:
        """Save the evaluation at `step` (a checkpoint folder) and thin the folder; None when keeping is off."""
        if self.limit <= 0:
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        target = save_checkpoint(self.folder / str(int(step)), model, {**meta, "steps": int(step)}, points)
        hypervolume = meta.get("metrics", {}).get("hypervolume")
        if isinstance(hypervolume, float) and (self.best is None or hypervolume >= self.best[0]):
            self.best = (hypervolume, int(step))  # ties: the later one, as keep_best chooses
        protected = frozenset() if self.best is None else frozenset({self.best[1]})
        for old in steps_to_drop(kept_steps(self.folder), self.limit, protected):
            self._remove(old)
        return target

    def _remove(self, step: int) -> None:
        source = self.folder / str(step)
        hidden = self.folder / f"{_DROPPED}{step}-{secrets.token_hex(4)}"
        try:
            os.replace(source, hidden)  # one rename: a reader never sees half of it
        except OSError as exc:
            logger.warning("could not thin kept evaluation %s: %s", source, exc)
            return
        shutil.rmtree(hidden, ignore_errors=True)

    def clean_leftovers(self) -> None:
        """Remove what a keeper killed between its rename and its delete left behind."""
        try:
            entries = [entry for entry in os.scandir(self.folder) if entry.name.startswith(_DROPPED)]
        except OSError:
            return
        for entry in entries:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
