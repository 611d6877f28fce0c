"""The precision a certificate runs in: checked before any work and recorded as it ran.

JAX computes in float32 unless its 64-bit mode is on (`jax_enable_x64`), and the mode is a
process-wide setting that assay's library never changes behind a user's back. The `assay`
command turns it on when it starts; a script or a notebook calls `enable_double_precision()`
once, before building its problem. Asking for `precision="double"` while JAX runs 32-bit is
an error that says so, rather than a float32 certificate labelled "double".
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import numpy as np

Precision = Literal["double", "single"]
PRECISIONS: tuple[Precision, ...] = ("double", "single")


def enable_double_precision() -> None:
    """Turn on JAX's 64-bit mode for this process: what `precision="double"` needs.

    Call it at the start of a script or notebook, before building a problem, so that its
    design and constants are made in float64 (arrays made before keep their float32 dtype).
    The `assay` command does this itself.

    Example:
        >>> enable_double_precision()
        >>> jax.numpy.zeros(1).dtype
        dtype('float64')
    """
    jax.config.update("jax_enable_x64", True)


def running_precision() -> Precision:
    """`"double"` when JAX's 64-bit mode is on, else `"single"`: what JAX computes in now.

    Example:
        >>> running_precision()
        'double'
    """
    return "double" if jax.config.read("jax_enable_x64") else "single"


def check_precision(precision: Any, design: Any = None) -> Precision:
    """Check that `precision` is one assay knows and can run here, with the given design.

    Args:
        precision: `"double"` or `"single"`.
        design: the design pytree to be simulated (optional): in double precision its
            floating-point leaves must be float64, or the simulation would run in float32.

    Returns:
        `precision`.

    Raises:
        ValueError: an unknown precision, `"double"` while JAX runs 32-bit, or a design with
            float32 leaves for `"double"`; each message says what to do.

    Example:
        >>> check_precision("single")
        'single'
        >>> try:
        ...     check_precision("double", {"gain": np.float32(1.0)})
        ... except ValueError as error:
        ...     print(str(error)[:60])
        precision="double" but the design's leaf gain is float32: bu
    """
    if precision not in PRECISIONS:
        raise ValueError(
            f'precision must be "double" or "single" (float32 simulation), got {precision!r}'
        )
    if precision == "single":
        return precision
    if running_precision() != "double":
        raise ValueError(
            'precision="double" needs JAX\'s 64-bit mode, which is off in this process (JAX '
            "computes in float32 by default): call assay.enable_double_precision() at the start "
            'of your script, before building the problem, or pass precision="single" to '
            "certify in float32"
        )
    if design is not None:
        from assay.problem import path_name

        for path, leaf in jax.tree_util.tree_flatten_with_path(design)[0]:
            dtype = np.asarray(leaf).dtype if not hasattr(leaf, "dtype") else leaf.dtype
            if np.issubdtype(dtype, np.floating) and dtype != np.float64:
                raise ValueError(
                    f'precision="double" but the design\'s leaf {path_name(path) or "theta"} is '
                    f"{dtype}: build the design after assay.enable_double_precision() (arrays made "
                    'before it stay float32), or pass precision="single"'
                )
    return precision
