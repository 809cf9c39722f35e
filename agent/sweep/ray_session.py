"""Ray for the duration of a sweep: a local cluster that writes only where it is told, or a
connection to an existing cluster."""

from __future__ import annotations

import logging
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from agent.sweep.spec import SweepError

_LOCAL_TOKEN = secrets.token_hex(32)
"""Token of the local clusters this process starts. Without one Ray 2.61 writes a token file into the
home directory; Ray caches the token per process, so every local session here uses the same one."""


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the duration (Ray reads them at init and at fit)."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, old in saved.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


QUIET_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AIR_NEW_OUTPUT": "0", "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1"}
"""No usage stats; Tune's old, silent reporter at verbose=0 (our progress bar instead of its tables);
no CSV or TensorBoard result files (the run store is the sink; the JSON logger is added explicitly)."""


@contextmanager
def ray_session(address: str | None, temp_dir: Path | None = None) -> Iterator[None]:
    """Ray for the duration: a local cluster on all cores, or a connection to the cluster at `address`.

    Worker output is not echoed to the driver: Tune records each trial's error in its folder.
    """
    import ray

    with _environment(QUIET_ENV):
        if ray.is_initialized():  # the caller's Ray (a notebook, a test): use it and leave it running
            yield
        elif address is None:
            with _local_ray(temp_dir):
                yield
        else:
            _connect(address)
            try:
                yield
            finally:
                ray.shutdown()


def _connect(address: str) -> None:
    """Join the cluster at `address`; a wrong address or a missing token is the user's to fix."""
    import ray
    from ray.exceptions import AuthenticationError

    try:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, AuthenticationError) as exc:
        raise SweepError(f"cannot join the Ray cluster at {address}: {exc}") from None


@contextmanager
def _local_ray(temp_dir: Path | None) -> Iterator[None]:
    """A local Ray that writes only where we say: session files and file locks under `temp_dir` (by
    default a fresh temporary folder, removed afterwards) rather than /tmp/ray, no dashboard, and no
    token file in the home directory (the token comes from the environment)."""
    import ray

    session_dir = Path(tempfile.mkdtemp(prefix="pcn-ray-") if temp_dir is None else temp_dir).resolve()
    session_dir.mkdir(parents=True, exist_ok=True)
    env = {"RAY_TMPDIR": str(session_dir)}
    if not {"RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"} & set(os.environ):
        env["RAY_AUTH_TOKEN"] = _LOCAL_TOKEN
    with _environment(env):
        try:
            ray.init(  # "local": a new cluster even when RAY_ADDRESS names another one
                address="local",
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
                _temp_dir=str(session_dir),
            )
            yield
        finally:
            ray.shutdown()
            if temp_dir is None:
                shutil.rmtree(session_dir, ignore_errors=True)
