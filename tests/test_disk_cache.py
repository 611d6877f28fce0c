"""The cache on disk: a stored value is read back, a damaged entry is computed again, and the
calibration of the stated bound reads from it exactly what it would compute."""

import numpy as np

from assay import _disk_cache
from assay.certify import rules


def test_a_value_is_stored_once_and_a_damaged_entry_is_recomputed(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return np.arange(4.0)

    first = _disk_cache.cached_array("a/b", compute, directory=tmp_path)
    again = _disk_cache.cached_array("a/b", compute, directory=tmp_path)
    assert calls == [1] and np.array_equal(first, again)
    (tmp_path / "a" / "b.npz").write_bytes(b"not an npz")
    assert np.array_equal(_disk_cache.cached_array("a/b", compute, directory=tmp_path), first)
    assert calls == [1, 1]


def test_an_empty_setting_turns_the_cache_off(monkeypatch):
    monkeypatch.setenv(_disk_cache.CACHE_ENVIRONMENT, "")
    assert _disk_cache.cache_dir() is None
    monkeypatch.delenv(_disk_cache.CACHE_ENVIRONMENT)
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere")
    assert str(_disk_cache.cache_dir()) == "/somewhere/assay"


def test_calibration_read_from_the_cache_equals_the_computed_one(tmp_path, monkeypatch):
    monkeypatch.setenv(_disk_cache.CACHE_ENVIRONMENT, str(tmp_path))
    index, n = 12, 10
    computed = rules._bootstrap_roots(index, n, 0.97)
    rules._grid_roots.cache_clear()
    try:
        stored = rules._grid_roots(index, n, 0.97)  # computes and stores
        rules._grid_roots.cache_clear()
        read = rules._grid_roots(index, n, 0.97)  # a fresh process would read this
    finally:
        rules._grid_roots.cache_clear()
    entries = list(tmp_path.rglob("*.npz"))
    assert len(entries) == 1 and rules._calibration_identity() in str(entries[0])
    np.testing.assert_array_equal(stored, computed)
    np.testing.assert_array_equal(read, computed)
