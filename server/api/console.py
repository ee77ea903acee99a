"""The operator console at ``/`` (web/, issue 14): the built page and its assets, or a 503 page.

``mount_console(app, web_dir)`` adds ``GET /`` and, when the console is built, the static
``/assets`` it needs (Vite's output in ``web/dist``: ``index.html`` plus hashed files under
``assets/``). The console is a client of the public API only; the page itself needs no token
(it asks for one). Without a build, ``/`` answers **503** with a short page that names
``make run`` (which builds it), never a crash. Responses carry a Content-Security-Policy that
keeps the page on this origin: no CDN, fonts or tiles from elsewhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

__all__ = ["CONSOLE_CSP", "DEFAULT_WEB_DIR", "mount_console", "not_built_page"]

DEFAULT_WEB_DIR: Final = Path(__file__).resolve().parents[2] / "web" / "dist"
"""Where ``make run`` / ``npm run build`` put the console."""

CONSOLE_CSP: Final = (
    "default-src 'self'; connect-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; "
    "worker-src 'self' blob:; script-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)
"""Only this origin: the page, its worker and the API (HTTP and WebSocket)."""


def not_built_page(web_dir: Path) -> str:
    """The HTML of the 503 answer when the console is not built."""
    return (
        "<!doctype html><html lang=en><meta charset=utf-8><title>Skyring: console not built</title>"
        "<body style='font-family:system-ui,sans-serif;max-width:44em;margin:3em auto'>"
        "<h1>The operator console is not built</h1>"
        f"<p>There is no <code>{web_dir / 'index.html'}</code>. Run <code>make run</code> (it installs the "
        "console's packages with <code>npm ci</code> and builds it), or <code>cd web &amp;&amp; npm ci &amp;&amp; "
        "npm run build</code>, then restart the server.</p>"
        "<p>The API works without it: <a href='/docs'>/docs</a>, <a href='/readyz'>/readyz</a>.</p></body></html>"
    )


def mount_console(app: FastAPI, web_dir: Path | None = None) -> None:
    """Serve the console built in ``web_dir`` (default :data:`DEFAULT_WEB_DIR`) at ``/``."""
    root = web_dir if web_dir is not None else DEFAULT_WEB_DIR
    index = root / "index.html"
    headers = {"Content-Security-Policy": CONSOLE_CSP, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"}

    if not index.is_file():
        page = not_built_page(root)

        @app.get("/", include_in_schema=False)
        async def console_not_built() -> Response:
            return HTMLResponse(page, status_code=503, headers=headers)

        return

    @app.get("/", include_in_schema=False)
    async def console() -> Response:
        return FileResponse(index, media_type="text/html", headers=headers)

    assets = root / "assets"
    if assets.is_dir():
        app.mount("/assets", StaticFiles(directory=assets), name="dashboard")
