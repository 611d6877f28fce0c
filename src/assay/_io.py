"""Atomic file writes, shared by checkpoints, certificates, stores and runs.

Every file assay writes goes through `atomic_write_bytes`: a reader sees the old file or the new
one, never half of one; the new one is on disk (`fsync`) before it replaces the old; and it gets
the permissions of a file `open` creates, 0666 less the umask (0644 under the usual umask 022),
not the owner-only 0600 of a `tempfile.mkstemp` file.
"""

from __future__ import annotations

import io
import json
import os
import secrets
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` so that a reader sees the old file or the new one, never half.

    The data go to a new file beside `path`, which is synced to disk and then renamed over
    `path`; on any error the new file is removed and `path` is left as it was. The folder is
    made when missing.

    Example:
        >>> atomic_write_bytes(tmp_path / "notes" / "a.txt", b"first")
        >>> (tmp_path / "notes" / "a.txt").read_bytes()
        b'first'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    # O_EXCL: a new file of our own; the mode is 0o666 less the umask, applied by the system
    # (reading the umask would mean setting it, for every thread of the process).
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    handle = os.open(temporary, flags, 0o666)
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | os.PathLike[str], value: Any, *, indent: int | None = 2) -> None:
    """Write `value` as JSON (inf and NaN as Python's JSON writes them) and a newline, atomically.

    Args:
        path: the file.
        value: what `json.dumps` takes.
        indent: spaces per nesting level (None: one line).

    Example:
        >>> atomic_write_json(tmp_path / "a.json", {"bound": float("inf")}, indent=None)
        >>> (tmp_path / "a.json").read_text()
        '{"bound": Infinity}\\n'
    """
    text = json.dumps(value, indent=indent, allow_nan=True) + "\n"
    atomic_write_bytes(path, text.encode())


def atomic_write_npz(path: str | os.PathLike[str], **arrays: Any) -> None:
    """Write arrays as an uncompressed `.npz`, atomically.

    Example:
        >>> atomic_write_npz(tmp_path / "a.npz", x=np.arange(3.0))
        >>> np.load(tmp_path / "a.npz")["x"].tolist()
        [0.0, 1.0, 2.0]
    """
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())
