"""The client's exceptions. Each one that comes from the server carries the server's problem object."""
from __future__ import annotations

from api.bakes.schemas import Bake, Problem


class MeshbakeError(Exception):
    """Base of every error the client raises (besides OSError for a local file it cannot read)."""


class ProblemError(MeshbakeError):
    """The server answered with an error: `problem` is its RFC 9457 object (type, title, status, detail, and
    extra members such as field, errors, limit). `refused` is true for a 4xx: the request itself was at fault."""

    def __init__(self, problem: Problem, *, retry_after: float | None = None):
        super().__init__(f"{problem.title} ({problem.status}): {problem.detail}")
        self.problem = problem
        self.retry_after = retry_after

    @property
    def status(self) -> int:
        return self.problem.status

    @property
    def refused(self) -> bool:
        return 400 <= self.problem.status < 500


class Unreachable(MeshbakeError):
    """No answer from the server after every retry: it refused the connection, the connection broke, or it
    timed out. `__cause__` is the last httpx error."""


class BakeFailed(MeshbakeError):
    """The bake ended but not with success (failed or canceled). `bake` is its final state; `problem` is the
    job's error (None for a canceled bake)."""

    def __init__(self, bake: Bake):
        self.bake = bake
        self.problem: Problem | None = bake.error
        if bake.status == "canceled":
            message = f"bake {bake.id} was canceled"
        elif bake.error is not None:
            message = f"bake {bake.id} failed: {bake.error.title}: {bake.error.detail}"
        else:
            message = f"bake {bake.id} {bake.status}"
        super().__init__(message)
