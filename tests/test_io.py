"""Atomic writes: the old file or the new one, synced before the rename, an ordinary mode."""

import json
import os
import stat

import numpy as np
import pytest

from assay import _io


def _write_under_umask(path, umask):
    before = os.umask(umask)
    try:
        _io.atomic_write_bytes(path, b"data")
    finally:
        os.umask(before)
    return stat.S_IMODE(path.stat().st_mode)


def test_the_mode_is_that_of_an_ordinary_file(tmp_path):
    # 0o666 less the umask, as `open` makes a file: not mkstemp's owner-only 0600.
    assert _write_under_umask(tmp_path / "a", 0o022) == 0o644
    assert _write_under_umask(tmp_path / "b", 0o002) == 0o664
    assert _write_under_umask(tmp_path / "c", 0o077) == 0o600


def test_the_data_are_synced_before_the_rename(tmp_path, monkeypatch):
    if not os.path.isdir("/proc/self/fd"):
        pytest.skip("needs /proc to name a file descriptor's file")
    events = []
    fsync, replace = os.fsync, os.replace

    def synced(descriptor):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{descriptor}")))
        fsync(descriptor)

    def renamed(source, target):
        events.append(("replace", str(source)))
        replace(source, target)

    monkeypatch.setattr(os, "fsync", synced)
    monkeypatch.setattr(os, "replace", renamed)
    _io.atomic_write_bytes(tmp_path / "a.txt", b"new")
    assert [event for event, _ in events] == ["fsync", "replace"]
    assert events[0][1] == events[1][1]  # the file synced is the one renamed
    assert (tmp_path / "a.txt").read_bytes() == b"new"


def test_a_failed_write_leaves_the_old_file_and_nothing_else(tmp_path, monkeypatch):
    path = tmp_path / "a.txt"
    _io.atomic_write_bytes(path, b"old")

    def broken(source, target):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        _io.atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_json_and_npz(tmp_path):
    _io.atomic_write_json(tmp_path / "a.json", {"x": [1.5, float("inf")]}, indent=1)
    text = (tmp_path / "a.json").read_text()
    assert text == '{\n "x": [\n  1.5,\n  Infinity\n ]\n}\n'
    assert json.loads(text) == {"x": [1.5, float("inf")]}
    _io.atomic_write_npz(tmp_path / "a.npz", x=np.arange(3.0))
    with np.load(tmp_path / "a.npz") as stored:
        np.testing.assert_array_equal(stored["x"], np.arange(3.0))
