"""The dashboard's static files and plotly.js are served locally; hosts other than loopback are refused."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient
from server_helpers import AppFactory

from server.app import create_app, plotly_js_path
from server.settings import Settings


def test_serves_the_frontend_folder(make_client: AppFactory, tmp_path: Path) -> None:
    frontend = tmp_path / "frontend"
    frontend.mkdir()
    (frontend / "index.html").write_text("<!doctype html><title>dashboard</title>")
    (frontend / "app.js").write_text("export const answer = 42;")
    client = make_client(frontend_dir=frontend)
    index = client.get("/")
    assert index.status_code == 200 and "dashboard" in index.text
    script = client.get("/app.js")
    assert script.status_code == 200 and "javascript" in script.headers["content-type"]
    assert client.get("/missing.js").status_code == 404
    assert client.get("/api/health").status_code == 200  # the API is not shadowed by the mount


def test_placeholder_without_a_dashboard(client: TestClient) -> None:
    response = client.get("/")
    assert response.status_code == 200 and "/docs" in response.text


def test_plotly_is_served_from_the_installed_package(client: TestClient) -> None:
    path = plotly_js_path()
    assert path is not None and path.name == "plotly.min.js"
    response = client.get("/vendor/plotly.min.js", headers={"Accept-Encoding": "gzip"})
    assert response.status_code == 200 and "javascript" in response.headers["content-type"]
    assert response.headers["content-encoding"] == "gzip"  # 4.6 MB of JavaScript compresses well
    assert response.content == path.read_bytes()


def test_only_loopback_host_headers_by_default(trained_settings: Settings) -> None:
    app = create_app(trained_settings)
    with TestClient(app, base_url="http://127.0.0.1:8000") as local:
        assert local.get("/api/health").status_code == 200
    with TestClient(app, base_url="http://localhost:8000") as local:
        assert local.get("/api/health").status_code == 200
    with TestClient(app, base_url="http://rebound.example:8000") as rebound:  # DNS rebinding
        assert rebound.get("/api/checkpoints").status_code == 400
