"""Viser wiring: draws a `FrontViewer` and turns GUI input and clicks into rollouts.

One `ViserFrontView` serves one browser client (`server.viser_view.sessions` makes one per
connection): it draws into that client's own scene and GUI (`client.scene`, `client.gui`), so one
tab's checkpoint, axes and rollouts are never another tab's.

Everything here is drawing and event plumbing; the logic lives in `FrontViewer`, which tests
drive directly. The public methods (`on_point_click`, `run_command`, `clear`, `set_axes`,
`select_checkpoint`) are what the GUI callbacks call, so a test invokes exactly what a click
does. Rollouts run on one worker thread of our own: viser's event loop never blocks, rollouts
never race each other for the policy, and at most `MAX_PENDING` wait in line.
"""

from __future__ import annotations

import html
import logging
import math
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any
from urllib.parse import urlencode

import numpy as np

from server.viser_view.space import NO_COLOUR, AxisChoice, format_value, point_colours
from server.viser_view.viewer import Command, FrontViewer, RolloutTrace, ViewerError

if TYPE_CHECKING:
    import viser

logger = logging.getLogger(__name__)

OBJECTIVES = "/objective_space"
PANEL = "/environment"
#: The environment panel sits to the right of the objective cube as the initial camera sees it,
#: turned 45 degrees about z to face that camera.
PANEL_ORIGIN = (1.2, 1.2, 0.0)
PANEL_WXYZ = (math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8))
POINT_RADIUS = 0.018
END_RADIUS = 0.026
DESIRED_SIZE = 0.045
MAX_PENDING = 4
FRAME_COLOUR = (200, 200, 205)
AXIS_COLOUR = (70, 70, 80)
GAP_COLOUR = (90, 90, 90)
AXIS_LABELS = ("x", "y", "z")

_CUBE_CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64)
_CUBE_EDGES = np.array(
    [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(_CUBE_CORNERS[a] - _CUBE_CORNERS[b]).sum() == 1]
)


def segments(polyline: np.ndarray) -> np.ndarray:
    """(n, 3) polyline vertices as the (n - 1, 2, 3) segments viser draws."""
    polyline = np.asarray(polyline, dtype=np.float32)
    return np.stack([polyline[:-1], polyline[1:]], axis=1)


def _rgb(colour: Sequence[int] | np.ndarray) -> tuple[int, int, int]:
    r, g, b = (int(c) for c in colour)
    return (r, g, b)


def _vector(values: Sequence[float] | np.ndarray) -> str:
    return ", ".join(format_value(float(v)) for v in values)


