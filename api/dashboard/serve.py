"""Serves the built dashboard: / is dist/index.html, /dashboard/<file> the rest of dist/.

It sits outside AuthMiddleware on purpose: these files hold no data, and the page has to load before it can ask
for the API key that it then sends with every API call. Everything else passes through untouched.
"""
from __future__ import annotations

import mimetypes
from pathlib import Path

from starlette.exceptions import HTTPException
from starlette.responses import HTMLResponse, JSONResponse
from starlette.staticfiles import StaticFiles

from service.problems import problem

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
        extra = list(HEADERS)
        # The build writes a gzipped copy beside each script and stylesheet: send it where the browser takes gzip.
        accepts = next((v for k, v in scope.get("headers", []) if k == b"accept-encoding"), b"")
        if rest != "/index.html" and b"gzip" in accepts and ".." not in rest and (self.dist / (rest[1:] + ".gz")).is_file():
            media = mimetypes.guess_type(rest)[0] or "application/octet-stream"
            if media.startswith("text/") or media.endswith("javascript"):
                media += "; charset=utf-8"
            rest += ".gz"
            extra += [(b"content-type", media.encode()), (b"content-encoding", b"gzip"), (b"vary", b"accept-encoding")]

        async def send_with_headers(message):
            if message["type"] == "http.response.start" and message["status"] < 300:
                names = {h[0] for h in extra}
                message["headers"] = [h for h in message.get("headers", []) if h[0].lower() not in names] + extra
            elif message["type"] == "http.response.start":
                names = {h[0] for h in HEADERS}
                message["headers"] = [h for h in message.get("headers", []) if h[0].lower() not in names] + HEADERS
            await send(message)

        try:
            await self.files({**scope, "path": rest, "root_path": ""}, receive, send_with_headers)
        except HTTPException as exc:  # outside the app's handlers: answer as the API does
            body = problem(exc.status_code, "Not found", f"no such file in the dashboard: {path}", slug="not-found")
            await JSONResponse(body, status_code=exc.status_code,
                               media_type="application/problem+json")(scope, receive, send)
