"""`pcn viser`: the learned front and its rollouts in 3-D, with viser, in the browser.

The front's points sit in a unit cube spanned by three chosen objectives (the horizon stands in
for a missing third); clicking one, or typing a command into the GUI, rolls the policy out through
`agent.rollout.rollout` and draws the accrued-return path from the origin to the achieved return,
with the desired return marked. Beside the cube, environments with a spatial meaning (CCDST, the
lunar lander, the mountain car) show where the agent went.

`start_viewer` is the entry point for code (the explorer server can start the view beside
itself); `register` adds the `pcn viser` subcommand. This module imports only the standard
library at the top, so `pcn --help` does not pay for viser or torch.

Offline: viser serves its client from the installed package (``viser/client/build/index.html``,
one self-contained file with the scripts, styles and the default environment map inlined). The
system font stack is used, nothing is fetched; the share button, the only feature that would
reach the internet, is hidden.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import viser

    from server.viser_view.sessions import ClientViews

logger = logging.getLogger(__name__)

DEFAULT_PORT = 8080
#: Where the camera starts: in front, to the right and above, so that the plane a time objective
#: makes with the horizon (CCDST, mountain car: time = -steps) is seen from the side, not edge-on;
#: aimed right of the scene's middle, because the GUI panel covers the right of the canvas.
CAMERA_POSITION = (5.0, -2.6, 3.6)
CAMERA_LOOK_AT = (1.1, 1.4, 0.45)
#: Narrower than viser's default, so the nearby corner of the cube is not blown up by perspective.
CAMERA_FOV = 0.55


@dataclass
class ViewerHandle:
    """A running 3-D view: its address and a `stop()` that frees the port and every thread."""

    server: viser.ViserServer
    clients: ClientViews
    """Each connected browser's own view, by client id."""
    host: str
    port: int
    _stopped: bool = field(default=False, repr=False)

    @property
    def url(self) -> str:
        """The address to open (or link to); a wildcard bind is reached through the loopback."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Stop rollouts, then the viser server; safe to call twice."""
        if self._stopped:
            return
        self._stopped = True
        self.clients.close()
        self.server.stop()
        logger.info("3-D view on port %d stopped", self.port)

    def __enter__(self) -> ViewerHandle:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def start_viewer(
    checkpoints_dir: str | Path,
    checkpoint_id: str | None = None,
    host: str = "127.0.0.1",
    port: int = 0,
    dashboard_url: str | None = None,
) -> ViewerHandle:
    """Start the 3-D view of the checkpoints in `checkpoints_dir` on its own viser server.

    Each browser tab gets its own view (see `server.viser_view.sessions`), on the checkpoint its
    link asks for, else `checkpoint_id` (a folder name), else the first checkpoint that loads; its
    GUI picks any other. `port=0` takes a free port (see the handle's `port` and `url`). Returns at once; the
    server runs on viser's threads until `stop()`. Raises ViewerError for a folder without
    checkpoints or an unknown id, and CheckpointError for a checkpoint that does not load. With
    `dashboard_url` (the server that started it), the view links back to the dashboard.
    """
    import viser

    from server.viser_view.sessions import ClientViews
    from server.viser_view.viewer import FrontViewer

    viewer = FrontViewer(checkpoints_dir, checkpoint_id)  # before the server: a failure leaves nothing running
    if not _is_loopback(host):
        logger.warning("viser has no authentication: anyone who reaches %s:%s can run rollouts", host, port)
    server = viser.ViserServer(host=host, port=port, label="pcn-explorer", verbose=False)
    try:
        bound = server.get_port()
        if port and bound != port:
            logger.warning("port %d is taken; the 3-D view is on port %d instead", port, bound)
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        server.initial_camera.fov = CAMERA_FOV
        clients = ClientViews(server, checkpoints_dir, viewer.checkpoint_id, dashboard_url=dashboard_url)
    except BaseException:
        server.stop()
        raise
    handle = ViewerHandle(server=server, clients=clients, host=host, port=bound)
    logger.info("3-D view of %s at %s", viewer.checkpoints_dir, handle.url)
    return handle


# ---------------------------------------------------------------------- CLI
def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `pcn viser` (called by agent.cli through the pcn.commands entry point)."""
    parser = subparsers.add_parser(
        "viser",
        help="explore a checkpoint's front in 3-D (viser) in the browser",
        description="Serve a 3-D view of the learned Pareto front: pick three objectives as axes "
        "(the horizon for a 2-objective front), click a point or enter a command to roll the "
        "policy out, and compare the accrued-return path with the desired return. Open the "
        "printed address in a browser; Ctrl-C stops the server.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--checkpoint", metavar="ID", help="checkpoint (folder name) to show first; default: the first one, by name"
    )
    parser.add_argument(
        "--checkpoints", type=Path, default=Path("checkpoints"), metavar="DIR", help="folder of checkpoint folders"
    )
    parser.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (viser has no authentication: keep it on loopback)"
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="port to bind (0: any free port)")
    parser.set_defaults(handler=run_viser)


def run_viser(args: argparse.Namespace) -> int:
    """`pcn viser`: start the view and serve until Ctrl-C or SIGTERM."""
    from agent.cli import CLIError
    from server.viser_view.viewer import ViewerError

    if not 0 <= args.port <= 65535:
        raise CLIError(f"--port must be between 0 and 65535, got {args.port}")
    try:
        handle = start_viewer(args.checkpoints, args.checkpoint, host=args.host, port=args.port)
    except ViewerError as exc:
        raise CLIError(str(exc)) from None
    stop_requested = threading.Event()

    def request_stop(signum: int, frame: Any) -> None:
        stop_requested.set()

    previous = signal.signal(signal.SIGTERM, request_stop)
    logger.info("open %s in a browser; Ctrl-C stops", handle.url)
    try:
        while not stop_requested.wait(0.5):
            pass
    except KeyboardInterrupt:
        logger.info("interrupted")
    finally:
        signal.signal(signal.SIGTERM, previous)
        handle.stop()
    return 0
