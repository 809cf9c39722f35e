"""The checkpoint registry: the checkpoint folders under one directory, addressed by folder name.

Clients name a checkpoint by its registry id (the folder's name), never by a path, so no request
can reach outside the directory. The directory is rescanned on every listing (one `scandir` and a
few `stat`s per folder), so a checkpoint written while the server runs, by a training run
finishing for instance, shows up without a restart. What was read is cached against each folder's
signature (mtimes and sizes of its files): metadata for listing, loaded policies for rollouts.

A folder that is not a valid checkpoint (bad JSON, corrupt or replaced weights, an environment id
that is not registered, a stray folder, a symlink loop) is listed as broken with the loader's error
and never takes the server down or hides the other entries. Loading one checkpoint holds only that
checkpoint's lock, so a slow or hostile one does not stall the others. A listing that sees the
leftovers of a save cut short (hidden `.<name>.tmp-...`/`.old-...` folders) lets
`agent.checkpoint.recover_interrupted_saves` restore or remove them.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from agent.checkpoint import (
    FRONT_FILE,
    META_FILE,
    WEIGHTS_FILE,
    Checkpoint,
    CheckpointMeta,
    FrontFile,
    load_checkpoint,
    read_front,
    read_meta,
    recover_interrupted_saves,
)

logger = logging.getLogger(__name__)

ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,127}$")
_SAVE_LEFTOVER = re.compile(r"^\..+\.(tmp|old)-\d")
_FILES = (META_FILE, FRONT_FILE, WEIGHTS_FILE)

Signature = tuple[tuple[int, int], ...]


def _unreadable(exc: OSError) -> str:
    return f"cannot be read: {exc.strerror or type(exc).__name__}"  # the reason, never the server's path


def _recovered(root: Path) -> bool:
    """Let recover_interrupted_saves clean up after saves cut short; True if it moved or removed anything."""
    changed = False
    for line in recover_interrupted_saves(root):
        logger.info("checkpoints folder %s: %s", root, line)
        changed = changed or not line.startswith("could not")
    return changed


class CheckpointNotFoundError(LookupError):
    """No checkpoint folder with that id."""

    def __init__(self, checkpoint_id: str) -> None:
        super().__init__(f"no checkpoint with id {checkpoint_id!r}")


class BrokenCheckpointError(ValueError):
    """The folder exists but does not hold a loadable checkpoint; the message says why."""


@dataclass(frozen=True)
class CheckpointEntry:
    """What the listing knows about one folder without loading its weights."""

    id: str
    meta: CheckpointMeta | None
    front_size: int | None
    error: str | None

    @property
    def ok(self) -> bool:
        return self.error is None


class CheckpointRegistry:
    """Scans `root` for checkpoint folders and caches what it reads from them (thread-safe)."""

    def __init__(self, root: Path, max_loaded: int = 16) -> None:
        self.root = Path(root)
        self.max_loaded = max_loaded
        self._lock = threading.Lock()
        self._load_locks: dict[str, threading.Lock] = {}
        self._entries: dict[str, tuple[Signature, CheckpointEntry]] = {}
        self._loaded: OrderedDict[str, tuple[Signature, Checkpoint]] = OrderedDict()
        self._load_errors: dict[str, tuple[Signature, str]] = {}

    # ------------------------------------------------------------------ listing
    def entries(self) -> list[CheckpointEntry]:
        """Every checkpoint folder under root, sorted by id; broken ones carry their error."""
        names, unreadable = self._folder_names()
        with self._lock:
            for gone in set(self._entries) - set(names):  # folders removed since the last scan
                self._entries.pop(gone, None)
                self._loaded.pop(gone, None)
                self._load_errors.pop(gone, None)
        return [
            CheckpointEntry(name, None, None, unreadable[name]) if name in unreadable else self._entry(name)
            for name in names
        ]

    def entry(self, checkpoint_id: str) -> CheckpointEntry:
        """One folder's entry (broken if it cannot even be read); raises CheckpointNotFoundError."""
        try:
            self._folder(checkpoint_id)
        except BrokenCheckpointError as exc:
            return CheckpointEntry(checkpoint_id, None, None, str(exc))
        return self._entry(checkpoint_id)

    def _folder_names(self) -> tuple[list[str], dict[str, str]]:
        """The folder names under root, and the entries that cannot even be stat'ed (a symlink
        loop, a dangling link's target gone with a permission error) with why: each is one
        broken entry, never the whole listing."""
        names: list[str] = []
        unreadable: dict[str, str] = {}
        leftovers = False
        try:
            with os.scandir(self.root) as scan:
                for entry in scan:
                    if entry.name.startswith("."):
                        leftovers = leftovers or _SAVE_LEFTOVER.match(entry.name) is not None
                        continue
                    try:
                        is_dir = entry.is_dir()
                    except OSError as exc:
                        names.append(entry.name)
                        unreadable[entry.name] = f"checkpoint {entry.name!r} {_unreadable(exc)}"
                        continue
                    if is_dir:
                        names.append(entry.name)
        except OSError as exc:
            logger.warning("cannot list checkpoints in %s: %s", self.root, exc)
            return [], {}
        if leftovers and _recovered(self.root):
            return self._folder_names()  # a restored folder is listed at once
        return sorted(names), unreadable

    def _folder(self, checkpoint_id: str) -> Path:
        """The folder of a valid id, never anything outside root."""
        if not ID_PATTERN.fullmatch(checkpoint_id):
            raise CheckpointNotFoundError(checkpoint_id)
        folder = self.root / checkpoint_id
        try:
            folder.stat()
        except FileNotFoundError:
            raise CheckpointNotFoundError(checkpoint_id) from None
        except OSError as exc:  # a symlink loop: it exists, and is broken
            raise BrokenCheckpointError(f"checkpoint {checkpoint_id!r} {_unreadable(exc)}") from None
        if not folder.is_dir():
            raise CheckpointNotFoundError(checkpoint_id)
        return folder

    def _signature(self, folder: Path) -> Signature:
        parts = []
        for name in _FILES:
            try:
                stat = (folder / name).stat()
                parts.append((stat.st_mtime_ns, stat.st_size))
            except OSError:
                parts.append((-1, -1))
        return tuple(parts)

    def _entry(self, name: str) -> CheckpointEntry:
        folder = self.root / name
        signature = self._signature(folder)
        with self._lock:
            cached = self._entries.get(name)
            load_error = self._load_errors.get(name)
        if cached is not None and cached[0] == signature:
            entry = cached[1]
        else:
            entry = self._read_entry(name, folder)
            with self._lock:
                self._entries[name] = (signature, entry)
        if entry.ok and load_error is not None and load_error[0] == signature:
            return CheckpointEntry(name, entry.meta, entry.front_size, load_error[1])
        return entry

    def _read_entry(self, name: str, folder: Path) -> CheckpointEntry:
        if not ID_PATTERN.fullmatch(name):
            return CheckpointEntry(
                name,
                None,
                None,
                "folder name is not usable as a checkpoint id (letters, digits and . _ + - only, at most 128)",
            )
        try:
            folder.stat()
            meta = read_meta(folder)
            front = read_front(folder, meta.spaces.reward_dim)
        except OSError as exc:
            return CheckpointEntry(name, None, None, f"checkpoint {name!r} {_unreadable(exc)}")
        except Exception as exc:  # a hostile folder must not break the listing
            return CheckpointEntry(name, None, None, self._message(exc))
        return CheckpointEntry(name, meta, len(front.points), None)

    def _message(self, exc: Exception) -> str:
        """The loader's message with the server's paths cut down to `<id>/<file>`."""
        text = str(exc) if isinstance(exc, ValueError | OSError) else f"{type(exc).__name__}: {exc}"
        root = str(self.root)
        for prefix in (str(self.root.resolve()) + os.sep, root + os.sep, root):
            text = text.replace(prefix, "")
        return text

    def front(self, checkpoint_id: str) -> tuple[CheckpointMeta, FrontFile]:
        """A checkpoint's metadata and learned front (no weights read); raises CheckpointNotFoundError or
        BrokenCheckpointError."""
        folder = self._folder(checkpoint_id)
        try:
            meta = read_meta(folder)
            return meta, read_front(folder, meta.spaces.reward_dim)
        except Exception as exc:
            raise BrokenCheckpointError(f"checkpoint {checkpoint_id!r} cannot be read: {self._message(exc)}") from None

    # ------------------------------------------------------------------ loading
    def cached(self, checkpoint_id: str) -> Checkpoint | None:
        """The loaded checkpoint if it is in the cache and its files have not changed since, else
        None (then `load` it from a worker thread). Costs a few `stat` calls and no reading, so the
        event loop can ask before it hands a start over to a thread: a click on a checkpoint already
        in use then reaches its rollout one thread hop sooner."""
        if not ID_PATTERN.fullmatch(checkpoint_id):
            return None
        return self._from_cache(checkpoint_id, self._signature(self.root / checkpoint_id))

    def _from_cache(self, checkpoint_id: str, signature: Signature) -> Checkpoint | None:
        """The cached load of `checkpoint_id` if it was made from files with `signature` (marked
        most recently used), else None."""
        with self._lock:
            cached = self._loaded.get(checkpoint_id)
            if cached is None or cached[0] != signature:
                return None
            self._loaded.move_to_end(checkpoint_id)
            return cached[1]

    def load(self, checkpoint_id: str) -> Checkpoint:
        """The loaded checkpoint (cached until its files change); raises CheckpointNotFoundError or
        BrokenCheckpointError. Blocking: call it from a worker thread."""
        folder = self._folder(checkpoint_id)
        entry = self._entry(checkpoint_id)
        if entry.error is not None:
            raise BrokenCheckpointError(f"checkpoint {checkpoint_id!r} cannot be loaded: {entry.error}")
        signature = self._signature(folder)
        with self._lock:
            load_lock = self._load_locks.setdefault(checkpoint_id, threading.Lock())
        with load_lock:  # one load of each checkpoint at a time: no two threads hash the same weights
            cached = self._from_cache(checkpoint_id, signature)
            if cached is not None:
                return cached
            try:
                checkpoint = load_checkpoint(folder)
            except Exception as exc:
                message = self._message(exc)
                logger.warning("checkpoint %s is broken: %s", checkpoint_id, message)
                with self._lock:
                    self._load_errors[checkpoint_id] = (signature, message)
                raise BrokenCheckpointError(f"checkpoint {checkpoint_id!r} cannot be loaded: {message}") from None
            with self._lock:
                self._load_errors.pop(checkpoint_id, None)
                self._loaded[checkpoint_id] = (signature, checkpoint)
                while len(self._loaded) > self.max_loaded:
                    self._loaded.popitem(last=False)
        return checkpoint
