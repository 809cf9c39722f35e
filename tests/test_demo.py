"""`make demo` starts the dashboard on the bundled checkpoints and answers on its port."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_make_demo_serves_the_dashboard_and_the_bundled_checkpoints(tmp_path: Path) -> None:
    port = free_port()
    proc = subprocess.Popen(
        ["make", "-s", "demo", f"PORT={port}", f"STORE={tmp_path / 'store.sqlite'}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        page = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as response:
                    page = response.read().decode()
                break
            except OSError:
                time.sleep(0.5)
        assert page is not None, f"make demo did not answer: {proc.stdout.read().decode() if proc.stdout else ''}"
        assert "<html" in page.lower()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/checkpoints", timeout=10) as response:
            body = response.read().decode()
        bundled = sorted(p.name for p in (ROOT / "checkpoints").iterdir() if (p / "checkpoint.json").is_file())
        for name in bundled:
            assert f'"{name}"' in body
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
