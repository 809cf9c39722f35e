"""Helpers the browser tests share: where Plotly drew a point, what a plot holds, pixels of a plot."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from PIL import Image

CCDST = "ccdst-tiny"
LANDER = "lander-tiny"


@dataclass
class Server:
    url: str
    checkpoints_dir: Path
    store_path: Path

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=30) as response:
            return json.load(response)

    def post(self, path: str, body: dict[str, Any]) -> Any:
        request = urllib.request.Request(
            self.url + path, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}, method="POST"
        )
        with urllib.request.urlopen(request, timeout=60) as response:
            return json.load(response)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextlib.contextmanager
def serve(settings: Any, name: str = "e2e-server") -> Iterator[Server]:
    """The real app (`create_app(settings)`) served by uvicorn in a background thread on
    `settings.port`, once its health endpoint answers; stopped on exit."""
    import uvicorn

    from server.app import create_app

    config = uvicorn.Config(
        create_app(settings), host="127.0.0.1", port=settings.port, log_level="warning", lifespan="on"
    )
    uvicorn_server = uvicorn.Server(config)
    thread = threading.Thread(target=uvicorn_server.run, name=name, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{settings.port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            with urllib.request.urlopen(url + "/api/health", timeout=2):
                break
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("the server did not start") from None
            time.sleep(0.1)
    try:
        yield Server(url, settings.checkpoints_dir, settings.store_path)
    finally:
        uvicorn_server.should_exit = True
        thread.join(timeout=15)


# Page coordinates of point `index` of the trace whose meta is `meta`, in a cartesian plot (x/y
# axes named by the trace) or a scatter matrix panel (axes given).
_POINT_POSITION = """
([plotId, meta, index, xAxis, yAxis, dimX, dimY]) => {
  const gd = document.getElementById(plotId);
  const trace = gd._fullData.find((t) => t.meta === meta);
  const layout = gd._fullLayout;
  const xa = layout[xAxis], ya = layout[yAxis];
  const x = trace.type === "splom" ? trace.dimensions[dimX].values[index] : trace.x[index];
  const y = trace.type === "splom" ? trace.dimensions[dimY].values[index] : trace.y[index];
  const box = gd.getBoundingClientRect();
  return { x: box.left + xa._offset + xa.l2p(x), y: box.top + ya._offset + ya.l2p(y) };
}
"""


def own_dots(points: list[dict[str, Any]]) -> list[int]:
    """The indices of the front points no other point shares its outcome with: a click on a shared
    dot runs whichever of them Plotly draws on top (two commands of a tiny run can reach one treasure)."""
    outcomes = [tuple(p["achieved_return"]) for p in points]
    return [i for i, outcome in enumerate(outcomes) if outcomes.count(outcome) == 1]


def point_position(page: Any, plot_id: str, index: int, meta: str = "front") -> tuple[float, float]:
    """Where point `index` of a 2-D front plot is on the page."""
    position = page.evaluate(_POINT_POSITION, [plot_id, meta, index, "xaxis", "yaxis", 0, 1])
    return position["x"], position["y"]


def splom_position(page: Any, plot_id: str, index: int, dim_x: int, dim_y: int) -> tuple[float, float]:
    """Where point `index` is in the scatter-matrix panel of objectives dim_x (across) and dim_y (up)."""
    x_axis = "xaxis" if dim_x == 0 else f"xaxis{dim_x + 1}"
    y_axis = "yaxis" if dim_y == 0 else f"yaxis{dim_y + 1}"
    position = page.evaluate(_POINT_POSITION, [plot_id, "front", index, x_axis, y_axis, dim_x, dim_y])
    return position["x"], position["y"]


def trace(page: Any, plot_id: str, meta: str) -> dict[str, Any] | None:
    """The plotted data of the trace whose meta is `meta` (None when there is none)."""
    return page.evaluate(
        """([plotId, meta]) => {
             const gd = document.getElementById(plotId);
             const t = gd && gd.data && gd.data.find((d) => d.meta === meta);
             return t ? JSON.parse(JSON.stringify(t)) : null;
           }""",
        [plot_id, meta],
    )


def click_point(page: Any, position: tuple[float, float]) -> None:
    """Hover first (Plotly picks the point it will click from the hover), then click."""
    page.mouse.move(*position)
    page.wait_for_timeout(150)
    page.mouse.click(*position)


def result(page: Any) -> dict[str, Any]:
    """The finished episode as the page shows it (the full-precision values it renders)."""
    node = page.locator("#result")
    node.wait_for(state="visible", timeout=60_000)
    seed = node.get_attribute("data-seed")
    return {
        "achieved_return": json.loads(node.get_attribute("data-achieved")),
        "desired_return": json.loads(node.get_attribute("data-desired")),
        "length": int(node.get_attribute("data-length")),
        "seed": int(seed) if seed else None,
    }


def save_screenshot(page: Any, path: Path) -> None:
    """The whole page as a person sees it: from the top, no hover label, no focus ring."""
    page.mouse.move(2, 2)
    page.evaluate("() => { document.activeElement?.blur(); window.scrollTo(0, 0); }")
    page.wait_for_timeout(250)
    page.screenshot(path=path, full_page=True)


def front_pixels(png: bytes) -> int:
    """How many pixels of a screenshot are drawn in the front's indigo (COLORS.front in plots.js), at any
    opacity over white: clearly more blue than red and green, which no grey axis or label is."""
    image = Image.open(io.BytesIO(png)).convert("RGB")
    return sum(1 for r, g, b in image.getdata() if b - r > 25 and b - g > 25 and r < 230)


def copy_checkpoint(server: Server, source: str, name: str) -> None:
    """A second copy of a checkpoint under another id (the registry picks it up without a restart).
    It lives here, not in conftest.py: `from conftest import` finds tests/server's conftest when the
    whole suite is collected."""
    target = server.checkpoints_dir / name
    if not target.exists():
        shutil.copytree(server.checkpoints_dir / source, target)
