"""The 3-D view in the browser (issue 18, item 13): the header's link opens it on the checkpoint and
front point Explore shows, its way back opens Explore there, and two viser tabs keep their own
checkpoint.

The server runs here with its 3-D view beside it (the session's server has none), on the session's
tiny checkpoints. Viser's page is driven as a person would: its checkpoint dropdown is clicked and
an option picked.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from e2e_helpers import CCDST, LANDER, Server, free_port, result, serve

pytestmark = pytest.mark.e2e

TIMEOUT = 60_000


@pytest.fixture(scope="module")
def viser_server(trained: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The real app with its 3-D view (viser_port=0: any free port), served by uvicorn."""
    from server.settings import Settings

    checkpoints, store = trained
    settings = Settings(
        port=free_port(),
        checkpoints_dir=checkpoints,
        store_path=store,
        run_logs_dir=tmp_path_factory.mktemp("run-logs"),
        viser_port=0,
    )
    with serve(settings, name="e2e-viser-server") as running:
        yield running


@pytest.fixture
def context(browser: Any, viser_server: Server) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 900}, base_url=viser_server.url)
    context.set_default_timeout(TIMEOUT)
    yield context
    context.close()


def _viser_tab(context: Any, url: str) -> Any:
    """A viser page, once its GUI shows a checkpoint."""
    tab = context.new_page()
    tab.goto(url)
    tab.get_by_text("Clear rollouts").wait_for()
    return tab


def _shown_checkpoint(tab: Any) -> str:
    return str(tab.get_by_label("Checkpoint", exact=True).input_value())


def _pick_checkpoint(tab: Any, checkpoint: str) -> None:
    """Choose `checkpoint` in the tab's dropdown, and wait until the tab shows it."""
    picker = tab.get_by_label("Checkpoint", exact=True)
    picker.click()
    tab.get_by_role("option", name=checkpoint, exact=True).click()
    deadline = time.monotonic() + TIMEOUT / 1000
    while picker.input_value() != checkpoint:
        assert time.monotonic() < deadline, f"the dropdown did not switch to {checkpoint}"
        tab.wait_for_timeout(50)
    env_id = "ccdst" if checkpoint == CCDST else "lunar-lander"
    tab.wait_for_function("(text) => document.body.innerText.includes(text)", arg=env_id)


def _back_link(tab: Any) -> str:
    link = tab.get_by_role("link", name="← Back to Explore")
    link.wait_for()
    return str(link.get_attribute("href"))


def test_the_3d_view_opens_on_explores_point_links_back_and_keeps_each_tab_apart(
    context: Any, viser_server: Server, trained: tuple[Path, Path]
) -> None:
    explore = context.new_page()
    explore.goto(f"/?checkpoint={LANDER}")
    link = explore.locator("a.viser-link")
    link.wait_for()
    explore.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    explore.locator("#points-details summary").click()
    explore.locator('button[aria-label="Run point 2"]').click()
    result(explore)
    href = str(link.get_attribute("href"))
    socket = parse_qs(urlsplit(href).query)["websocket"][0]
    assert urlsplit(socket).path == f"/open/{LANDER}/2"

    # The link's tab: the lander, with front point 2 rolled out, and the way back to it.
    linked = _viser_tab(context, href)
    linked.wait_for_function("() => document.body.innerText.includes('#1: achieved')")
    assert _shown_checkpoint(linked) == LANDER
    assert "front point 2" in linked.locator("body").inner_text()
    back = _back_link(linked)
    assert back.startswith(viser_server.url) and parse_qs(urlsplit(back).query) == {
        "checkpoint": [LANDER],
        "point": ["2"],
    }

    # A second tab at the view's plain address shows the default checkpoint: the first by name (other
    # browser tests may have copied bundled checkpoints into the shared folder). Each tab switches on
    # its own: the second one to the lander, then the first one away from it.
    plain = _viser_tab(context, href.split("?")[0])
    default = min(p.name for p in trained[0].iterdir() if (p / "checkpoint.json").is_file())
    assert _shown_checkpoint(plain) == default
    _pick_checkpoint(plain, LANDER)
    assert _shown_checkpoint(linked) == LANDER
    _pick_checkpoint(linked, CCDST)
    plain.wait_for_timeout(1000)  # time for a broadcast switch to arrive, were there one
    assert _shown_checkpoint(plain) == LANDER
    assert "lunar-lander" in plain.locator("body").inner_text()  # its info line: the lander's env id

    # The way back: Explore on the lander, running front point 2 (judged against the dot).
    returned = context.new_page()
    returned.goto(back)
    done = result(returned)
    assert returned.locator("#checkpoint-select").input_value() == LANDER
    assert returned.locator("#result").get_attribute("data-compared") == "point"
    assert "point 2" in returned.locator("#result .result-summary").inner_text().lower()
    assert done["length"] > 0
