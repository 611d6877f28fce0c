"""A one-gain toy problem: regulate a noisy first-order system to zero.

x_{t+1} = x_t + dt (-k x_t + w_t), with x_0 ~ N(1, 0.1^2) and w_t ~ N(0, 1). The cost trades the
mean squared state against control effort: J = mean_t x_t^2 + 0.1 mean_t (k x_t)^2. It runs in
seconds, so it serves the command line's tests and a first look at assay.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro.distributions as dist

from assay.cases import Case
from assay.problem import DesignProblem

STEPS = 20
DT = 0.1
CONTROL_WEIGHT = 0.1


def simulate(theta: jax.Array, phi: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The states x_1..x_T and controls u_0..u_{T-1} = -k x_t for gain `theta[0]`."""
    gain = theta[0]

    def step(x: jax.Array, noise: jax.Array) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        control = -gain * x
        x = x + DT * (control + noise)
        return x, (x, control)

    states, controls = jax.lax.scan(step, phi["initial_state"], phi["noise"])[1]
    return {"states": states, "controls": controls}


def cost(trace: dict[str, jax.Array]) -> jax.Array:
    """Mean squared state plus a penalty on the control effort."""
    return jnp.mean(trace["states"] ** 2) + CONTROL_WEIGHT * jnp.mean(trace["controls"] ** 2)


def problem() -> DesignProblem:
    """The toy problem with gain in [0, 10], starting at 0.5."""
    return DesignProblem(
        jnp.array([0.5]),
        exogenous={
            "initial_state": dist.Normal(1.0, 0.1),
            "noise": dist.Normal(0.0, 1.0).expand([STEPS]).to_event(1),
        },
        simulate=simulate,
        cost=cost,
        lower=jnp.array([0.0]),
        upper=jnp.array([10.0]),
        metrics={"peak": lambda trace: jnp.max(jnp.abs(trace["states"]))},
        name="toy",
    )


CASE = Case(
    problem,
    description="one feedback gain for a noisy first-order system (seconds to run)",
)
"""The toy case: the cost is certified, and there is no sensitivity study or figure of its own."""
