"""The objects one app instance shares between requests, built once by `create_app`."""

from __future__ import annotations

from dataclasses import dataclass

from server.launcher import RunLauncher
from server.registry import CheckpointRegistry
from server.rollouts import RolloutRunner
from server.settings import Settings
from server.store_reader import StoreReader
from server.streaming import FrameOptions


@dataclass
class Services:
    settings: Settings
    registry: CheckpointRegistry
    runner: RolloutRunner
    store: StoreReader
    launcher: RunLauncher

    @classmethod
    def from_settings(cls, settings: Settings) -> Services:
        frames = FrameOptions(settings.jpeg_quality, settings.max_frame_width)
        return cls(
            settings=settings,
            registry=CheckpointRegistry(settings.checkpoints_dir),
            runner=RolloutRunner(
                settings.max_concurrent_rollouts, settings.max_rollout_steps, frames, settings.torch_threads
            ),
            store=StoreReader(settings.store_path),
            launcher=RunLauncher(settings),
        )

    def close(self) -> None:
        """Stop trainers (they save their checkpoints) and the rollout pool."""
        self.launcher.shutdown(self.settings.shutdown_grace_seconds)
        self.runner.shutdown()
