"""Dependencies the routers share: the running service, and the caller's owner hash (set by AuthMiddleware)."""
from __future__ import annotations

from fastapi import Request
from fastapi.security import HTTPBearer

from service.runtime import Service

# Declares the bearer scheme in OpenAPI; AuthMiddleware does the checking (it also guards /docs and /metrics).
bearer = HTTPBearer(auto_error=False, description="Needed when the server has MESHBAKE_API_KEYS set.")


def get_service(request: Request) -> Service:
    return request.app.state.service


def get_owner(request: Request) -> str:
    return request.scope.get("state", {}).get("owner", "")
