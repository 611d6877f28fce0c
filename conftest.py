"""Run JAX strictly everywhere pytest looks (tests and docstring examples)."""

import os
import tempfile

import jax

# The session's own cache on disk (assay._disk_cache), shared with the commands the tests run in
# subprocesses: a test never reads a user's cache, and never writes into it.
os.environ["ASSAY_CACHE_DIR"] = tempfile.mkdtemp(prefix="assay-test-cache-")

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_enable_x64", True)


import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402
import pytest  # noqa: E402

import assay  # noqa: E402


def _toy_problem():
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
    )


@pytest.fixture(scope="session")
def _doctest_certificate():
    problem = _toy_problem()
    return assay.certify(
        problem, problem.design, key=jax.random.key(0), blocks=20, block_size=10, holdout=5
    )


@pytest.fixture(autouse=True)
def _doctest_names(request, doctest_namespace, tmp_path):
    """Names every docstring example may use: the libraries, a small `toy_problem`, a
    `certificate` of it (made once, for examples that are items of doctest modules) and a
    `tmp_path` to write files into."""
    if isinstance(request.node, pytest.DoctestItem):
        doctest_namespace["certificate"] = request.getfixturevalue("_doctest_certificate")
    doctest_namespace.update(
        tmp_path=tmp_path,
        assay=assay,
        jax=jax,
        jnp=jnp,
        np=np,
        dist=dist,
        toy_problem=_toy_problem(),
    )
