"""S3 storage against an S3-compatible server on loopback (moto's ThreadedMotoServer): the same contract as the
local folder, keys under a prefix, and the errors a worker tells apart (missing: KeyError; no answer:
StorageUnavailable, which is retried)."""
import io
import secrets

import pytest

from service.storage import InvalidKey, Storage, StorageUnavailable, make_storage
from service.storage.s3 import S3Storage
from tests.api.server import free_port


@pytest.fixture(scope="module")
def endpoint():
    from moto.server import ThreadedMotoServer

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    yield f"http://127.0.0.1:{port}"
    server.stop()


@pytest.fixture
def bucket(endpoint, monkeypatch):
    import boto3

    for k, v in {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                 "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(k, v)
    name = "mbs-" + secrets.token_hex(5)
    boto3.client("s3", endpoint_url=endpoint).create_bucket(Bucket=name)
    return name


def test_put_get_open_exists_delete_list(endpoint, bucket):
    s = S3Storage(bucket, "farm/a", endpoint_url=endpoint)
    assert isinstance(s, Storage)
    assert s.put("sha256/ab/abc", b"hello") == 5
    assert s.put("results/k1/normal.png", io.BytesIO(b"png")) == 3
    s.put("results/k1/report.json", b"{}")
    s.put("results/k2/report.json", b"{}")
    assert s.get("sha256/ab/abc") == b"hello"
    with s.open("results/k1/normal.png") as f:
        assert f.read(2) == b"pn" and f.read() == b"g"
    assert s.exists("results/k1/report.json") and not s.exists("results/k3/report.json")
    assert s.size("sha256/ab/abc") == 5
    assert sorted(s.list("results/k1/")) == ["results/k1/normal.png", "results/k1/report.json"]
    assert sorted(s.list("results/")) == ["results/k1/normal.png", "results/k1/report.json", "results/k2/report.json"]
    s.delete("results/k1/normal.png")
    s.delete("results/k1/missing")  # absent: nothing
    assert sorted(s.list("results/k1/")) == ["results/k1/report.json"]
    with pytest.raises(KeyError):
        s.get("results/k1/normal.png")
    with pytest.raises(KeyError):
        s.size("nope")
    # Another prefix in the same bucket sees none of it.
    assert list(S3Storage(bucket, "farm/b", endpoint_url=endpoint).list("")) == []


def test_a_large_stream_is_stored_whole(endpoint, bucket):
    s = S3Storage(bucket, endpoint_url=endpoint)
    data = secrets.token_bytes(3 << 20)
    assert s.put("sha256/cd/big", io.BufferedReader(io.BytesIO(data))) == len(data)
    with s.open("sha256/cd/big") as f:
        out = b"".join(iter(lambda: f.read(1 << 20), b""))
    assert out == data


@pytest.mark.parametrize("key", ["", "/etc/passwd", "../x", "a/../../x", "a//b", "a/./b", "a\\b", "a/b/"])
def test_unsafe_keys_are_refused(endpoint, bucket, key):
    with pytest.raises(InvalidKey):
        S3Storage(bucket, endpoint_url=endpoint).put(key, b"x")


def test_an_unreachable_endpoint_is_storage_unavailable(monkeypatch):
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "testing")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "testing")
    s = S3Storage("nowhere", endpoint_url=f"http://127.0.0.1:{free_port()}", region="us-east-1",
                  connect_timeout=1, retries=1)
    for call in (lambda: s.put("a/b", b"x"), lambda: s.open("a/b"), lambda: s.exists("a/b"),
                 lambda: list(s.list("a/"))):
        with pytest.raises(StorageUnavailable):
            call()
    assert issubclass(StorageUnavailable, OSError)


def test_make_storage_reads_the_url(tmp_path, endpoint, bucket):
    from service.config import ServiceConfig
    from service.storage import LocalStorage

    s = make_storage(ServiceConfig(storage=f"s3://{bucket}/x/y", s3_endpoint_url=endpoint))
    assert isinstance(s, S3Storage) and (s.bucket, s.prefix) == (bucket, "x/y/")
    local = make_storage(ServiceConfig(storage=str(tmp_path / "shared")))
    assert isinstance(local, LocalStorage) and local.root == (tmp_path / "shared").resolve()
    assert make_storage(ServiceConfig(data=tmp_path / "d")).root == (tmp_path / "d").resolve()
    assert make_storage(ServiceConfig(storage="", data=tmp_path / "d")).root == (tmp_path / "d").resolve()
