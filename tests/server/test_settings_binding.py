"""Binding: loopback by default; anything else refuses to start without a token."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from agent.cli import main
from server.app import create_app
from server.settings import InsecureBindingError, Settings, is_loopback


@pytest.mark.parametrize("host", ["127.0.0.1", "127.1.2.3", "localhost", "::1", "[::1]"])
def test_loopback_hosts(host: str) -> None:
    assert is_loopback(host)
    Settings(host=host).check_binding()


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.10", "example.com"])
def test_non_loopback_needs_a_token(host: str) -> None:
    assert not is_loopback(host)
    with pytest.raises(InsecureBindingError, match="token"):
        Settings(host=host).check_binding()
    with pytest.raises(InsecureBindingError):
        create_app(Settings(host=host))
    Settings(host=host, token="s3cret").check_binding()


def test_empty_token_is_refused() -> None:
    with pytest.raises(ValidationError, match="token must not be empty"):
        Settings(token="  ")


def test_token_is_not_shown_in_repr() -> None:
    assert "s3cret" not in repr(Settings(token="s3cret"))


def test_serve_refuses_open_host_without_token(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--host", "0.0.0.0", "--port", "8123"]) == 2
    assert "refusing to bind 0.0.0.0 without a token" in capsys.readouterr().err


def test_serve_flags_set_the_rollout_limits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import uvicorn

    served: list = []
    monkeypatch.setattr(uvicorn, "run", lambda app, **kwargs: served.append(app))
    argv = ["serve", "--port", "8123", "--checkpoints", str(tmp_path), "--store", str(tmp_path / "s.sqlite")]
    limits = ["--max-rollout-steps", "700", "--max-rollout-seconds", "12.5", "--send-timeout-seconds", "3"]
    assert main([*argv, *limits, "--no-viser"]) == 0
    settings = served[0].state.services.settings
    assert (settings.max_rollout_steps, settings.max_rollout_seconds, settings.send_timeout_seconds) == (700, 12.5, 3.0)
    # out of range: one clear error, nothing served
    assert main([*argv, "--max-rollout-seconds", "0", "--no-viser"]) == 2
    assert "max_rollout_seconds" in capsys.readouterr().err and len(served) == 1
