"""Schemathesis against the service's own OpenAPI document: generated requests (valid and not) to every operation,
with a key; no response is a 5xx, and every response matches its documented status, content type and schema.
The server has no workers (jobs stay queued), so generated bakes cost nothing; its queue limit then answers 429,
which is documented."""
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import (content_type_conformance, not_a_server_error, response_schema_conformance,
                                 status_code_conformance)

from tests.api.conftest import LIMITS
from tests.api.server import Server

from . import tally
from .conftest import KEYS

AUTH = {"Authorization": f"Bearer {KEYS[0]}"}
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def schema_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("schemathesis") / "data", workers=0,
               env={**LIMITS, "MESHBAKE_API_KEYS": ",".join(KEYS), "MESHBAKE_MAX_QUEUED_PER_KEY": "40"})
    s.start(wait_ready=False)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api_schema(schema_server):
    return schemathesis.openapi.from_url(schema_server.url + "/openapi.json", headers=AUTH)


def operations(schema):
    out = []
    for result in schema.get_all_operations():
        op = result.ok() if hasattr(result, "ok") else result
        out.append(op)
    return out


def test_openapi_operations(api_schema):
    """Each operation in turn, by hypothesis over schemathesis's strategy for it (its pytest plugin is not used:
    it does not run under this pytest)."""
    from hypothesis import given

    ops = operations(api_schema)
    assert len(ops) >= 8, [o.label for o in ops]
    problems = []
    for op in ops:
        @given(case=op.as_strategy())
        @settings(max_examples=25, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
        def run(case):
            response = case.call(headers=AUTH, timeout=30)
            # /readyz answers its documented 503 while no worker is warm (this server has none by design)
            checks = CHECKS[1:] if op.path == "/readyz" else CHECKS
            case.validate_response(response, checks=checks)
            tally.record("schemathesis", f"{response.status_code // 100}xx")

        try:
            run()
        except (Exception, BaseExceptionGroup) as exc:  # collect every operation's first failure, then fail once
            tally.failed("schemathesis")
            problems.append(f"{op.label}: {type(exc).__name__}: {str(exc)[:1500]}")
    assert not problems, "\n\n".join(problems)
