"""Fixtures for the browser tests: tiny checkpoints trained once, the real server on a free port,
and Debian's headless Chromium driven by Playwright.

Every page a test opens records its console errors and uncaught exceptions; a test fails if there
are any. Set PCN_E2E_SCREENSHOTS to a folder (e.g. docs/screenshots) to keep the screenshots the
tests take; by default they go to a temporary folder.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import Server, free_port, serve

CHROMIUM = os.environ.get("PCN_E2E_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    # Software WebGL, so the 3-D scatter, the scatter matrix and parallel coordinates render here.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


@dataclass
class PageProblems:
    """Console errors and uncaught exceptions of one page."""

    errors: list[str] = field(default_factory=list)

    def console(self, message: Any) -> None:
        if message.type == "error":
            self.errors.append(f"console error: {message.text} ({message.location.get('url', '')})")

    def page_error(self, error: Any) -> None:
        self.errors.append(f"uncaught exception: {error}")


def pytest_configure(config: pytest.Config) -> None:
    # The server runs in this process: Box2D's SWIG types and Gymnasium's Box casts warn on import
    # and on every lunar lander rollout. They say nothing about the dashboard.
    for message in ("builtin type Swig", "builtin type swigvarlink", ".*precision lowered by casting"):
        config.addinivalue_line("filterwarnings", f"ignore:{message}")


def _pcn() -> list[str]:
    script = Path(sys.executable).with_name("pcn")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "agent.cli"]


@pytest.fixture(scope="session")
def trained(tiny_trainings: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The checkpoints folder and run store of the session's tiny trainings, copied for these tests."""
    copy = tiny_trainings.copy_to(tmp_path_factory.mktemp("e2e"))
    return copy.checkpoints_dir, copy.store_path


@pytest.fixture(scope="session")
def server(trained: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The real app (create_app) served by uvicorn in a background thread."""
    from server.settings import Settings

    checkpoints, store = trained
    settings = Settings(
        port=free_port(),
        checkpoints_dir=checkpoints,
        store_path=store,
        run_logs_dir=tmp_path_factory.mktemp("run-logs"),
    )
    if os.environ.get("PCN_E2E_FRONTEND"):  # another copy of the pages, e.g. to show a test failing without a fix
        settings = settings.model_copy(update={"frontend_dir": Path(os.environ["PCN_E2E_FRONTEND"])})
    with serve(settings) as running:
        yield running


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"the browser tests need Chromium at {CHROMIUM} (run `make chromium`, or set PCN_E2E_CHROMIUM)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def _checked_page(context: Any) -> Iterator[Any]:
    """A page of `context` that fails the test on any console error or uncaught exception."""
    context.set_default_timeout(20_000)
    page = context.new_page()
    problems = PageProblems()
    page.on("console", problems.console)
    page.on("pageerror", problems.page_error)
    yield page
    # Let pending work (redraws, sockets closing) surface its errors before judging.
    page.wait_for_timeout(200)
    context.close()
    assert not problems.errors, "the page logged errors:\n" + "\n".join(problems.errors)


@pytest.fixture
def page(browser: Any, server: Server) -> Iterator[Any]:
    """A fresh page (own storage) at desktop size (1400 px); fails the test on any console error."""
    yield from _checked_page(browser.new_context(viewport={"width": 1400, "height": 900}, base_url=server.url))


@pytest.fixture
def phone(browser: Any, server: Server) -> Iterator[Any]:
    """A fresh page on a phone (390 x 844, touch); fails the test on any console error."""
    context = browser.new_context(
        viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True, base_url=server.url
    )
    yield from _checked_page(context)


@pytest.fixture(scope="session")
def screenshots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where screenshots go: $PCN_E2E_SCREENSHOTS (relative to the repo root) or a temporary folder."""
    wanted = os.environ.get("PCN_E2E_SCREENSHOTS")
    if not wanted:
        return tmp_path_factory.mktemp("screenshots")
    folder = Path(wanted)
    if not folder.is_absolute():
        folder = Path(__file__).resolve().parents[2] / folder
    folder.mkdir(parents=True, exist_ok=True)
    return folder
