"""Local storage: atomic writes, keys confined to the root, listing by prefix."""
import io

import pytest

from service.storage import InvalidKey, LocalStorage, Storage


def test_put_get_open_exists_delete_list(tmp_path):
    s = LocalStorage(tmp_path)
    assert isinstance(s, Storage)
    assert s.put("sha256/ab/abc", b"hello") == 5
    assert s.put("results/k1/normal.png", io.BytesIO(b"png")) == 3
    s.put("results/k1/report.json", b"{}")
    s.put("results/k2/report.json", b"{}")
    assert s.get("sha256/ab/abc") == b"hello"
    with s.open("results/k1/normal.png") as f:
        assert f.read() == b"png"
    assert s.exists("results/k1/report.json") and not s.exists("results/k3/report.json")
    assert s.size("sha256/ab/abc") == 5
    assert sorted(s.list("results/k1/")) == ["results/k1/normal.png", "results/k1/report.json"]
    assert sorted(s.list("results/")) == ["results/k1/normal.png", "results/k1/report.json", "results/k2/report.json"]
    s.delete("results/k1/normal.png")
    s.delete("results/k1/report.json")
    s.delete("results/k1/missing")  # absent: nothing
    assert list(s.list("results/k1/")) == []
    assert not (tmp_path / "results" / "k1").exists()  # empty folders pruned
    with pytest.raises(KeyError):
        s.get("results/k1/normal.png")
    with pytest.raises(KeyError):
        s.open("nope")


@pytest.mark.parametrize("key", ["", "/etc/passwd", "../x", "a/../../x", "a//b", "a/./b", ".tmp/x", "a\\b", "a/b/"])
def test_unsafe_keys_are_refused(tmp_path, key):
    with pytest.raises(InvalidKey):
        LocalStorage(tmp_path).put(key, b"x")


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    s = LocalStorage(tmp_path)
    s.put("results/k/normal.png", b"old")

    class Broken(io.RawIOBase):
        def __init__(self):
            self.n = 0

        def readable(self):
            return True

        def readinto(self, b):
            self.n += 1
            if self.n > 2:
                raise OSError("disk went away")
            b[:4] = b"new!"
            return 4

    with pytest.raises(OSError):
        s.put("results/k/normal.png", io.BufferedReader(Broken()))
    assert s.get("results/k/normal.png") == b"old"  # the reader never saw a half-written file
    assert list((tmp_path / ".tmp").iterdir()) == []
