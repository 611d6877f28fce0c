"""The precision a certificate records is the precision that ran."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
import pytest

import assay


def _problem(design):
    return assay.DesignProblem(
        design,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta["gain"] * phi["a"],
        cost=lambda trace: trace,
    )


def test_a_float32_design_is_refused_in_double_precision():
    problem = _problem({"gain": jnp.array(1.0, dtype=jnp.float32)})
    with pytest.raises(ValueError, match="leaf gain is float32"):
        assay.certify(problem, problem.design, key=jax.random.key(0), blocks=10, block_size=5)


def test_single_precision_is_recorded_as_single():
    problem = _problem({"gain": jnp.array(1.0)})
    certificate = assay.certify(
        problem,
        problem.design,
        key=jax.random.key(0),
        blocks=10,
        block_size=5,
        holdout=0,
        precision="single",
    )
    assert certificate.provenance["precision"] == "single"


_WITHOUT_X64 = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpyro.distributions as dist
    import assay

    def make():
        return assay.DesignProblem(
            {"gain": jnp.array(1.0)},
            exogenous={"a": dist.Normal(0.0, 1.0)},
            simulate=lambda theta, phi: theta["gain"] * phi["a"],
            cost=lambda trace: trace,
        )

    problem = make()
    try:
        assay.certify(problem, problem.design, key=jax.random.key(0), blocks=10, block_size=5)
    except ValueError as error:
        print("REFUSED", error)
    single = assay.certify(
        problem, problem.design, key=jax.random.key(0), blocks=10, block_size=5, holdout=0,
        precision="single",
    )
    print("SINGLE", single.provenance["precision"])
    assay.enable_double_precision()
    problem = make()
    double = assay.certify(
        problem, problem.design, key=jax.random.key(0), blocks=10, block_size=5, holdout=0
    )
    print("DOUBLE", double.provenance["precision"], jnp.zeros(1).dtype)
    """
)


def test_without_64_bit_mode_double_is_refused_until_enabled():
    # JAX's 64-bit mode is process-wide and the test session runs with it on: a fresh
    # interpreter is what a user's script without it is.
    result = subprocess.run(
        [sys.executable, "-c", _WITHOUT_X64], capture_output=True, text=True, check=True
    )
    lines = result.stdout.splitlines()
    assert lines[0].startswith("REFUSED")
    assert "assay.enable_double_precision()" in lines[0]
    assert lines[1] == "SINGLE single"
    assert lines[2] == "DOUBLE double float64"
