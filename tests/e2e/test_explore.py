"""The Explore page in a real browser against the real server."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from e2e_helpers import (
    CCDST,
    LANDER,
    Server,
    click_point,
    front_pixels,
    own_dots,
    point_position,
    result,
    save_screenshot,
    splom_position,
    trace,
)

pytestmark = pytest.mark.e2e


def open_explore(page: Any, query: str = f"?checkpoint={CCDST}") -> None:
    page.goto(f"/{query}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")


def server_rollout(server: Server, checkpoint: str, shown: dict[str, Any], horizon: int) -> list[float]:
    """What the one-shot API achieves for the command and seed the page ran."""
    body = {"desired_return": shown["desired_return"], "desired_horizon": horizon, "seed": shown["seed"], "episodes": 1}
    return server.post(f"/api/checkpoints/{checkpoint}/rollouts", body)["episodes"][0]["achieved_return"]


def test_front_shows_every_point_of_the_checkpoint(page: Any, server: Server) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    open_explore(page)
    front = trace(page, "front-plot", "front")
    assert front is not None
    assert len(front["x"]) == len(api["points"])
    assert front["x"] == [p["achieved_return"][0] for p in api["points"]]
    assert front["y"] == [p["achieved_return"][1] for p in api["points"]]
    assert "on the front" in page.locator("#front-count").inner_text()
    # Plain-language names from the checkpoint: the axes and the form use them.
    assert page.locator("label[for=return-0]").inner_text() == api["objective_names"][0]
    assert page.locator("label[for=return-1]").inner_text() == api["objective_names"][1]
    # The known CCDST front is drawn for reference.
    assert trace(page, "front-plot", "known") is not None


def test_clicking_a_point_runs_its_episode_and_matches_the_server(page: Any, server: Server, screenshots: Path) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    open_explore(page)
    index = max(own_dots(api["points"]), key=lambda i: api["points"][i]["desired_horizon"])
    point = api["points"][index]
    click_point(page, point_position(page, "front-plot", index))

    shown = result(page)
    horizon = round(point["desired_horizon"])
    assert shown["desired_return"] == pytest.approx(point["desired_return"], abs=1e-3)  # the form keeps 3-4 decimals
    assert page.locator("#horizon").input_value() == str(horizon)
    assert shown["achieved_return"] == pytest.approx(server_rollout(server, CCDST, shown, horizon), abs=1e-9)
    # The numbers people read are those values, and the front shows where the episode landed.
    achieved_cells = page.locator("#result .achieved-cell").all_inner_texts()
    assert achieved_cells[0].replace("−", "-") == f"{shown['achieved_return'][0]:g}"
    achieved = trace(page, "front-plot", "achieved")
    assert achieved is not None
    assert [achieved["x"][0], achieved["y"][0]] == pytest.approx(shown["achieved_return"])
    # The episode was watched: frames arrived, the command counted down, the charts have every step.
    assert page.locator("#frame").get_attribute("src").startswith("data:image/jpeg;base64,")
    assert page.locator("#returns-plot").get_attribute("data-points") == str(shown["length"])
    assert page.locator("#episode-status").get_attribute("data-state") == "done"
    assert page.locator("#scrub").is_enabled()
    # The query is in the history, and its JSON export holds it.
    assert page.locator("#history-body tr").count() == 1
    with page.expect_download() as download:
        page.click("#export-json")
    exported = json.loads(Path(download.value.path()).read_text())
    assert exported[0]["achieved_return"] == shown["achieved_return"]
    save_screenshot(page, screenshots / "explore.png")


def test_an_invalid_command_shows_inline_errors_and_runs_nothing(page: Any) -> None:
    open_explore(page)
    page.fill("#return-0", "abc")
    page.fill("#horizon", "0")
    page.fill("#seed", "-4")
    page.click("#run-button")
    assert "not a number" in page.locator("#return-0-error").inner_text()
    assert page.locator("#return-0").get_attribute("aria-invalid") == "true"
    assert page.locator("#horizon-error").inner_text().startswith("At least 1 step")
    assert "whole number" in page.locator("#seed-error").inner_text()
    assert page.locator("#form-error").inner_text() != ""
    assert page.locator("#episode-status").get_attribute("data-state") == "idle"
    # Fixing a field clears its error as the user types.
    page.fill("#horizon", "3")
    assert page.locator("#horizon-error").inner_text() == ""
    page.fill("#horizon", "99999")
    assert "At most" in page.locator("#horizon-error").inner_text()


def test_a_shared_link_reproduces_its_query(page: Any, server: Server) -> None:
    desired, horizon, seed = [-3.0, 4.8], 3, 7
    open_explore(page, f"?checkpoint={CCDST}&return={desired[0]},{desired[1]}&horizon={horizon}&seed={seed}&speed=max")
    shown = result(page)
    assert shown["desired_return"] == desired
    assert shown["seed"] == seed
    assert page.locator("#return-1").input_value() == "4.8"
    assert page.locator("#seed").input_value() == str(seed)
    assert shown["achieved_return"] == pytest.approx(server_rollout(server, CCDST, shown, horizon), abs=1e-9)
    # The page's own link for the query is the same query.
    params = parse_qs(urlsplit(page.url).query)
    assert params["checkpoint"] == [CCDST]
    assert [float(v) for v in params["return"][0].split(",")] == desired
    assert params["horizon"] == [str(horizon)] and params["seed"] == [str(seed)]


def test_clicking_empty_space_asks_for_that_return_and_zoom_survives(page: Any) -> None:
    open_explore(page)
    page.select_option("#speed", "max")
    # Zoom in first, as a person would; the redraws of the episode must keep that zoom.
    ranges = page.evaluate(
        """async () => {
             const gd = document.getElementById('front-plot');
             const [x0, x1] = gd._fullLayout.xaxis.range, [y0, y1] = gd._fullLayout.yaxis.range;
             await Plotly.relayout(gd, {'xaxis.range': [x0, (x0 + x1) / 2], 'yaxis.range': [y0, (y0 + y1) / 2]});
             return [gd._fullLayout.xaxis.range, gd._fullLayout.yaxis.range];
           }"""
    )
    box = page.locator("#front-plot .nsewdrag").first.bounding_box()
    # Bottom left of the plot: far from every front point.
    page.mouse.click(box["x"] + box["width"] * 0.1, box["y"] + box["height"] * 0.9)
    shown = result(page)
    asked = shown["desired_return"]
    (x_low, x_high), (y_low, y_high) = ranges
    assert x_low <= asked[0] <= x_low + 0.2 * (x_high - x_low)
    assert y_low <= asked[1] <= y_low + 0.2 * (y_high - y_low)
    assert trace(page, "front-plot", "achieved") is not None  # the plot was redrawn with the result...
    after = page.evaluate(
        "() => { const l = document.getElementById('front-plot')._fullLayout; return [l.xaxis.range, l.yaxis.range]; }"
    )
    assert after[0] == pytest.approx(ranges[0]) and after[1] == pytest.approx(ranges[1])  # ...and kept the zoom


def test_four_objectives_get_parallel_coordinates_and_a_scatter_matrix(
    page: Any, server: Server, screenshots: Path
) -> None:
    api = server.get(f"/api/checkpoints/{LANDER}/front")
    assert len(api["objective_names"]) == 4
    open_explore(page, f"?checkpoint={LANDER}")
    page.select_option("#speed", "max")
    parallel = trace(page, "front-parallel", "front")
    assert parallel is not None
    assert [d["label"] for d in parallel["dimensions"]] == api["objective_names"]
    assert all(len(d["values"]) == len(api["points"]) for d in parallel["dimensions"])
    matrix = trace(page, "front-splom", "front")
    assert matrix is not None
    assert len(matrix["dimensions"][0]["values"]) == len(api["points"])
    # Both are WebGL: the points and lines are really drawn (software WebGL in headless Chromium).
    assert front_pixels(page.locator("#front-parallel").screenshot()) > 200
    assert front_pixels(page.locator("#front-splom").screenshot()) > 50

    # Clicking a dot of the scatter matrix runs that point's command.
    click_point(page, splom_position(page, "front-splom", 0, 0, 1))
    shown = result(page)
    point = api["points"][0]
    horizon = round(point["desired_horizon"])
    assert shown["desired_return"] == pytest.approx(point["desired_return"], abs=0.01)
    assert shown["achieved_return"] == pytest.approx(server_rollout(server, LANDER, shown, horizon), abs=1e-6)
    assert len(page.locator("#scoreboard tbody tr").all()) == 5  # four objectives and the steps
    save_screenshot(page, screenshots / "explore-lander.png")


def test_three_objectives_draw_a_3d_scatter_and_projections(page: Any) -> None:
    """The browser tests' tiny checkpoints have no three-objective env (the bundled hopper needs MuJoCo and
    minutes of training), so the page's own plot functions draw a synthetic front."""
    open_explore(page)
    drawn = page.evaluate(
        """async () => {
             const plots = await import('/plots.js');
             const points = [];
             for (let i = 0; i < 12; i++) {
               const a = (i / 11) * Math.PI / 2;
               points.push({ desired_return: [Math.cos(a), Math.sin(a), 0.5], desired_horizon: 10,
                             achieved_return: [Math.cos(a), Math.sin(a), 0.3 + 0.02 * i], length: 10 });
             }
             const front = { id: 'synthetic', names: ['speed', 'comfort', 'cost'], points, known: null };
             const query = { desired_return: [0.5, 0.5, 0.5], desired_horizon: 10, achieved_return: [0.6, 0.6, 0.4] };
             for (const id of ['t3d', 'tproj']) {
               const node = document.createElement('div');
               node.id = id;
               node.style.cssText = 'width: 700px; height: 420px';
               document.body.prepend(node);
             }
             await plots.draw(document.getElementById('t3d'), plots.front3D(front, { query }));
             await plots.draw(document.getElementById('tproj'), plots.projections(front, { query }));
             const gd = document.getElementById('t3d');
             const flat = document.getElementById('tproj')._fullData;
             return { type: gd._fullData[0].type, count: gd._fullData[0].x.length,
                      projections: flat.filter((t) => t.meta === 'front').length };
           }"""
    )
    assert drawn == {"type": "scatter3d", "count": 12, "projections": 3}
    page.wait_for_timeout(300)
    assert front_pixels(page.locator("#t3d").screenshot()) > 30
