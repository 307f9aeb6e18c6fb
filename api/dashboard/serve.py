"""Serves the built dashboard: / is dist/index.html, /dashboard/<file> the rest of dist/.

It sits outside AuthMiddleware on purpose: these files hold no data, and the page has to load before it can ask
for the API key that it then sends with every API call. Everything else passes through untouched.
"""
from __future__ import annotations

from pathlib import Path

from starlette.responses import HTMLResponse
from starlette.staticfiles import StaticFiles

DIST = Path(__file__).resolve().parent / "dist"
PREFIX = "/dashboard/"

# Scripts and styles only from here; images and loaders' data may be blob: URLs made by the page.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
       "connect-src 'self' blob: data:; worker-src 'self' blob:; object-src 'none'; base-uri 'none'; "
       "frame-ancestors 'none'; form-action 'none'")
HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
           (b"referrer-policy", b"no-referrer"), (b"cache-control", b"no-cache")]

NOT_BUILT = """<!doctype html><html lang="en"><meta charset="utf-8"><title>meshbake: dashboard not built</title>
<body style="font: 16px system-ui; margin: 3rem; max-width: 40rem">
<h1>The dashboard is not built</h1>
<p>Build it once with <code>make dashboard</code> (Node 20 and npm), or start the server with <code>make serve</code>,
which builds it when it is missing or older than its sources. The API itself is running: see <a href="/docs">/docs</a>.</p>
</body></html>"""


class DashboardMiddleware:
    def __init__(self, app, dist: Path = DIST):
        self.app = app
        self.dist = Path(dist)
        self.files = StaticFiles(directory=self.dist, check_dir=False)

    async def __call__(self, scope, receive, send):
        path = scope.get("path", "")
        if scope["type"] != "http" or scope["method"] not in ("GET", "HEAD") or not (
                path in ("/", "/index.html") or path.startswith(PREFIX)):
            return await self.app(scope, receive, send)
        if not (self.dist / "index.html").is_file():
            status = 503 if path in ("/", "/index.html") else 404
            return await HTMLResponse(NOT_BUILT, status_code=status)(scope, receive, send)
        rest = "/index.html" if not path.startswith(PREFIX) else "/" + path[len(PREFIX):]

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                names = {h[0] for h in HEADERS}
                message["headers"] = [h for h in message.get("headers", []) if h[0].lower() not in names] + HEADERS
            await send(message)

        await self.files({**scope, "path": rest, "root_path": ""}, receive, send_with_headers)
