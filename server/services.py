"""The objects one app instance shares between requests, built once by `create_app`."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from server.kept_evaluations import ExplorerRegistry
from server.launcher import RunLauncher
from server.registry import CheckpointRegistry
from server.rollouts import RolloutRunner
from server.settings import Settings, is_loopback
from server.store_reader import StoreReader
from server.streaming import FrameOptions

logger = logging.getLogger(__name__)


@dataclass
class Services:
    settings: Settings
    registry: CheckpointRegistry
    runner: RolloutRunner
    store: StoreReader
    launcher: RunLauncher
    viewer: Any = None
    """The viser 3-D view's handle while it runs beside the server (see `start_viewer`)."""

    @classmethod
    def from_settings(cls, settings: Settings) -> Services:
        frames = FrameOptions(settings.jpeg_quality, settings.max_frame_width)
        return cls(
            settings=settings,
            # the checkpoints folder, plus the runs' kept evaluations (ids `<run id>@<step>`)
            registry=ExplorerRegistry.for_store(settings.checkpoints_dir, settings.store_path),
            runner=RolloutRunner(
                settings.max_concurrent_rollouts, settings.max_rollout_steps, frames, settings.torch_threads
            ),
            store=StoreReader(settings.store_path),
            launcher=RunLauncher(settings),
        )

    def start_viewer(self) -> None:
        """Start the viser 3-D view on settings.viser_port; a failure is logged, not fatal."""
        port = self.settings.viser_port
        if port is None:
            return
        if not is_loopback(self.settings.host):
            logger.warning(
                "not starting the 3-D view: viser has no authentication, and %s is not loopback", self.settings.host
            )
            return
        from server.viser_view import start_viewer

        try:
            dashboard = f"http://{self.settings.host}:{self.settings.port}/"
            self.viewer = start_viewer(
                self.settings.checkpoints_dir, host=self.settings.host, port=port, dashboard_url=dashboard
            )
        except (ValueError, OSError) as exc:
            logger.warning("the 3-D view did not start: %s", exc)

    def close(self) -> None:
        """Stop trainers (they save their checkpoints), the rollout pool and the 3-D view."""
        if self.viewer is not None:
            self.viewer.stop()
        self.launcher.shutdown(self.settings.shutdown_grace_seconds)
        self.runner.shutdown()
