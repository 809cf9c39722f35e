"""The server's settings: one pydantic class, built by `pcn serve` from its flags or by tests directly."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from agent.store import DEFAULT_STORE

REPO_ROOT = Path(__file__).resolve().parent.parent
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


class InsecureBindingError(ValueError):
    """Binding a non-loopback interface without a token would let anyone on the network start runs."""


def is_loopback(host: str) -> bool:
    """True for localhost and every loopback address (127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseModel):
    """Everything the explorer server is configured with."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    """Interface `pcn serve` binds; anything but loopback needs a token."""
    port: int = Field(default=8000, ge=0, le=65535)
    """TCP port `pcn serve` binds (0: any free port)."""
    checkpoints_dir: Path = Path("checkpoints")
    """Folder of checkpoint folders; each subfolder's name is its registry id."""
    store_path: Path = DEFAULT_STORE
    """Run store (SQLite) that runs are read from and launched runs write to."""
    token: SecretStr | None = None
    """Bearer token required on mutating endpoints and the websocket (None: no auth)."""
    frontend_dir: Path = REPO_ROOT / "frontend"
    """Static files served at `/` (index.html is the dashboard)."""
    baselines_dir: Path | None = REPO_ROOT / "docs" / "results" / "data"
    """`pcn compare` result files shown as baseline fronts (None: none)."""
    run_logs_dir: Path | None = None
    """Where launched trainers' stdout and stderr go (None: a `logs` folder next to the store)."""
    allowed_hosts: list[str] | None = None
    """Host headers accepted (None: loopback names when bound to loopback, which blocks DNS
    rebinding; anything otherwise)."""

    max_concurrent_rollouts: int = Field(default=4, ge=1, le=256)
    """Rollouts running at once (websocket and one-shot together); past it: busy."""
    max_horizon: int = Field(default=2000, ge=1)
    """Largest desired horizon a command may ask for."""
    max_rollout_steps: int = Field(default=5000, ge=1)
    """Environment steps after which a rollout is truncated."""
    max_rollout_seconds: float = Field(default=300.0, gt=0, le=86_400)
    """Wall-clock seconds after which a streamed rollout is truncated (reason "truncated"), however
    slowly it is paced: with the send timeout, what keeps any client from holding a slot forever."""
    send_timeout_seconds: float = Field(default=10.0, gt=0, le=3600)
    """A websocket client that has not taken a message within this long is dropped and its
    rollout stopped (a client that never reads would otherwise hold its slot)."""
    max_episodes: int = Field(default=100, ge=1)
    """Most episodes one one-shot rollout request may run."""
    max_training_runs: int = Field(default=2, ge=0)
    """Training subprocesses started by this server that may run at once (0: launching disabled)."""
    max_training_steps: int = Field(default=10_000_000, ge=1)
    """Largest step budget of a run started through the API."""

    jpeg_quality: int = Field(default=75, ge=10, le=95)
    """JPEG quality of streamed frames."""
    max_frame_width: int = Field(default=600, ge=16, le=4096)
    """Frames wider than this are downscaled before encoding."""

    sse_poll_seconds: float = Field(default=0.5, gt=0)
    """How often the live-metrics stream polls the run store."""
    shutdown_grace_seconds: float = Field(default=20.0, ge=0)
    """How long shutdown waits for stopped trainers to save their checkpoints before killing them."""
    torch_threads: int = Field(default=1, ge=1)
    viser_port: int | None = Field(default=None, ge=0, le=65535)
    """Start the viser 3-D view beside the server on this port (0: any free one; None: not at all).
    Only on a loopback host: viser has no authentication, so a token could not protect it."""
    """Torch intra-op threads: these small networks are fastest single-threaded, and concurrent
    rollouts already run in parallel threads."""

    @field_validator("token")
    @classmethod
    def _non_empty_token(cls, token: SecretStr | None) -> SecretStr | None:
        if token is not None and not token.get_secret_value().strip():
            raise ValueError("token must not be empty")
        return token

    def check_binding(self) -> None:
        """Refuse a non-loopback host without a token (raises InsecureBindingError)."""
        if not is_loopback(self.host) and self.token is None:
            raise InsecureBindingError(
                f"refusing to bind {self.host} without a token: anyone who can reach it could start "
                "training runs; pass --token (or bind 127.0.0.1)"
            )

    @property
    def logs_dir(self) -> Path:
        return self.run_logs_dir if self.run_logs_dir is not None else self.store_path.parent / "logs"

    @property
    def trusted_hosts(self) -> list[str]:
        if self.allowed_hosts is not None:
            return self.allowed_hosts
        if is_loopback(self.host):
            return [*LOOPBACK_NAMES, "[::1]"]
        return ["*"]