class ViserFrontView:
    """The objective space, the environment panel and the GUI of one viser client."""

    # GUI handles, typed loosely: viser's generic handles read as having a read-only `value` to mypy.
    gui_checkpoint: Any
    gui_axes: list[Any]
    gui_colour: Any
    gui_returns: list[Any]
    gui_horizon: Any
    gui_seed: Any
    gui_run: Any

    def __init__(
        self,
        client: viser.ClientHandle,
        viewer: FrontViewer,
        dashboard_url: str | None = None,
    ) -> None:
        self.client = client
        self.viewer = viewer
        self.dashboard_url = dashboard_url
        self._lock = threading.RLock()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pcn-viser-rollout")
        self._closing = threading.Event()
        self._generation = 0  # bumped by clear/switch/close: older rollouts are then discarded
        self._pending = 0
        self._syncing_gui = False
        self.point_handles: list[Any] = []
        self.rollout_nodes: dict[int, dict[str, Any]] = {}
        """Per rollout number, its scene nodes by role (group, path, achieved, desired, ...)."""
        self._frame_handles: list[Any] = []
        self._panel_handles: list[Any] = []
        self._checkpoint_folders: list[Any] = []
        self.last_point: int | None = None
        """The front point (0-based) last clicked here, which the link back to Explore opens on."""
        self._build_gui()
        self._show_checkpoint()

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large", show_share_button=False)  # sharing needs the internet
        self.gui_back = gui.add_markdown("", order=-1, visible=bool(self.dashboard_url))
        self.gui_checkpoint = gui.add_dropdown(
            "Checkpoint", self.viewer.checkpoint_ids, initial_value=self.viewer.checkpoint_id, order=0
        )
        self.gui_checkpoint.on_update(lambda _: self.select_checkpoint(self.gui_checkpoint.value))
        self.gui_info = gui.add_markdown("", order=1)
        self.gui_clear = gui.add_button("Clear rollouts", order=4)
        self.gui_clear.on_click(lambda _: self.clear())  # clear() returns None, as viser expects
        self.gui_status = gui.add_markdown("", order=5)
        self.gui_legend = gui.add_html("", order=6)

    def _build_checkpoint_gui(self) -> None:
        """The axis dropdowns and command inputs, which depend on the checkpoint's objectives."""
        seed = int(self.gui_seed.value) if self._checkpoint_folders else 0  # a chosen seed survives a switch
        for folder in self._checkpoint_folders:
            folder.remove()
        self._checkpoint_folders = [self._build_axes_gui(), self._build_command_gui(seed)]

    def _build_axes_gui(self) -> Any:
        gui, names, axes = self.client.gui, list(self.viewer.names), self.viewer.axes
        with gui.add_folder("Axes", order=2) as folder:
            self.gui_axes = [
                gui.add_dropdown(label, names, initial_value=name)
                for label, name in zip(AXIS_LABELS, axes.axes, strict=True)
            ]
            self.gui_colour = gui.add_dropdown("colour", [NO_COLOUR, *names], initial_value=axes.colour)
        for dropdown in (*self.gui_axes, self.gui_colour):
            dropdown.on_update(lambda _: self._on_axes_gui())
        return folder

    def _build_command_gui(self, seed: int) -> Any:
        """One number per objective, a horizon slider and a seed, filled with the first front point."""
        gui, viewer = self.client.gui, self.viewer
        points = viewer.checkpoint.front.points
        first_return = points[0].desired_return if points else [0.0] * viewer.reward_dim
        max_horizon = viewer.max_horizon()
        first_horizon = min(max(int(points[0].desired_horizon) if points else 1, 1), max_horizon)
        with gui.add_folder("Command", order=3) as folder:
            self.gui_returns = [
                gui.add_number(name, initial_value=round(float(value), 3), step=0.001)
                for name, value in zip(viewer.checkpoint.meta.spaces.objective_names, first_return, strict=True)
            ]
            self.gui_horizon = gui.add_slider("horizon", min=1, max=max_horizon, step=1, initial_value=first_horizon)
            self.gui_seed = gui.add_number(
                "seed", initial_value=seed, step=1, min=0, hint="environment reset seed, for clicks and Run"
            )
            self.gui_run = gui.add_button("Run")
        self.gui_run.on_click(self._on_run_clicked)
        return folder

    def _fill_command(self, command: Command) -> None:
        """Show a clicked point's command in the inputs, so it can be tweaked and run again."""
        for handle, value in zip(self.gui_returns, command.desired_return, strict=True):
            handle.value = round(float(value), 3)
        self.gui_horizon.value = int(min(max(command.desired_horizon, 1), self.gui_horizon.max))

    def explore_url(self) -> str | None:
        """Explore on this client's checkpoint and last clicked point (numbered from 1, as Explore
        numbers them), or None when no dashboard started this view."""
        if not self.dashboard_url:
            return None
        query = {"checkpoint": self.viewer.checkpoint_id}
        if self.last_point is not None:
            query["point"] = str(self.last_point + 1)
        base = self.dashboard_url if self.dashboard_url.endswith("/") else self.dashboard_url + "/"
        return f"{base}?{urlencode(query)}"

    def _update_back_link(self) -> None:
        url = self.explore_url()
        if url is not None:
            where = f"point {self.last_point + 1} of " if self.last_point is not None else ""
            self.gui_back.content = f"[← Back to Explore]({url}) ({where}{self.viewer.checkpoint_id})"

    def _set_status(self, text: str) -> None:
        self.gui_status.content = text

    def _update_info(self) -> None:
        meta = self.viewer.checkpoint.meta
        self.gui_info.content = (
            f"**{meta.env.id}** · {meta.steps} training steps · "
            f"{len(self.viewer.checkpoint.front.points)} front points\n\n"
            "Click a point to roll out its command, or set one below and press Run. "
            "Spheres: the front (achieved returns). Lines: accrued return from the origin; "
            "cube: the desired return."
        )

    def _update_legend(self) -> None:
        rows = []
        for trace in self.viewer.traces:
            r, g, b = trace.colour
            command = trace.command
            rows.append(
                f'<div><span style="color:rgb({r},{g},{b})">&#9632;</span> #{trace.number + 1} '
                f"{html.escape(command.source)}, seed {command.seed}: desired ({_vector(command.desired_return)}) "
                f"in {command.desired_horizon:g} &rarr; achieved ({_vector(trace.achieved_return)}) "
                f"in {trace.length}</div>"
            )
        self.gui_legend.content = f'<div style="font-size: 0.8em">{"".join(rows)}</div>'

    # ------------------------------------------------------------------ drawing
    def _show_checkpoint(self) -> None:
        """Draw everything for the viewer's current checkpoint (after start-up or a switch)."""
        self._remove_rollouts()
        self._build_checkpoint_gui()
        self._draw_frame()
        self._draw_points()
        self._draw_panel()
        self._update_info()
        self._update_legend()
        self._update_back_link()
        self._set_status("")

    def _draw_frame(self) -> None:
        """The unit cube, the three axes with the dimension names and their ranges, the origin."""
        for handle in self._frame_handles:
            handle.remove()
        scene, viewer = self.client.scene, self.viewer
        handles: list[Any] = [
            scene.add_line_segments(
                f"{OBJECTIVES}/cube", _CUBE_CORNERS[_CUBE_EDGES], FRAME_COLOUR, thickness=1.0, thickness_units="screen"
            )
        ]
        for k, name in enumerate(viewer.axes.axes):
            handles += self._draw_axis(k, name)
        origin = viewer.origin_position()
        handles.append(
            scene.add_icosphere(
                f"{OBJECTIVES}/origin",
                radius=0.012,
                color=(20, 20, 20),
                position=tuple(origin),
                cast_shadow=False,
                receive_shadow=False,
            )
        )
        handles.append(
            scene.add_label(
                f"{OBJECTIVES}/origin_label",
                "origin",
                position=tuple(origin),
                font_screen_scale=0.7,
                anchor="bottom-left",
            )
        )
        self._frame_handles = handles

    def _draw_axis(self, k: int, name: str) -> list[Any]:
        """Axis k from (0,0,0): its name beside its middle, its low and high values at its ends."""
        scene, space = self.client.scene, self.viewer.space
        unit = np.eye(3)[k]
        offset = -0.06 * np.eye(3)[(k + 1) % 3]  # labels sit just off the axis, not on the cube's edge
        column = space.index(name)
        label = AXIS_LABELS[k]
        return [
            scene.add_line_segments(
                f"{OBJECTIVES}/axes/{label}",
                np.array([[np.zeros(3), unit]]),
                AXIS_COLOUR,
                thickness=2.5,
                thickness_units="screen",
            ),
            scene.add_label(
                f"{OBJECTIVES}/axes/{label}_name",
                f"{label}: {name}",
                position=tuple(0.5 * unit + 2 * offset),
                anchor="center-center",
            ),
            scene.add_label(
                f"{OBJECTIVES}/axes/{label}_low",
                format_value(space.low[column]),
                position=tuple(offset),
                font_screen_scale=0.7,
                anchor="center-center",
            ),
            scene.add_label(
                f"{OBJECTIVES}/axes/{label}_high",
                format_value(space.high[column]),
                position=tuple(unit + offset),
                font_screen_scale=0.7,
                anchor="center-center",
            ),
        ]

    def _draw_points(self) -> None:
        """One clickable sphere per front point (moved in place when only the axes change)."""
        positions = self.viewer.point_positions()
        colours = point_colours(self.viewer.space, self.viewer.axes, self.viewer.front_values())
        if len(self.point_handles) == len(positions):
            for handle, position, colour in zip(self.point_handles, positions, colours, strict=True):
                handle.position = tuple(position)
                handle.color = _rgb(colour)
            return
        for handle in self.point_handles:
            handle.remove()
        self.point_handles = [self._add_point(i, p, c) for i, (p, c) in enumerate(zip(positions, colours, strict=True))]

    def _add_point(self, index: int, position: np.ndarray, colour: np.ndarray) -> Any:
        handle = self.client.scene.add_icosphere(
            f"{OBJECTIVES}/front/point_{index}",
            radius=POINT_RADIUS,
            color=_rgb(colour),
            subdivisions=2,
            position=tuple(position),
            cast_shadow=False,
            receive_shadow=False,
        )
        handle.on_click(self._point_clicked(index))
        return handle

    def _draw_panel(self) -> None:
        """The environment's fixed scene (seabed, pad, hill) in its own frame beside the cube."""
        for handle in reversed(self._panel_handles):  # children before their frame
            handle.remove()
        self._panel_handles = []
        panel = self.viewer.panel
        if panel is None:
            return
        scene = self.client.scene
        handles: list[Any] = [scene.add_frame(PANEL, show_axes=False, position=PANEL_ORIGIN, wxyz=PANEL_WXYZ)]
        for line in panel.lines:
            handles.append(
                scene.add_line_segments(
                    f"{PANEL}/{line.name}", segments(line.points), line.colour, thickness=3.0, thickness_units="screen"
                )
            )
        for label in panel.labels:
            handles.append(
                scene.add_label(
                    f"{PANEL}/labels/{label.name}", label.text, position=label.position, font_screen_scale=0.75
                )
            )
        self._panel_handles = handles

    def _draw_rollout(self, trace: RolloutTrace) -> None:
        """The accrued-return path, its end, the desired return and the gap; and the env path.

        Each rollout's nodes hang under a frame of their own (one in the objective space, one in
        the panel), so removing the frames removes the rollout without leaving empty parents.
        """
        self._remove_rollout(trace.number)
        scene, viewer, colour = self.client.scene, self.viewer, trace.colour
        base = f"{OBJECTIVES}/rollouts/r{trace.number}"
        path = viewer.path_positions(trace)
        end, desired = path[-1], viewer.desired_position(trace)
        nodes: dict[str, Any] = {"group": scene.add_frame(base, show_axes=False)}
        if len(path) > 1:
            nodes["path"] = scene.add_line_segments(
                f"{base}/path", segments(path), colour, thickness=4.0, thickness_units="screen"
            )
        nodes["achieved"] = scene.add_icosphere(
            f"{base}/achieved",
            radius=END_RADIUS,
            color=colour,
            position=tuple(end),
            cast_shadow=False,
            receive_shadow=False,
        )
        nodes["desired"] = scene.add_box(
            f"{base}/desired",
            color=colour,
            dimensions=(DESIRED_SIZE,) * 3,
            opacity=0.7,
            position=tuple(desired),
            cast_shadow=False,
            receive_shadow=False,
        )
        nodes["gap"] = scene.add_line_segments(
            f"{base}/gap", np.array([[end, desired]]), GAP_COLOUR, thickness=1.5, thickness_units="screen"
        )
        nodes["label"] = scene.add_label(
            f"{base}/label",
            f"#{trace.number + 1}",
            position=tuple(desired),
            font_screen_scale=0.7,
            anchor="bottom-left",
        )
        nodes.update(self._draw_panel_path(trace))
        self.rollout_nodes[trace.number] = nodes

    def _draw_panel_path(self, trace: RolloutTrace) -> dict[str, Any]:
        path = self.viewer.panel_path(trace)
        if not self._panel_handles or path is None or not np.all(np.isfinite(path)):
            return {}
        scene, base = self.client.scene, f"{PANEL}/rollouts/r{trace.number}"
        nodes: dict[str, Any] = {
            "panel_group": scene.add_frame(base, show_axes=False),
            "panel_end": scene.add_icosphere(
                f"{base}/end",
                radius=0.015,
                color=trace.colour,
                position=tuple(path[-1]),
                cast_shadow=False,
                receive_shadow=False,
            ),
        }
        if len(path) > 1:
            nodes["panel_path"] = scene.add_line_segments(
                f"{base}/path", segments(path), trace.colour, thickness=3.0, thickness_units="screen"
            )
        return nodes

    def _remove_rollout(self, number: int) -> None:
        nodes = self.rollout_nodes.pop(number, {})
        for group in ("group", "panel_group"):
            if group in nodes:
                nodes[group].remove()  # and every node under it

    def _remove_rollouts(self) -> None:
        for number in list(self.rollout_nodes):
            self._remove_rollout(number)

    # ------------------------------------------------------------------ actions
    def _point_clicked(self, index: int) -> Callable[[Any], None]:
        """The on_click callback of front point `index` (viser wants callbacks that return None)."""

        def callback(_event: Any) -> None:
            try:
                self.on_point_click(index)
            except ViewerError as exc:  # a click that raced a checkpoint switch
                self._set_status(str(exc))

        return callback

    def _on_run_clicked(self, _event: Any) -> None:
        self.run_command()

    def on_point_click(self, index: int) -> Future[RolloutTrace | None]:
        """A click on front point `index`: roll out its command with the seed in the GUI."""
        with self._lock:
            command = self.viewer.command_for_point(index, seed=int(self.gui_seed.value))
            self._fill_command(command)
            self.last_point = index
            self._update_back_link()
        return self.submit(command)

    def run_command(self) -> Future[RolloutTrace | None]:
        """The Run button: roll out the command typed into the GUI."""
        with self._lock:
            command = Command(
                desired_return=tuple(float(handle.value) for handle in self.gui_returns),
                desired_horizon=float(self.gui_horizon.value),
                seed=int(self.gui_seed.value),
            )
        return self.submit(command)

    def submit(self, command: Command) -> Future[RolloutTrace | None]:
        """Queue a rollout on the worker; the future gives its trace (None if refused or dropped)."""
        with self._lock:
            if self._closing.is_set() or self._pending >= MAX_PENDING:
                self._set_status(f"{MAX_PENDING} rollouts are already waiting; try again when they finish.")
                refused: Future[RolloutTrace | None] = Future()
                refused.set_result(None)
                return refused
            self._pending += 1
            generation, number = self._generation, self.viewer.next_number()
        return self._executor.submit(self._run, command, generation, number)

    def _run(self, command: Command, generation: int, number: int) -> RolloutTrace | None:
        """Worker thread: run the rollout, drawing it as it grows, and keep it if still wanted."""

        def stale() -> bool:
            return self._closing.is_set() or generation != self._generation

        def progress(partial: RolloutTrace) -> None:
            with self._lock:
                if not stale():
                    self._draw_rollout(partial)

        try:
            self._set_status(f"Rolling out #{number + 1} ({command.source}) ...")
            trace = self.viewer.run(command, number, should_stop=stale, on_progress=progress)
        except ValueError as exc:
            self._set_status(f"Cannot run that command: {exc}")
            return None
        except Exception:
            logger.exception("rollout #%d failed", number + 1)
            self._set_status(f"Rollout #{number + 1} failed; the server log has the details.")
            return None
        finally:
            with self._lock:
                self._pending -= 1
        return self._keep(trace, stale)

    def _keep(self, trace: RolloutTrace, stale: Any) -> RolloutTrace | None:
        with self._lock:
            if stale():
                self._remove_rollout(trace.number)
                return None
            self.viewer.add_trace(trace)
            self._draw_rollout(trace)
            self._update_legend()
            gap = float(np.linalg.norm(np.subtract(trace.command.desired_return, trace.achieved_return)))
            self._set_status(
                f"#{trace.number + 1}: achieved ({_vector(trace.achieved_return)}) in "
                f"{trace.length} steps; distance to the desired return {format_value(gap)}."
            )
        return trace

    def clear(self) -> None:
        """Remove every rollout from the scene (and drop any still running or waiting)."""
        with self._lock:
            self._generation += 1
            self._remove_rollouts()
            self.viewer.clear()
            self._update_legend()
            self._set_status("")

    def _on_axes_gui(self) -> None:
        if self._syncing_gui:
            return
        x, y, z = (dropdown.value for dropdown in self.gui_axes)
        axes = AxisChoice(x, y, z, colour=self.gui_colour.value)
        self.set_axes(axes)

    def set_axes(self, axes: AxisChoice) -> None:
        """Re-project the front, the frame and every rollout onto the chosen axes."""
        with self._lock:
            if axes == self.viewer.axes:
                return
            self.viewer.set_axes(axes)
            self._sync_axes_gui()
            self._draw_frame()
            self._draw_points()
            for trace in self.viewer.traces:
                self._draw_rollout(trace)

    def _sync_axes_gui(self) -> None:
        """Show axes chosen in code in the dropdowns, without each assignment redrawing the scene."""
        self._syncing_gui = True
        try:
            for dropdown, name in zip(
                (*self.gui_axes, self.gui_colour), (*self.viewer.axes.axes, self.viewer.axes.colour), strict=True
            ):
                dropdown.value = name
        finally:
            self._syncing_gui = False

    def select_checkpoint(self, checkpoint_id: str) -> None:
        """Show another checkpoint; on failure the current one stays and the status says why."""
        from agent.checkpoint import CheckpointError

        with self._lock:
            if checkpoint_id == self.viewer.checkpoint_id:
                return
            self._generation += 1
            try:
                self.viewer.select(checkpoint_id)
            except (CheckpointError, ViewerError) as exc:
                logger.warning("cannot show checkpoint %s: %s", checkpoint_id, exc)
                self.gui_checkpoint.value = self.viewer.checkpoint_id
                self._set_status(f"Cannot show {checkpoint_id}: {exc}")
                return
            self.last_point = None
            self._show_checkpoint()

    def close(self, wait: bool = True) -> None:
        """Stop the running rollout and drop the queued ones; with `wait`, until the worker exits
        (a client that left need not wait: its rollout stops at its next step)."""
        self._closing.set()
        with self._lock:
            self._generation += 1
        self._executor.shutdown(wait=wait, cancel_futures=True)
