"""docker/compose.yaml, checked without a Docker engine: valid against the Compose Specification's JSON schema
(vendored in docker/schema), and the deployment the README describes."""
import json
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
SCHEMA = ROOT / "docker" / "schema" / "compose-spec.json"
JOBS = {"minio-bucket"}  # one-shot services: they run to completion


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def validator():
    import jsonschema

    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_valid_against_the_compose_spec(compose, validator):
    errors = sorted(validator.iter_errors(compose), key=lambda e: e.json_path)
    assert not errors, "\n".join(f"{e.json_path}: {e.message}" for e in errors)


def test_the_schema_catches_mistakes(compose, validator):
    """The check can fail: a misspelt key and a bad condition are both refused."""
    import copy

    bad = copy.deepcopy(compose)
    bad["services"]["api"]["helthcheck"] = bad["services"]["api"].pop("healthcheck")
    assert list(validator.iter_errors(bad))
    bad = copy.deepcopy(compose)
    bad["services"]["worker"]["depends_on"]["redis"]["condition"] = "service_ready"
    assert list(validator.iter_errors(bad))


def test_services_and_profiles(compose):
    services = compose["services"]
    assert {"api", "worker", "redis", "postgres", "minio", "embedded"} <= services.keys()
    for name in ("api", "worker", "redis", "postgres"):
        assert "profiles" not in services[name], f"{name} belongs to the default stack"
    assert services["minio"]["profiles"] == ["minio"]
    assert "embedded" in services["embedded"]["profiles"]


def test_every_long_running_service_has_a_healthcheck(compose):
    for name, service in compose["services"].items():
        if name in JOBS:
            continue
        check = service.get("healthcheck")
        assert check and check.get("test") and not check.get("disable"), name


def test_dependencies_wait_for_health(compose):
    services = compose["services"]
    for name in ("api", "worker"):
        deps = services[name]["depends_on"]
        assert deps["postgres"]["condition"] == "service_healthy"
        assert deps["redis"]["condition"] == "service_healthy"
        for dep, how in deps.items():
            assert dep in services, (name, dep)
            if dep in JOBS:
                assert how["condition"] == "service_completed_successfully"
            else:
                assert how["condition"] == "service_healthy", (name, dep)
            if "profiles" in services[dep]:
                assert how.get("required") is False, f"{name} must start without the {dep} profile"
    assert "depends_on" not in services["embedded"]  # the API alone


def test_named_volumes(compose):
    declared = set(compose["volumes"])
    for name, service in compose["services"].items():
        for volume in service.get("volumes", []):
            source = volume.split(":")[0] if isinstance(volume, str) else volume["source"]
            assert not source.startswith((".", "/", "~")), f"{name}: {volume} is a host path, not a named volume"
            assert source in declared, (name, source)
    for name in ("redis", "postgres"):
        assert compose["services"][name].get("volumes"), f"{name} keeps its data in a named volume"


def test_worker_scales(compose):
    worker = compose["services"]["worker"]
    for key in ("container_name", "ports", "hostname"):
        assert key not in worker, f"worker sets {key}: `--scale worker=N` would clash"
    assert worker["command"][:2] == ["meshbake", "worker"]
    assert compose["services"]["api"]["command"][:2] == ["meshbake", "serve"]


def test_distributed_configuration(compose):
    api, worker = compose["services"]["api"], compose["services"]["worker"]
    assert api["environment"] == worker["environment"]
    env = api["environment"]
    assert env["MESHBAKE_QUEUE"].startswith("redis://redis:")
    assert env["MESHBAKE_DATABASE_URL"].startswith("postgresql://")
    assert "MESHBAKE_STORAGE" in env
    # No literal secret: each comes from the environment (docker/.env), never from this file.
    for service in compose["services"].values():
        environment = service.get("environment", {})
        for name, value in (environment.items() if isinstance(environment, dict) else []):
            if re.search(r"(PASSWORD|SECRET|_KEYS?$)", name):
                assert str(value).startswith("${"), (name, value)
    assert "${POSTGRES_PASSWORD" in env["MESHBAKE_DATABASE_URL"]


def test_builds_the_dockerfile(compose):
    for name in ("api", "worker", "embedded"):
        build = compose["services"][name]["build"]
        assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == ROOT / "docker" / "Dockerfile"


def test_vendored_schema_is_the_recorded_one():
    import hashlib

    readme = (SCHEMA.parent / "README.md").read_text()
    assert hashlib.sha256(SCHEMA.read_bytes()).hexdigest() in readme
