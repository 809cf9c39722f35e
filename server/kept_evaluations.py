"""Kept evaluations of training runs, addressed like checkpoints: `<run id>@<step>`.

A training run keeps each evaluation's network as a checkpoint folder in
`<store dir>/runs/<run id>/evals/<step>/` (`agent.kept_evaluations`). `ExplorerRegistry` is the
checkpoint registry the server uses: an id of the form `<run id>@<step>` names such a folder and
everything else a folder of the checkpoints directory. So every route that takes a checkpoint id
(its metadata, its front, REST rollouts, the rollout websocket, exports) works on a kept
evaluation too, through the same validated loader (sizes, JSON fields, the weights' hash,
safetensors only) and the same cache.

A client never sends a path: the run id must match the registry's id rule (no separators, no leading
dot) and the step is a decimal number, so the id names one folder under the runs folder; a run or
evaluation folder that is a symlink leading out of the runs folder is refused as not found.
"""

from __future__ import annotations

import re
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from agent.checkpoint import Checkpoint, CheckpointMeta, FrontFile
from agent.kept_evaluations import EVALS_FOLDER, kept_steps, runs_root
from server.registry import BrokenCheckpointError, CheckpointEntry, CheckpointNotFoundError, CheckpointRegistry

EVALUATION_ID = re.compile(r"^(?P<run>[A-Za-z0-9][A-Za-z0-9._+-]{0,127})@(?P<step>0|[1-9][0-9]{0,14})$")
MAX_RUN_REGISTRIES = 32
"""Runs whose kept evaluations stay cached at once (each a small registry of its own)."""


def evaluation_id(run_id: str, step: int) -> str:
    return f"{run_id}@{step}"


@dataclass(frozen=True)
class KeptEvaluation:
    """One kept evaluation as listed: its id, run and step, and the registry's entry."""

    run_id: str
    step: int
    entry: CheckpointEntry


class ExplorerRegistry(CheckpointRegistry):
    """The checkpoints folder's registry, plus kept evaluations under `runs` (ids `<run id>@<step>`)."""

    def __init__(self, root: Path, runs: Path, max_loaded: int = 16) -> None:
        super().__init__(root, max_loaded)
        self.runs = Path(runs)
        self._runs_lock = threading.Lock()
        self._run_registries: OrderedDict[str, CheckpointRegistry] = OrderedDict()

    @classmethod
    def for_store(cls, checkpoints_dir: Path, store_path: Path) -> ExplorerRegistry:
        return cls(checkpoints_dir, runs_root(store_path))

    # ------------------------------------------------------------------ kept evaluations
    def _run_folder(self, run_id: str) -> Path | None:
        """The run's evals folder if it is inside the runs folder (no symlink leads out), else None."""
        folder = self.runs / run_id / EVALS_FOLDER
        try:
            if not folder.resolve(strict=True).is_relative_to(self.runs.resolve(strict=True)):
                return None
        except OSError:
            return None
        return folder

    def _run_registry(self, run_id: str) -> CheckpointRegistry | None:
        folder = self._run_folder(run_id)
        if folder is None:
            return None
        with self._runs_lock:
            registry = self._run_registries.get(run_id)
            if registry is None:
                registry = self._run_registries[run_id] = CheckpointRegistry(folder, max_loaded=4)
            self._run_registries.move_to_end(run_id)
            while len(self._run_registries) > MAX_RUN_REGISTRIES:
                self._run_registries.popitem(last=False)
        return registry

    def _split(self, checkpoint_id: str) -> tuple[CheckpointRegistry, str] | None:
        """(the run's registry, the step's folder name) for an evaluation id; None for a checkpoint id."""
        if "@" not in checkpoint_id:
            return None
        match = EVALUATION_ID.fullmatch(checkpoint_id)
        registry = None if match is None else self._run_registry(match["run"])
        if match is None or registry is None:
            raise CheckpointNotFoundError(checkpoint_id)
        step_folder = registry.root / match["step"]
        try:
            inside = step_folder.resolve(strict=True).parent == registry.root.resolve(strict=True)
        except OSError:
            inside = False
        if not inside:
            raise CheckpointNotFoundError(checkpoint_id)
        return registry, match["step"]

    def evaluations(self, run_id: str) -> list[KeptEvaluation]:
        """A run's kept evaluations, oldest first (none for a run id that cannot name a folder)."""
        if EVALUATION_ID.fullmatch(evaluation_id(run_id, 0)) is None:
            return []
        registry = self._run_registry(run_id)
        if registry is None:
            return []
        kept = []
        for step in kept_steps(registry.root):
            try:
                entry = registry.entry(str(step))
            except CheckpointNotFoundError:  # thinned away meanwhile
                continue
            kept.append(KeptEvaluation(run_id, step, _renamed(entry, evaluation_id(run_id, step))))
        return kept

    # ------------------------------------------------------------------ the registry's doors
    def entry(self, checkpoint_id: str) -> CheckpointEntry:
        split = self._split(checkpoint_id)
        if split is None:
            return super().entry(checkpoint_id)
        return _renamed(split[0].entry(split[1]), checkpoint_id)

    def front(self, checkpoint_id: str) -> tuple[CheckpointMeta, FrontFile]:
        split = self._split(checkpoint_id)
        if split is None:
            return super().front(checkpoint_id)
        try:
            return split[0].front(split[1])
        except BrokenCheckpointError as exc:
            raise BrokenCheckpointError(_named(str(exc), split[1], checkpoint_id)) from None

    def cached(self, checkpoint_id: str) -> Checkpoint | None:
        if "@" in checkpoint_id:  # a kept evaluation's folder checks read more than stat: load it in a thread
            return None
        return super().cached(checkpoint_id)

    def load(self, checkpoint_id: str) -> Checkpoint:
        split = self._split(checkpoint_id)
        if split is None:
            return super().load(checkpoint_id)
        try:
            return split[0].load(split[1])
        except BrokenCheckpointError as exc:
            raise BrokenCheckpointError(_named(str(exc), split[1], checkpoint_id)) from None


def _named(message: str, step: str, checkpoint_id: str) -> str:
    """A sub-registry's message, naming the kept evaluation by its id rather than its step folder."""
    return message.replace(f"checkpoint {step!r}", f"kept evaluation {checkpoint_id!r}", 1)


def _renamed(entry: CheckpointEntry, checkpoint_id: str) -> CheckpointEntry:
    error = None if entry.error is None else _named(entry.error, checkpoint_id.rsplit("@", 1)[1], checkpoint_id)
    return CheckpointEntry(checkpoint_id, entry.meta, entry.front_size, error)
