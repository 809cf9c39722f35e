"""The 3-D viser view: it serves its bundled client, draws the front, and rolls out what is clicked.

Checkpoints come from real `pcn train` runs (CCDST and the 4-objective lunar lander, trained side
by side once per module). Rollouts are compared with `agent.cli.evaluate_checkpoint`, which is what
`pcn eval --json` prints, so a path that ended anywhere else would fail here.
"""

from __future__ import annotations

import re
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from concurrent.futures import Future
from contextlib import suppress
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.cli import build_parser, evaluate_checkpoint, main
from server.viser_view import ViewerHandle, run_viser, start_viewer
from server.viser_view.env_panels import lunar_lander_panel
from server.viser_view.scene import ViserFrontView
from server.viser_view.space import HORIZON, NO_COLOUR, AxisChoice, ObjectiveSpace, project, viridis
from server.viser_view.viewer import FrontViewer, RolloutTrace, ViewerError

pytestmark = [
    # Box2D's SWIG types and the lunar lander's float64 bounds warn on import and make; not ours.
    pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning"),
    pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32:UserWarning"),
]

CCDST = "ccdst-tiny"
LANDER = "lander-tiny"
TIMEOUT = 60


@pytest.fixture(scope="module")
def checkpoints_dir(tiny_trainings: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two tiny checkpoints, plus a staging dot-folder and a broken folder that must be skipped."""
    folder = tiny_trainings.copy_to(tmp_path_factory.mktemp("viser")).checkpoints_dir
    shutil.copytree(folder / CCDST, folder / ".ccdst-tiny.staging")
    (folder / "broken").mkdir()
    (folder / "broken" / "checkpoint.json").write_text("{not json")
    return folder


@pytest.fixture(scope="module")
def handle(checkpoints_dir: Path) -> Iterator[ViewerHandle]:
    viewer = start_viewer(checkpoints_dir, port=0)
    yield viewer
    viewer.stop()


class ViserClient:
    """A browser tab's connection as viser sees it: its websocket (the version viser checks in the
    subprotocol), every message it is sent read and dropped, and the view the server built for it."""

    def __init__(self, handle: ViewerHandle, path: str = "/") -> None:
        import viser
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        before = set(handle.clients.views)
        version = Subprotocol(f"viser-v{viser.__version__}")
        self.socket = connect(f"ws://127.0.0.1:{handle.port}{path}", subprotocols=[version], max_size=None)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.socket.send(self._camera_message())  # viser counts a client as connected from its first camera
        deadline = time.monotonic() + TIMEOUT
        while not (new := set(handle.clients.views) - before):
            assert time.monotonic() < deadline, "the server built no view for the client"
            time.sleep(0.02)
        (self.client_id,) = new
        self.view = handle.clients.views[self.client_id]

    @staticmethod
    def _camera_message() -> bytes:
        import msgspec.msgpack
        from viser._messages import ViewerCameraMessage

        camera = ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(5.0, -2.6, 3.6),
            fov=0.55,
            near=0.01,
            far=1000.0,
            image_height=720,
            image_width=1280,
            look_at=(1.1, 1.4, 0.45),
            up_direction=(0.0, 0.0, 1.0),
        )
        return msgspec.msgpack.encode(camera.as_serializable_dict())

    def _read(self) -> None:
        with suppress(Exception):  # the socket closed
            while True:
                self.socket.recv()

    def close(self) -> None:
        self.socket.close()
        self._reader.join(timeout=10)

    def __enter__(self) -> ViserClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


@pytest.fixture(scope="module")
def tab(handle: ViewerHandle) -> Iterator[ViserClient]:
    with ViserClient(handle) as client:
        yield client


@pytest.fixture
def view(tab: ViserClient) -> ViserFrontView:
    """The module's tab's view, back on the CCDST checkpoint in its default axes, without rollouts."""
    view = tab.view
    view.select_checkpoint(CCDST)
    view.set_axes(AxisChoice.default(view.viewer.names))
    view.clear()
    view.gui_seed.value = 0
    return view


def _finished(future: Future[RolloutTrace | None]) -> RolloutTrace:
    trace = future.result(timeout=TIMEOUT)
    assert trace is not None and trace.finished
    return trace


def _get(url: str) -> tuple[str, str]:
    with urllib.request.urlopen(url, timeout=10) as response:
        return response.headers.get("Content-Type", ""), response.read().decode("utf-8")


def _live_nodes(view: ViserFrontView, prefix: str) -> set[str]:
    # viser offers no public listing of scene nodes; its name -> handle map is the ground truth.
    names = view.client.scene._handle_from_node_name
    return {name for name, node in names.items() if name.startswith(prefix) and not node._impl.removed}


# ---------------------------------------------------------------------- serving
def test_serves_its_bundled_client_on_a_free_port(handle: ViewerHandle) -> None:
    assert handle.port > 0 and handle.url == f"http://127.0.0.1:{handle.port}"
    content_type, page = _get(handle.url + "/")
    assert content_type.startswith("text/html")
    assert '<div id="root">' in page
    # Everything is inlined: no script, stylesheet or font is fetched from anywhere.
    assert re.findall(r'(?:src|href)="(https?://[^"]+)"', page) == []


def test_first_checkpoint_is_shown_and_broken_ones_are_skipped(tab: ViserClient) -> None:
    assert tab.view.viewer.checkpoint_ids == [CCDST, LANDER]
    assert tab.view.gui_checkpoint.options == (CCDST, LANDER)


def test_unknown_checkpoint_and_empty_folder_are_user_errors(checkpoints_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ViewerError, match="no checkpoint 'nope'"):
        FrontViewer(checkpoints_dir, "nope")
    with pytest.raises(ViewerError, match="no checkpoints"):
        FrontViewer(tmp_path)
    # Through the CLI: a one-line error and exit status 2, no server left running.
    assert main(["viser", "--checkpoints", str(checkpoints_dir), "--checkpoint", "nope", "--port", "0"]) == 2


def test_checkpoints_trained_later_appear_in_the_picker(checkpoints_dir: Path, tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    shutil.copytree(checkpoints_dir / CCDST, folder / CCDST)
    with start_viewer(folder, port=0) as viewer, ViserClient(viewer) as first:
        assert first.view.gui_checkpoint.options == (CCDST,)
        shutil.copytree(checkpoints_dir / LANDER, folder / "a-newer-one")
        with ViserClient(viewer) as later:  # a tab opened (or reloaded) later
            assert later.view.gui_checkpoint.options == ("a-newer-one", CCDST)
            assert later.view.gui_checkpoint.value == CCDST  # the default checkpoint stays


def test_pcn_viser_is_registered() -> None:
    args = build_parser().parse_args(["viser", "--checkpoint", CCDST, "--port", "0"])
    assert args.handler is run_viser
    assert (args.checkpoint, args.checkpoints, args.host, args.port) == (CCDST, Path("checkpoints"), "127.0.0.1", 0)


# ---------------------------------------------------------------------- the front
def test_one_clickable_point_per_front_point(view: ViserFrontView) -> None:
    front = view.viewer.checkpoint.front.points
    assert len(view.point_handles) == len(front) > 0
    assert _live_nodes(view, "/objective_space/front/") == {
        f"/objective_space/front/point_{i}" for i in range(len(front))
    }
    positions = np.array([h.position for h in view.point_handles])
    achieved = np.array([[*p.achieved_return, p.length] for p in front])
    np.testing.assert_allclose(positions, view.viewer.space.normalise(achieved), atol=1e-9)
    assert np.all((positions >= -1e-9) & (positions <= 1 + 1e-9))  # the front fills the unit cube


def test_two_objective_front_uses_the_horizon_as_third_axis(view: ViserFrontView) -> None:
    assert view.viewer.axes == AxisChoice("time", "treasure", HORIZON, NO_COLOUR)
    assert [d.value for d in view.gui_axes] == ["time", "treasure", HORIZON]


def test_clicking_a_point_ends_where_pcn_eval_says(view: ViserFrontView, checkpoints_dir: Path) -> None:
    seed = 3
    view.gui_seed.value = seed
    expected = evaluate_checkpoint(checkpoints_dir / CCDST, episodes=1, seed=seed)["points"]
    for index in (0, len(expected) - 1):
        trace = _finished(view.on_point_click(index))
        np.testing.assert_allclose(trace.achieved_return, expected[index]["achieved_return"], atol=1e-6)
        point = view.viewer.checkpoint.front.points[index]
        assert trace.command.desired_return == tuple(point.desired_return)
        # The drawn polyline runs from the origin to the achieved return, in the current axes.
        path = view.rollout_nodes[trace.number]["path"]
        achieved_at = project(
            view.viewer.space, view.viewer.axes, np.array([*expected[index]["achieved_return"], trace.length])
        )
        np.testing.assert_allclose(path.points[0][0], view.viewer.origin_position(), atol=1e-6)
        np.testing.assert_allclose(path.points[-1][1], achieved_at[0], atol=1e-6)
        desired = view.rollout_nodes[trace.number]["desired"]
        np.testing.assert_allclose(desired.position, view.viewer.desired_position(trace), atol=1e-9)
        # The clicked command is now in the inputs, ready to be edited and run again.
        assert [h.value for h in view.gui_returns] == [round(v, 3) for v in point.desired_return]
    assert len(view.viewer.traces) == 2 and len(_live_nodes(view, "/objective_space/rollouts/r1/")) >= 4


def test_run_button_rolls_out_the_typed_command(view: ViserFrontView) -> None:
    from agent.evaluation import run_episode

    view.gui_returns[0].value, view.gui_returns[1].value = -3.0, 4.5
    view.gui_horizon.value, view.gui_seed.value = 3, 7
    trace = _finished(view.run_command())
    checkpoint = view.viewer.checkpoint
    env = checkpoint.make_env()
    expected, length = run_episode(checkpoint.policy, env, np.array([-3.0, 4.5]), 3.0, seed=7)
    env.close()
    np.testing.assert_allclose(trace.achieved_return, expected, atol=1e-6)
    assert (trace.length, trace.command.seed, trace.command.desired_horizon) == (length, 7, 3.0)


def test_ccdst_panel_draws_the_seabed_and_where_the_submarine_stopped(view: ViserFrontView) -> None:
    from agent.envs.ccdst import treasure_value

    assert {"/environment/seabed", "/environment/surface"} <= _live_nodes(view, "/environment/")
    trace = _finished(view.on_point_click(0))
    assert trace.observations.shape == (trace.length + 1, 2)  # the reset position and one per step
    np.testing.assert_allclose(trace.observations[0], [0.0, 0.0])
    if trace.achieved_return[1] > 0:  # it found treasure: its last position is where it lies
        distance = float(np.hypot(*trace.observations[-1]))
        assert treasure_value(distance) == pytest.approx(trace.achieved_return[1], abs=1e-4)
    assert f"/environment/rollouts/r{trace.number}/path" in _live_nodes(view, "/environment/")


def test_switching_axes_redraws_points_and_paths(view: ViserFrontView) -> None:
    trace = _finished(view.on_point_click(0))
    before = np.array([h.position for h in view.point_handles])
    view.gui_axes[0].value = "treasure"  # what a person does in the dropdown
    view.gui_axes[1].value = "time"
    view.gui_colour.value = "treasure"
    assert view.viewer.axes == AxisChoice("treasure", "time", HORIZON, "treasure")
    after = np.array([h.position for h in view.point_handles])
    np.testing.assert_allclose(after, before[:, [1, 0, 2]], atol=1e-9)
    colours = viridis(view.viewer.space.normalise(view.viewer.front_values())[:, 1])
    assert [tuple(h.color) for h in view.point_handles] == [tuple(int(c) for c in row) for row in colours]
    path = view.rollout_nodes[trace.number]["path"]
    np.testing.assert_allclose(path.points[-1][1], view.viewer.path_positions(trace)[-1], atol=1e-6)
    with pytest.raises(ValueError, match="unknown dimension"):
        view.set_axes(AxisChoice("time", "fuel", HORIZON))


def test_several_rollouts_stay_until_clear(view: ViserFrontView) -> None:
    traces = [_finished(view.on_point_click(i)) for i in (0, 1)]
    assert len({t.colour for t in traces}) == 2
    assert set(view.rollout_nodes) == {0, 1}
    assert "#2" in view.gui_legend.content
    view.clear()
    assert view.rollout_nodes == {} and view.viewer.traces == []
    assert _live_nodes(view, "/objective_space/rollouts/") == set()
    assert _live_nodes(view, "/environment/rollouts/") == set()
    assert "#1" not in view.gui_legend.content
    assert len(view.point_handles) == len(view.viewer.checkpoint.front.points)  # the front stays


def test_checkpoint_picker_shows_the_four_objective_lander(view: ViserFrontView) -> None:
    _finished(view.on_point_click(0))
    view.gui_checkpoint.value = LANDER
    viewer = view.viewer
    assert viewer.checkpoint_id == LANDER and viewer.traces == [] and view.rollout_nodes == {}
    names = list(viewer.checkpoint.meta.spaces.objective_names)
    assert viewer.axes.axes == (names[0], names[1], names[2])
    # The colour is a dimension that varies over the front (the fourth objective when it does).
    values = viewer.front_values()
    varying = [name for k, name in enumerate(viewer.names) if np.ptp(values[:, k]) > 1e-9]
    if names[3] in varying:
        assert viewer.axes.colour == names[3]
    else:  # another dimension off the axes that varies, or none when only the axes' do
        off_axes = [name for name in varying if name not in names[:3]]
        assert viewer.axes.colour == (off_axes[0] if off_axes else NO_COLOUR)
    assert len(view.gui_returns) == 4
    assert len(view.point_handles) == len(viewer.checkpoint.front.points)
    assert "/environment/pad" in _live_nodes(view, "/environment/")
    trace = _finished(view.on_point_click(0))
    panel_path = view.viewer.panel_path(trace)
    assert panel_path is not None and panel_path.shape == (trace.length + 1, 3)


def test_lunar_lander_panel_maps_position_over_time() -> None:
    panel = lunar_lander_panel(time_steps=100.0)
    observations = np.zeros((3, 8))
    observations[:, 0] = [-1.0, 0.0, 1.0]  # screen edges and the pad's centre
    observations[:, 1] = [1.5, 0.75, 0.0]  # start height, half-way, pad height
    expected = np.array([[0.0, 0.0, 1.0], [0.5, 0.01, 0.5], [1.0, 0.02, 0.0]])  # (x, time, height)
    np.testing.assert_allclose(panel.trajectory(observations), expected)


def test_objective_space_includes_the_origin_and_survives_constant_objectives() -> None:
    space = ObjectiveSpace.from_values(["a", "b", HORIZON], np.array([[-10.0, 5.0, 4.0], [-2.0, 5.0, 8.0]]))
    np.testing.assert_allclose(space.low, [-10.0, 0.0, 0.0])
    np.testing.assert_allclose(space.high, [0.0, 5.0, 8.0])
    flat = ObjectiveSpace.from_values(["a", HORIZON], np.array([[0.0, 3.0], [0.0, 6.0]]))
    assert np.all(np.isfinite(flat.normalise(np.array([[0.0, 3.0]]))))


# ---------------------------------------------------------------------- shutdown
def test_stop_frees_the_port_and_every_thread(checkpoints_dir: Path) -> None:
    before = set(threading.enumerate())
    viewer = start_viewer(checkpoints_dir, CCDST, port=0)
    port = viewer.port
    _get(viewer.url)
    with ViserClient(viewer) as tab:
        _finished(tab.view.on_point_click(0))
        viewer.stop()
    viewer.stop()  # a second stop is harmless
    deadline = time.monotonic() + 10
    while {t for t in threading.enumerate() if t.is_alive()} - before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert {t.name for t in set(threading.enumerate()) - before if t.is_alive()} == set()
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", port))  # raises if anything still listens there


def test_the_server_starts_the_view_beside_itself_and_links_it(checkpoints_dir: Path, tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    settings = Settings(
        checkpoints_dir=checkpoints_dir,
        store_path=tmp_path / "store.sqlite",
        frontend_dir=tmp_path / "none",
        allowed_hosts=["testserver"],
        viser_port=0,
    )
    with TestClient(create_app(settings)) as client:
        url = client.get("/api/health").json()["viser_url"]
        assert url is not None and url.startswith("http://127.0.0.1:")
        _, body = _get(url)
        assert "<html" in body.lower()
    with pytest.raises(OSError):  # the view stopped with the server
        urllib.request.urlopen(url, timeout=2)
    without = Settings(
        checkpoints_dir=checkpoints_dir,
        store_path=tmp_path / "store.sqlite",
        frontend_dir=tmp_path / "none",
        allowed_hosts=["testserver"],
    )
    with TestClient(create_app(without)) as client:
        assert client.get("/api/health").json()["viser_url"] is None


# ---------------------------------------------------------------------- issue 18 item 13
def test_points_are_numbered_from_one_as_explore_numbers_them(view: ViserFrontView) -> None:
    assert view.viewer.command_for_point(0, seed=0).source == "front point 1"
    last = len(view.viewer.checkpoint.front.points)
    assert view.viewer.command_for_point(last - 1, seed=0).source == f"front point {last}"


def test_a_constant_fourth_objective_does_not_colour_the_front() -> None:
    from server.viser_view.viewer import informative_axes

    names = ["landing", "shaping", "main fuel", "side fuel", "horizon"]
    values = np.array([[100, 5, -3, 0, 40], [-100, 9, -1, 0, 80], [100, 7, -2, 0, 60]], dtype=float)
    assert informative_axes(names, values).colour == "horizon"  # side fuel is 0 everywhere
    values[1, 3] = -0.5
    assert informative_axes(names, values).colour == "side fuel"


def test_the_view_links_back_to_the_dashboard_that_started_it(checkpoints_dir: Path) -> None:
    handle = start_viewer(checkpoints_dir, port=0, dashboard_url="http://127.0.0.1:8123/")
    try:
        with ViserClient(handle) as tab:
            assert f"(http://127.0.0.1:8123/?checkpoint={CCDST})" in tab.view.gui_back.content
    finally:
        handle.stop()


# ---------------------------------------------------------------------- one view per tab
def _wait_for(condition: Any, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def test_each_tab_has_its_own_checkpoint_axes_and_rollouts(handle: ViewerHandle) -> None:
    with ViserClient(handle) as left, ViserClient(handle) as right:
        assert left.client_id != right.client_id and left.view is not right.view
        ccdst_points = len(right.view.viewer.checkpoint.front.points)
        _finished(right.view.on_point_click(0))
        left.view.gui_checkpoint.value = LANDER  # what the dropdown does in one tab
        _finished(left.view.on_point_click(1))
        assert left.view.viewer.checkpoint_id == LANDER and right.view.viewer.checkpoint_id == CCDST
        assert right.view.gui_checkpoint.value == CCDST and len(right.view.gui_returns) == 2
        assert len(right.view.point_handles) == ccdst_points
        assert _live_nodes(right.view, "/environment/pad") == set()  # the lander's panel is left's alone
        assert "/environment/pad" in _live_nodes(left.view, "/environment/")
        assert [t.checkpoint_id for t in right.view.viewer.traces] == [CCDST]
        assert [t.checkpoint_id for t in left.view.viewer.traces] == [LANDER]
        # Nothing reached the server-wide scene that every tab sees.
        assert _live_nodes_of(handle.server.scene, "/objective_space/") == set()
        right.view.gui_axes[0].value = "treasure"
        assert left.view.viewer.axes.x != "treasure"
        gone = left.client_id
    _wait_for(lambda: gone not in handle.clients.views, "a closed tab's view was kept")


def _live_nodes_of(scene: Any, prefix: str) -> set[str]:
    names = scene._handle_from_node_name
    return {name for name, node in names.items() if name.startswith(prefix) and not node._impl.removed}


def test_a_link_opens_on_the_checkpoint_and_point_explore_shows(handle: ViewerHandle) -> None:
    from server.viser_view.sessions import open_path

    with ViserClient(handle, open_path(LANDER, 2)) as tab:
        view = tab.view
        assert view.viewer.checkpoint_id == LANDER and view.gui_checkpoint.value == LANDER
        _wait_for(lambda: "#1: achieved" in view.gui_status.content, "the linked point was not rolled out")
        trace = view.viewer.traces[0]
        point = view.viewer.checkpoint.front.points[1]  # point 2 as Explore numbers them
        assert trace.command.source == "front point 2"
        assert trace.command.desired_return == tuple(point.desired_return)
        assert view.last_point == 1
    with ViserClient(handle, open_path("no-such-checkpoint", 1)) as tab:
        assert tab.view.viewer.checkpoint_id == CCDST  # the default, and the status says why
        assert "no-such-checkpoint" in tab.view.gui_status.content
    with ViserClient(handle, open_path(CCDST, 999)) as tab:
        assert tab.view.viewer.traces == [] and "no front point 999" in tab.view.gui_status.content


def test_open_paths_round_trip_odd_checkpoint_names() -> None:
    from server.viser_view.sessions import OpenRequest, open_path, parse_open_path

    for name in ("lunar-lander", "a b&c?d", "ünïcode"):
        assert parse_open_path(open_path(name, 3)) == OpenRequest(name, 3)
        assert parse_open_path(open_path(name)) == OpenRequest(name, None)
    assert parse_open_path("/") == OpenRequest() == parse_open_path("/elsewhere/x")


def test_the_way_back_opens_explore_on_this_tabs_checkpoint_and_point(checkpoints_dir: Path) -> None:
    from urllib.parse import parse_qs, urlsplit

    handle = start_viewer(checkpoints_dir, port=0, dashboard_url="http://127.0.0.1:8123/")
    try:
        with ViserClient(handle) as tab:
            view = tab.view
            view.gui_checkpoint.value = LANDER
            _finished(view.on_point_click(2))
            url = view.explore_url()
            assert url is not None and url.startswith("http://127.0.0.1:8123/?")
            assert parse_qs(urlsplit(url).query) == {"checkpoint": [LANDER], "point": ["3"]}
            assert f"({url})" in view.gui_back.content
            view.gui_checkpoint.value = CCDST  # another checkpoint: no point of it shown yet
            assert parse_qs(urlsplit(view.explore_url() or "").query) == {"checkpoint": [CCDST]}
    finally:
        handle.stop()
