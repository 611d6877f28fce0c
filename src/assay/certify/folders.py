"""The default folder of a certificate that `assay certify` or `assay sensitivity` writes.

The folder is named after everything its stored blocks depend on, so that two different
certifications never share one and the same command finds its own blocks again to resume.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from assay._types import Design
from assay.fingerprint import design_hash
from assay.problem import DesignProblem

__all__ = ["certificate_folder"]


def certificate_folder(
    command: str,
    case: str,
    options: Mapping[str, Any],
    problem: DesignProblem,
    design: Design,
    *,
    metric: str,
    vary: Sequence[str] | None,
    seed: int,
    block_size: int,
    precision: str,
    spec: str | None = None,
) -> Path:
    """`runs/COMMAND-CASE-HASH`: the default folder of a certificate of `design`.

    HASH (8 hex digits) is of what the stored blocks depend on: the case (a file by its full
    path) and its options, the design (`assay.fingerprint.design_hash`), the metric, the
    varied names (`None`: every name of `problem` that is not frozen), the seed, the block size,
    the precision and the STL requirement `spec` (`--spec`), where one is given. CASE is the
    built-in case's name or the problem file's stem.

    Example:
        >>> from assay.cases import load_problem
        >>> problem = load_problem("toy")
        >>> folder = certificate_folder(
        ...     "certify", "toy", {}, problem, problem.design,
        ...     metric="cost", vary=None, seed=0, block_size=1000, precision="double",
        ... )
        >>> folder.parent.name, folder.name.startswith("certify-toy-"), len(folder.name)
        ('runs', True, 20)
    """
    path, separator, factory = case.rpartition(":")
    where = f"{Path(path).resolve()}:{factory}" if separator else case
    identity: dict[str, Any] = {
        "case": where,
        "options": dict(options),
        "design": design_hash(problem, design),
        "metric": metric,
        "vary": sorted(vary) if vary is not None else list(problem.varying),
        "seed": seed,
        "block_size": block_size,
        "precision": precision,
    }
    if spec is not None:
        identity["spec"] = spec
    text = json.dumps(identity, sort_keys=True, default=str)
    digest = hashlib.sha256(text.encode()).hexdigest()[:8]
    return Path("runs") / f"{command}-{Path(path or case).stem}-{digest}"
