"""A cache on disk for arrays that are costly to compute and depend only on their arguments and
on the code that computes them.

The calibration of the stated bound (`assay.certify.rules`) bootstraps 1,000 GEV fits per shape
on a grid; a certificate of few blocks needs many shapes, and a fresh process paid that again
every time (about 100 s for a certificate of 10 blocks here). Its results are kept here, one
`.npz` file an entry, under a name that carries a hash of the computing modules' source and of
the numerical libraries' versions, so that changed code never reads an old entry.

Where: the directory `ASSAY_CACHE_DIR` names; else `$XDG_CACHE_HOME/assay`, else
`~/.cache/assay`. `ASSAY_CACHE_DIR=""` turns the cache off. A cache that cannot be read or
written is passed over (the value is computed), never an error.
"""

from __future__ import annotations

import hashlib
import logging
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import jax
import numpy as np

from assay._io import atomic_write_npz

__all__ = ["CACHE_ENVIRONMENT", "cache_dir", "cached_array", "code_identity"]

logger = logging.getLogger(__name__)

CACHE_ENVIRONMENT = "ASSAY_CACHE_DIR"
"""The environment variable that names the cache's directory (empty: no cache)."""


def cache_dir() -> Path | None:
    """The cache's directory, or None when `ASSAY_CACHE_DIR` is set empty.

    Example:
        >>> cache_dir() is None or cache_dir().is_absolute()
        True
    """
    value = os.environ.get(CACHE_ENVIRONMENT)
    if value is not None:
        return Path(value) if value else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "assay"


def code_identity(*modules: ModuleType) -> str:
    """A hash of the modules' source files and of JAX's and NumPy's versions.

    Example:
        >>> import assay._io
        >>> len(code_identity(assay._io)) == 16 and code_identity(assay._io) != code_identity()
        True
    """
    digest = hashlib.sha256(f"jax {jax.__version__} numpy {np.__version__}".encode())
    for module in modules:
        digest.update(Path(str(module.__file__)).read_bytes())
    return digest.hexdigest()[:16]


def cached_array(
    name: str, compute: Callable[[], np.ndarray], *, directory: Path | None = None
) -> np.ndarray:
    """The array stored under `name`, or `compute()` stored there first.

    Args:
        name: a relative path (without suffix) that names the value completely: its arguments
            and the `code_identity` of what computes it.
        compute: makes the value when the cache does not hold it.
        directory: the cache's directory; None: `cache_dir()`.

    Example:
        >>> cached_array("demo/x", lambda: np.arange(3.0), directory=tmp_path).tolist()
        [0.0, 1.0, 2.0]
        >>> cached_array("demo/x", lambda: np.zeros(3), directory=tmp_path).tolist()  # read back
        [0.0, 1.0, 2.0]
    """
    directory = directory or cache_dir()
    if directory is None:
        return compute()
    path = directory / f"{name}.npz"
    try:
        with np.load(path) as stored:
            return np.asarray(stored["value"])
    except FileNotFoundError:
        pass
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
        logger.warning("the cache entry %s cannot be read (%s); computing it again", path, error)
    value = np.asarray(compute())
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_npz(path, value=value)
    except OSError as error:
        logger.debug("the cache entry %s cannot be written: %s", path, error)
    return value
