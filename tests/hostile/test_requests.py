"""Requests that are wrong as HTTP rather than as meshes: wrong content types, broken or abusive multipart bodies,
hostile file names, and settings that are out of range or of the wrong type. Each is a 4xx problem+json whose detail
names the problem; the server stays whole."""
from __future__ import annotations

import json

import pytest

from . import tally
from .conftest import HIGH_OBJ, LOW_OBJ, SMALL
from .guards import api_outcome, contains, is_problem

FILES = {"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)}
B = "hostileboundary"


def multipart(*parts: bytes, boundary: str = B) -> bytes:
    return b"".join(b"--" + boundary.encode() + b"\r\n" + p + b"\r\n" for p in parts) + b"--" + boundary.encode() + b"--\r\n"


def part(name: str, data: bytes, filename: str | None = None, ctype: str | None = None) -> bytes:
    disp = f'Content-Disposition: form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
    head = disp + (f"\r\nContent-Type: {ctype}" if ctype else "")
    return head.encode() + b"\r\n\r\n" + data


GOOD = [part("low", LOW_OBJ, "low.obj"), part("high", HIGH_OBJ, "high.obj")]
MP = {"content-type": f"multipart/form-data; boundary={B}"}

RAW = [  # (what, headers, body, needles)
    ("json body", {"content-type": "application/json"}, b'{"low": "x", "high": "y"}', ["low"]),
    ("text body", {"content-type": "text/plain"}, b"low=x", ["low"]),
    ("urlencoded", {"content-type": "application/x-www-form-urlencoded"}, b"low=x&high=y", ["low"]),
    ("no content type", {}, b"\x00\x01", ["low"]),
    ("multipart without boundary", {"content-type": "multipart/form-data"}, multipart(*GOOD), []),
    ("multipart, wrong boundary", MP, multipart(*GOOD, boundary="other"), []),
    ("multipart truncated", MP, multipart(*GOOD)[:-40], []),
    ("multipart garbage", MP, b"--" + B.encode() + b"\r\n\x00\xff garbage", []),
    ("files as text fields", MP, multipart(part("low", LOW_OBJ), part("high", HIGH_OBJ)), ["low"]),
    ("settings as a file", MP, multipart(*GOOD, part("settings", b'{"size": 16}', "s.json")), ["settings"]),
    ("settings not UTF-8", MP, multipart(*GOOD, part("settings", b"\xff\xfe{")), []),
    ("two low parts", MP, multipart(*GOOD, part("low", LOW_OBJ, "again.obj"),
                                    part("settings", json.dumps(SMALL).encode())), None),
    ("1500 parts", MP, multipart(*GOOD, *[part(f"x{i}", b"1") for i in range(1500)]), []),
    ("1100 file parts", MP, multipart(*GOOD, *[part(f"f{i}", b"1", f"{i}.obj") for i in range(1100)]), []),
    ("header line of 100 KB", MP, multipart(part("low", LOW_OBJ, "l" * 100_000 + ".obj"), GOOD[1]), []),
    ("low part declared image/png", MP, multipart(part("low", LOW_OBJ, "low.obj", "image/png"), GOOD[1],
                                                  part("settings", json.dumps(SMALL).encode())), None),
]


@pytest.mark.parametrize("what, headers, body, needles", RAW, ids=[r[0] for r in RAW])
def test_malformed_requests(hclient, what, headers, body, needles):
    r = hclient.post("/v1/bakes", content=body, headers=headers)
    try:
        if needles is None:  # a part's declared type is not trusted either way: the bytes decide
            outcome, _, _ = api_outcome(hclient, r)
        else:
            assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
            b = is_problem(r)
            assert not contains(json.dumps(b), needles), (needles, b)
            outcome = f"{r.status_code}"
    except AssertionError:
        tally.failed("content-type")
        raise
    tally.record("content-type", outcome)


NAMES = ["../../etc/passwd.obj", "/etc/cron.d/x.obj", "C:\\Windows\\x.obj", "a\x00b.obj", "x" * 5000 + ".obj",
         "..", ".obj", "mesh.OBJ", "m\u202ejbo.exe", "\u4e2d\u6587.obj", "con.obj", " .obj", "low.obj.zip"]


@pytest.mark.parametrize("name", NAMES)
def test_hostile_file_names(hostile_server, hclient, name):
    """A client's file name is used for its extension and for display, never as a path."""
    r = hclient.post("/v1/bakes", files={"low": ("low.obj", LOW_OBJ), "high": (name, HIGH_OBJ)},
                     data={"settings": json.dumps({**SMALL, "seed": 3000 + NAMES.index(name)})})
    try:
        outcome, _, body = api_outcome(hclient, r)
        if outcome == "baked":
            shown = body["inputs"]["high"]["filename"]
            assert "/" not in shown and "\\" not in shown and "\x00" not in shown and len(shown) <= 200, shown
        assert not any(p.name in ("passwd.obj", "x.obj") for p in hostile_server.data.parent.rglob("*.obj"))
    except AssertionError:
        tally.failed("content-type")
        raise
    tally.record("file-names", outcome)


SETTINGS = [  # (settings text or value, needles)
    ('{"size": 0}', ["settings.size"]), ('{"size": 99999}', ["settings.size"]), ('{"size": -16}', ["settings.size"]),
    ('{"size": "16x"}', ["settings.size"]), ('{"size": [16]}', ["settings.size"]), ('{"size": [null, 16]}', ["settings.size"]),
    ('{"size": [true, 16]}', ["settings.size"]), ('{"size": 16.5}', ["settings.size"]), ('{"size": 1e400}', ["settings.size"]),
    ('{"size": 4096}', ["MESHBAKE_MAX_MAP_SIZE"]), ('{"samples": 3}', ["settings.samples"]),
    ('{"samples": 64}', ["MESHBAKE_MAX_SAMPLES"]), ('{"ao_rays": 100000}', ["settings.ao_rays"]),
    ('{"ao_rays": 512}', ["MESHBAKE_MAX_AO_RAYS"]), ('{"front": -1}', ["settings.front"]),
    ('{"front": Infinity}', ["settings.front", "finite"]), ('{"front": NaN}', ["settings.front"]),
    ('{"back": "inf"}', ["settings.back", "finite"]), ('{"ao_distance": 1e999}', ["settings.ao_distance"]),
    ('{"height_range": -Infinity}', ["settings.height_range"]), ('{"cage_offset": "1e400"}', ["settings.cage_offset"]),
    ('{"front": 0, "back": 0}', ["front + back"]), ('{"padding": 1e20}', ["settings.padding"]),
    ('{"padding": -1}', ["settings.padding"]), ('{"grid": 0}', ["settings.grid"]), ('{"grid": 5000}', ["settings.grid"]),
    ('{"seed": -1}', ["settings.seed"]), ('{"seed": 99999999999999999999}', ["settings.seed"]),
    ('{"maps": 5}', ["settings.maps"]), ('{"maps": null}', ["settings.maps"]), ('{"maps": [[1]]}', ["settings.maps"]),
    ('{"maps": []}', ["settings.maps"]), ('{"maps": "normal,bogus"}', ["bogus"]), ('{"space": "world"}', ["settings.space"]),
    ('{"space": 1}', ["settings.space"]), ('{"fill": "yes please"}', ["settings.fill"]), ('{"format": "tiff"}', ["settings.format"]),
    ('{"webhook_url": "file:///etc/passwd"}', ["settings.webhook_url"]), ('{"webhook_url": 5}', ["settings.webhook_url"]),
    ('{"bogus": 1}', ["settings.bogus"]), ('[]', ["JSON object"]), ('"size"', ["JSON object"]), ("null", ["JSON object"]),
    ("{not json", ["not valid JSON"]), ('{"a":' * 5000 + "1" + "}" * 5000, ["settings"]),
    ('{"size": 16, "size": "x"}', ["settings.size"]),
]


@pytest.mark.parametrize("text, needles", SETTINGS, ids=[s[0][:40] for s in SETTINGS])
def test_settings_out_of_range_or_of_the_wrong_type(hclient, text, needles):
    r = hclient.post("/v1/bakes", files=FILES, data={"settings": text})
    try:
        assert r.status_code in (413, 422), (r.status_code, r.text[:300])
        body = is_problem(r)
        assert not contains(json.dumps(body), needles), (needles, body)
    except AssertionError:
        tally.failed("settings")
        raise
    tally.record("settings", f"{r.status_code}")
