"""What every record assay writes says about where it came from: the versions of assay and its
numerical stack (`versions`) and the time it was written (`now`). Certificates, `optimize.json`
and a run's `summary.json` take both from here.
"""

from __future__ import annotations

import importlib.metadata
import platform
from datetime import UTC, datetime

__all__ = ["now", "versions"]

_PACKAGES = ("assay", "jax", "jaxlib", "numpyro", "scipy", "numpy")


def versions() -> dict[str, str]:
    """The installed versions of assay and the numerical stack, and Python's, for provenance.

    A package's version is its installed distribution's (`importlib.metadata`), `"unknown"`
    where it is not installed as a distribution.

    Example:
        >>> list(versions())
        ['assay', 'jax', 'jaxlib', 'numpyro', 'scipy', 'numpy', 'python']
    """
    found = {}
    for package in _PACKAGES:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            found[package] = "unknown"
    found["python"] = platform.python_version()
    return found


def now() -> str:
    """The current UTC time in ISO 8601, to the second.

    Example:
        >>> now().endswith("+00:00")
        True
    """
    return datetime.now(UTC).isoformat(timespec="seconds")
