"""Run JAX strictly everywhere pytest looks (tests and docstring examples)."""

import jax

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_enable_x64", True)


import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402
import pytest  # noqa: E402

import assay  # noqa: E402


@pytest.fixture(autouse=True)
def _doctest_names(doctest_namespace):
    """Names every docstring example may use: the libraries and a small `toy_problem`."""
    doctest_namespace.update(
        assay=assay,
        jax=jax,
        jnp=jnp,
        np=np,
        dist=dist,
        toy_problem=assay.DesignProblem(
            jnp.array([1.0]),
            exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
            simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
            cost=lambda trace: trace,
        ),
    )
