"""A small typed client of the meshbake REST API, sync (`Client`) and async (`AsyncClient`), over httpx.

    from api.client import Client, BakeSettings

    with Client("http://bakery:8000", api_key="...") as client:
        bake = client.submit("low.obj", "high.obj", settings=BakeSettings(size=2048, front=0.06, back=0.06))
        bake = client.wait(bake.id, progress=lambda e: print(e.status, e.stage, e.fraction))
        paths = client.download(bake, "out/")

Methods: submit, get, list, wait (follows the Server-Sent Events, with a progress callback), events, download,
cancel, delete. Errors: ProblemError (carries the server's problem object), BakeFailed (carries the job's
problem), Unreachable (no answer after the retries); all are MeshbakeError.

Why the client lives in `api/`, and not in `service/`: it is a consumer of the HTTP contract that `api/` defines,
and it parses every answer with the very pydantic models the routes answer with (api/bakes/schemas.py: Bake,
BakeList, Event, Problem, and BakeSettings from baker/settings.py), so the client, the dashboard and the API
cannot drift apart. Imports go only downward (api → service → baker): at the top layer the client may import
those schemas where they are. Putting it in `service/` would have meant moving the public schemas down into
service/ for a module that nothing below the HTTP layer needs. Importing api.client loads httpx, pydantic and the
schemas (which pull in only baker.settings and service.errors): never FastAPI, uvicorn, SQLAlchemy or numba.
"""
from api.bakes.schemas import Bake, BakeList, Event, InputFile, Output, Problem, Progress, Status, Webhook
from baker.settings import BakeSettings

from ._common import RetryPolicy
from .aio import AsyncClient
from .errors import BakeFailed, MeshbakeError, ProblemError, Unreachable
from .sync import Client

__all__ = [
    "AsyncClient", "Bake", "BakeFailed", "BakeList", "BakeSettings", "Client", "Event", "InputFile",
    "MeshbakeError", "Output", "Problem", "ProblemError", "Progress", "RetryPolicy", "Status", "Unreachable",
    "Webhook",
]
