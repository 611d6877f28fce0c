"""Problems the optimizer's tests share."""

import jax.numpy as jnp
import numpyro.distributions as dist
import pytest

import assay


def _rosenbrock_problem():
    """A robust Rosenbrock valley: enough iterations to interrupt and resume."""
    return assay.DesignProblem(
        jnp.array([-1.2, 1.0]),
        exogenous={"phi": dist.Normal(0.0, 0.1)},
        simulate=lambda theta, phi: theta * (1.0 + phi["phi"]),
        cost=lambda x: (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2,
    )


@pytest.fixture
def rosenbrock():
    """Makes the Rosenbrock problem (a fresh value at each call, the same problem)."""
    return _rosenbrock_problem
