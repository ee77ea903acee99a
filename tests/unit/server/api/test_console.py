"""server.api.console: the built console at ``/`` with its assets and CSP, or a 503 page naming ``make run``."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.api.console import CONSOLE_CSP, mount_console


def _app(web_dir: Path) -> TestClient:
    app = FastAPI()
    mount_console(app, web_dir)
    return TestClient(app)


def test_a_built_console_is_served_with_its_assets_and_a_same_origin_policy(tmp_path: Path) -> None:
    (tmp_path / "assets").mkdir()
    (tmp_path / "index.html").write_text("<!doctype html><title>Skyring console</title>")
    (tmp_path / "assets" / "index-abc123.js").write_text("console.log(1)")
    client = _app(tmp_path)
    r = client.get("/")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "<title>Skyring console</title>" in r.text
    assert r.headers["content-security-policy"] == CONSOLE_CSP
    assert "default-src 'self'" in CONSOLE_CSP and "connect-src 'self'" in CONSOLE_CSP
    js = client.get("/assets/index-abc123.js")
    assert js.status_code == 200 and js.text == "console.log(1)"
    assert client.get("/assets/missing.js").status_code == 404


def test_without_a_build_the_root_says_so_with_503_and_names_make_run(tmp_path: Path) -> None:
    client = _app(tmp_path / "dist")
    r = client.get("/")
    assert r.status_code == 503
    assert "make run" in r.text and "index.html" in r.text
    assert client.get("/assets/index.js").status_code == 404
