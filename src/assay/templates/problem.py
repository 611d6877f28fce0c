"""A two-link arm reaching for a target it does not know exactly: a starter assay problem.

Written by `assay new`. Edit it into your own robot, then:

    assay optimize THIS_FILE.py:make --out runs/mine     # tune the design
    assay run THIS_FILE.py:make --out runs/mine          # tune, certify and report

The arm moves in a vertical-free plane (no gravity), with links of length 1 m, a 1 kg elbow
mass and a payload of uncertain mass at the hand. A Jacobian-transpose controller pulls the hand
towards the target, tau = J(q)^T kp (target - hand) - kd qdot. The design is the controller's two
gains; the exogenous parameters are the target, the payload mass and torque noise. Everything
below is plain JAX: `simulate` must be a pure function of (design, exogenous draw).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro.distributions as dist

import assay
from assay.cases import Case

PROBLEM_NAME = "two_link_arm"

# --- constants: the simulation's fixed numbers ---------------------------------------------------
STEPS = 60  # time steps; keep simulations short, certification runs millions of them
DT = 0.02  # seconds per step
LINK = 1.0  # length of each link, m
ELBOW_MASS = 1.0  # kg, a point mass at the elbow
ROTOR_INERTIA = 0.1  # kg m^2 per joint (motor and gearbox)
EFFORT_WEIGHT = 1e-3  # how much the cost dislikes torque


# --- the robot ------------------------------------------------------------------------------------
def hand(q: jax.Array) -> jax.Array:
    """Forward kinematics: the hand's (x, y) for joint angles q = (shoulder, elbow)."""
    return LINK * jnp.stack(
        [jnp.cos(q[0]) + jnp.cos(q[0] + q[1]), jnp.sin(q[0]) + jnp.sin(q[0] + q[1])]
    )


def acceleration(q: jax.Array, qdot: jax.Array, tau: jax.Array, payload: jax.Array) -> jax.Array:
    """Joint accelerations of the arm, M(q) qddot + c(q, qdot) = tau (point masses)."""
    m1, m2 = ELBOW_MASS, payload
    cos2, sin2 = jnp.cos(q[1]), jnp.sin(q[1])
    m11 = (m1 + m2) * LINK**2 + m2 * LINK**2 * (1.0 + 2.0 * cos2) + ROTOR_INERTIA
    m12 = m2 * LINK**2 * (1.0 + cos2)
    m22 = m2 * LINK**2 + ROTOR_INERTIA
    mass = jnp.array([[m11, m12], [m12, m22]])
    h = m2 * LINK**2 * sin2
    coriolis = jnp.stack([-h * (2.0 * qdot[0] * qdot[1] + qdot[1] ** 2), h * qdot[0] ** 2])
    return jnp.linalg.solve(mass, tau - coriolis)


# --- the simulator: design and one exogenous draw in, a trace out ---------------------------------
def simulate(theta: dict[str, jax.Array], phi: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Run the arm for STEPS steps; return the hand's distance to the target and the torques."""
    kp, kd = theta["gains"]
    target = phi["target"]
    jacobian = jax.jacobian(hand)

    def step(state, noise):  # one step of semi-implicit Euler; a scan, never a Python loop
        q, qdot = state
        tau = jacobian(q).T @ (kp * (target - hand(q))) - kd * qdot + noise
        qdot = qdot + DT * acceleration(q, qdot, tau, phi["payload"])
        q = q + DT * qdot
        return (q, qdot), (jnp.linalg.norm(target - hand(q)), tau)

    start = (jnp.array([0.3, 1.2]), jnp.zeros(2))
    distance, torque = jax.lax.scan(step, start, phi["torque_noise"])[1]
    return {"distance": distance, "torque": torque}


# --- what to minimize, and what else to certify ---------------------------------------------------
def cost(trace: dict[str, jax.Array]) -> jax.Array:
    """Mean squared distance to the target plus a small price on torque."""
    return jnp.mean(trace["distance"] ** 2) + EFFORT_WEIGHT * jnp.mean(trace["torque"] ** 2)


def final_error(trace: dict[str, jax.Array]) -> jax.Array:
    """Distance from the hand to the target at the last step, m."""
    return trace["distance"][-1]


# --- the factory that `assay ... THIS_FILE.py:make` calls -----------------------------------------
def make() -> assay.DesignProblem:
    """The reaching problem, starting from soft gains."""
    return assay.DesignProblem(
        {"gains": jnp.array([5.0, 1.0])},  # (kp, kd): any pytree of float arrays
        exogenous={  # each name is drawn independently; shapes are per simulation
            "target": dist.Normal(jnp.array([1.2, 0.8]), 0.1).to_event(1),
            "payload": dist.Uniform(0.2, 1.0),
            "torque_noise": dist.Normal(0.0, 0.3).expand([STEPS, 2]).to_event(2),
        },
        simulate=simulate,
        cost=cost,
        lower={"gains": jnp.array([0.0, 0.1])},
        upper={"gains": jnp.array([40.0, 6.0])},
        metrics={"final_error": final_error},
        name=PROBLEM_NAME,
    )


# --- the case: what the commands need to know besides the factory --------------------------------
CASE = Case(
    make,
    # The metric `assay run`, `assay certify` and `assay sensitivity` bound when no --metric is
    # given: here the worst final miss distance, in metres, rather than the cost. Name any metric
    # of `make()`'s problem ("cost" or a key of its `metrics`); left out, the cost is certified.
    certify_metric="final_error",
    # Names of the design's scalar entries, in flat order, for reports and printed designs
    # (left out, they are named by their place in the design: gains[0], gains[1]).
    design_names=["kp", "kd"],
    # Also possible: sensitivity=SensitivityStudy(vary=[...], nominal={...}), the study `assay
    # run` adds and `assay sensitivity` runs without --vary; figures=..., run_figure=... (see
    # `assay.cases.Case`).
)


if __name__ == "__main__":  # `python THIS_FILE.py` optimizes once, as a smoke test
    result = assay.optimize(make(), key=jax.random.key(0), samples=128)
    print(result.design["gains"], result.initial_mean, "->", result.mean, result.status)
