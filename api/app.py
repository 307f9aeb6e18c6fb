"""The FastAPI application of the embedded service: the HTTP layer over service.runtime.Service."""
from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

import baker
from service.config import ServiceConfig
from service.runtime import Service

from . import problems
from .bakes.router import router as bakes_router
from .bakes.schemas import Problem
from .dashboard.serve import DashboardMiddleware
from .health.router import router as health_router
from .middleware import AuthMiddleware, BodyLimitMiddleware
from .previews.router import router as previews_router
from .retry.router import router as retry_router

log = logging.getLogger("meshbake.api")

DESCRIPTION = """Bakes normal maps (and other maps) from a high-poly mesh onto a low-poly mesh's UV layout.

Submit with `POST /v1/bakes`, follow `GET /v1/bakes/{id}/events` (Server-Sent Events), download the outputs.
Every error is `application/problem+json` (RFC 9457). With `MESHBAKE_API_KEYS` set, send `Authorization: Bearer <key>`.
"""


def create_app(config: ServiceConfig | None = None) -> FastAPI:
    config = config or ServiceConfig()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        service = Service(config)
        service.start()
        app.state.service = service
        try:
            yield
        finally:
            service.stop()

    app = FastAPI(title="meshbake", version=baker.__version__, description=DESCRIPTION, lifespan=lifespan)
    problems.install(app)
    app.include_router(health_router)
    app.include_router(bakes_router)
    app.include_router(previews_router)  # the dashboard's: map previews, inputs for the 3D view
    app.include_router(retry_router)
    # Outermost first: auth, then the body limit (an unauthenticated upload is refused before it is read).
    app.add_middleware(BodyLimitMiddleware, limit=config.max_upload_bytes + (1 << 20),
                       upload_limit=config.max_upload_bytes)
    app.add_middleware(AuthMiddleware, keys=config.api_keys)
    app.add_middleware(DashboardMiddleware)  # outside auth: / serves the page that asks for the key

    def openapi():
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description,
                                 routes=app.routes)
            schema.setdefault("components", {}).setdefault("schemas", {})["Problem"] = Problem.model_json_schema()
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
    return app
