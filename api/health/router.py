"""/healthz (the process answers), /readyz (the store answers and a worker is warm), /metrics (Prometheus)."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Response
from starlette.concurrency import run_in_threadpool

from service.problems import problem

from ..deps import bearer, get_service
from ..problems import problem_response, responses

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the server answers")
def healthz():
    return {"status": "ok"}


@router.get("/readyz", summary="Readiness: the job store answers and at least one worker is warm (distributed "
                               "mode: the job store and the queue answer)",
            responses=responses(503))
async def readyz(svc=Depends(get_service)):
    state = await run_in_threadpool(svc.readiness)
    if state["ready"]:
        return {"status": "ready", **{k: state[k] for k in ("store", "queue", "workers") if k in state}}
    why = []
    if state["store"] != "ok":
        why.append(f"the job store does not answer ({state['store']})")
    if state.get("queue", "ok") != "ok":
        why.append(f"the queue does not answer ({state['queue']})")
    if "queue" not in state and state["workers"]["warm"] == 0:
        why.append(f"no worker is warm yet ({state['workers']['alive']} of {state['workers']['configured']} alive)")
    return problem_response(problem(503, "Not ready", "; ".join(why), slug="not-ready", store=state["store"],
                                    workers=state["workers"]), {"Retry-After": "2"})


@router.get("/metrics", summary="Prometheus metrics", dependencies=[Depends(bearer)],
            response_class=Response, responses={200: {"content": {"text/plain": {}}}})
async def metrics(svc=Depends(get_service)):
    body = await run_in_threadpool(svc.metrics.render)
    return Response(body, media_type=svc.metrics.CONTENT_TYPE)
