"""One 3-D view per browser client: each connection gets its own `FrontViewer` and scene.

Viser broadcasts whatever is drawn through `server.scene` and `server.gui` to every connected
browser, so one tab's checkpoint switch would switch every other tab. Everything here is drawn
through the connecting client's own handles instead, kept by client id and dropped (its rollouts
stopped) when that client disconnects.

A client may ask for a checkpoint and a front point in its websocket address, which is how the
dashboard's link opens the view on what Explore shows: viser's client connects to the address in
its page's `websocket` parameter, so a link to

    http://127.0.0.1:8080/?websocket=ws://127.0.0.1:8080/open/lunar-lander/3

opens on checkpoint `lunar-lander` with front point 3 (numbered from 1, as Explore numbers them)
rolled out. A plain `http://127.0.0.1:8080/` opens on the default checkpoint.
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote, unquote

from server.viser_view.scene import ViserFrontView
from server.viser_view.viewer import FrontViewer, ViewerError

if TYPE_CHECKING:
    import viser

logger = logging.getLogger(__name__)

_OPEN_PATH = re.compile(r"^/open/(?P<checkpoint>[^/?#]+)(?:/(?P<point>\d+))?/?(?:[?#].*)?$")


@dataclass(frozen=True)
class OpenRequest:
    """What a client asked to open on: a checkpoint id and a 1-based front point number."""

    checkpoint: str | None = None
    point: int | None = None


def open_path(checkpoint: str, point: int | None = None) -> str:
    """The websocket path that asks for `checkpoint` (and front point `point`, from 1)."""
    path = f"/open/{quote(checkpoint, safe='')}"
    return path if point is None else f"{path}/{int(point)}"


def parse_open_path(path: str) -> OpenRequest:
    """The inverse of `open_path`; anything else (viser's own `/`) asks for nothing in particular."""
    match = _OPEN_PATH.match(path or "")
    if match is None:
        return OpenRequest()
    point = match.group("point")
    return OpenRequest(unquote(match.group("checkpoint")), int(point) if point else None)


def requested_path(server: viser.ViserServer, client: viser.ClientHandle) -> str:
    """The path of the client's websocket request ("" if it cannot be read).

    viser does not expose the request of a connection; its websocket server keeps the
    `websockets` connection per client id, whose `request.path` this reads. Should a viser
    release move it, links still open the view, on the default checkpoint.
    """
    try:
        connection = server._websock_server._live_connections[client.client_id]
        return str(connection.request.path)  # type: ignore[union-attr]  # None: caught below
    except (AttributeError, KeyError, TypeError):
        return ""


class ClientViews:
    """The views of the connected clients, by client id (built on connect, closed on disconnect)."""

    def __init__(
        self,
        server: viser.ViserServer,
        checkpoints_dir: str | Path,
        default_checkpoint: str,
        dashboard_url: str | None = None,
    ) -> None:
        self.server = server
        self.checkpoints_dir = Path(checkpoints_dir)
        self.default_checkpoint = default_checkpoint
        self.dashboard_url = dashboard_url
        self._lock = threading.Lock()
        self._views: dict[int, ViserFrontView] = {}
        self._gone: set[int] = set()  # disconnected before their view was built
        self._closed = False
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self.disconnect)

    @property
    def views(self) -> dict[int, ViserFrontView]:
        """A copy of the client id -> view mapping."""
        with self._lock:
            return dict(self._views)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.connect(client)

    def connect(self, client: viser.ClientHandle) -> ViserFrontView | None:
        """Build the client's view on the checkpoint (and point) it asked for, else the default."""
        from agent.checkpoint import CheckpointError

        request = parse_open_path(requested_path(self.server, client))
        problem = None
        try:
            viewer = FrontViewer(self.checkpoints_dir, request.checkpoint or self.default_checkpoint)
        except (ViewerError, CheckpointError) as exc:
            problem = f"Cannot open {request.checkpoint}: {exc}"
            logger.warning("3-D view client %d: %s", client.client_id, problem)
            viewer = FrontViewer(self.checkpoints_dir, self.default_checkpoint)
        view = ViserFrontView(client, viewer, dashboard_url=self.dashboard_url)
        with self._lock:
            if self._closed or client.client_id in self._gone:
                self._gone.discard(client.client_id)
                view.close(wait=False)
                return None
            self._views[client.client_id] = view
        if problem is not None:
            view.gui_status.content = problem
        elif request.point is not None:
            self._open_point(view, request.point)
        return view

    @staticmethod
    def _open_point(view: ViserFrontView, number: int) -> None:
        points = len(view.viewer.checkpoint.front.points)
        if 1 <= number <= points:
            view.on_point_click(number - 1)
        else:
            view.gui_status.content = f"There is no front point {number}: this front has points 1 to {points}."

    def disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self._views.pop(client.client_id, None)
            if view is None:
                self._gone.add(client.client_id)
        if view is not None:
            view.close(wait=False)

    def close(self) -> None:
        """Stop every client's rollouts and wait for their workers (the server is stopping)."""
        with self._lock:
            self._closed = True
            views, self._views = list(self._views.values()), {}
        for view in views:
            view.close(wait=True)
