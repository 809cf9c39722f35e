"""Fixtures for the server tests: tiny seeded checkpoints trained once per session, and apps on tmp paths.

The checkpoints come from real `pcn train` runs (tests/conftest.py's `tiny_trainings`: CCDST and the
lunar lander), so the server is tested against exactly what the trainer writes.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from server_helpers import CCDST, AppFactory, Trained

from server.app import create_app
from server.settings import Settings

if TYPE_CHECKING:
    from fastapi.testclient import TestClient


def pytest_configure(config: pytest.Config) -> None:
    # Starlette nudges towards httpx2, which is not installed; httpx works and is what we pin.
    # (Registered before the test modules import the TestClient, which is why conftest does not.)
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture(scope="session")
def trained(tiny_trainings: Any, tmp_path_factory: pytest.TempPathFactory) -> Trained:
    """The session's tiny trainings (tests/conftest.py), copied so these tests can add runs freely."""
    copy = tiny_trainings.copy_to(tmp_path_factory.mktemp("server-trained"))
    return Trained(copy.checkpoints_dir, copy.store_path)


@pytest.fixture
def trained_settings(trained: Trained, tmp_path: Path) -> Settings:
    """Default settings (loopback host checks included) on the trained checkpoints."""
    return Settings(
        checkpoints_dir=trained.checkpoints_dir, store_path=trained.store_path, frontend_dir=tmp_path / "no-frontend"
    )


@pytest.fixture
def checkpoints_copy(trained: Trained, tmp_path: Path) -> Path:
    """A writable copy of the trained CCDST checkpoint folder, for tests that add or break folders."""
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    shutil.copytree(trained.checkpoint(CCDST), folder / CCDST)
    return folder


@pytest.fixture
def make_client(trained: Trained, tmp_path: Path) -> Iterator[AppFactory]:
    """Build an app on the trained checkpoints (overridable settings) and enter its TestClient."""
    clients: list[TestClient] = []

    from fastapi.testclient import TestClient

    def make(**overrides: Any) -> TestClient:
        values: dict[str, Any] = {
            "checkpoints_dir": trained.checkpoints_dir,
            "store_path": trained.store_path,
            "frontend_dir": tmp_path / "no-frontend",
            "baselines_dir": None,
            "allowed_hosts": ["testserver"],  # the TestClient's host; the defaults are tested on their own
            "sse_poll_seconds": 0.05,
            "shutdown_grace_seconds": 10,
            **overrides,
        }
        client = TestClient(create_app(Settings(**values)))
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in reversed(clients):
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: AppFactory) -> TestClient:
    return make_client()
