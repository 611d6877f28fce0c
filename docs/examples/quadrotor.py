"""A planar quadrotor holding its position in gusty wind: the problem of docs/tutorial.md.

The vehicle (x horizontal, z up, pitch θ) starts at rest at the origin and must stay there while
a horizontal wind, a mean speed plus Ornstein-Uhlenbeck gusts, pushes on it through drag. A
cascaded PD controller turns position errors into a desired pitch and a thrust, and an inner PD
loop tracks the pitch. Position and velocity come from a noisy sensor whose rate is part of the
design: the estimate follows the measurements with bandwidth `sensor_rate` (per second), a
smooth stand-in for a sampled sensor, so that the gradient with respect to the rate exists. A
faster sensor lags less but lets more noise through, and costs power.

Design: position gains (kp, kd), attitude gains (kp, kd) and the sensor rate.
Exogenous: mean wind speed, gust noise, sensor noise and the vehicle's mass (the controller
assumes the nominal mass). Run it with `assay optimize docs/examples/quadrotor.py:make`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpyro.distributions as dist

import assay
from assay.cases import Case, SensitivityStudy

STEPS = 80  # 1.6 s at DT
DT = 0.02  # s
GRAVITY = 9.81  # m/s^2
NOMINAL_MASS = 0.5  # kg, what the controller assumes
INERTIA = 3e-3  # kg m^2, pitch inertia
DRAG = 0.15  # N per m/s of air speed
GUST_TIME = 0.3  # s, correlation time of the gusts
GUST_SPEED = 1.5  # m/s, standard deviation of the gusts
SENSOR_NOISE = (0.02, 0.02, 0.1, 0.1)  # m, m, m/s, m/s: std of (x, z, vx, vz) readings
MAX_THRUST = 3.0 * NOMINAL_MASS * GRAVITY  # N, what the rotors can give
THRUST_WEIGHT = 0.05  # cost per N^2 of thrust change between steps
TORQUE_WEIGHT = 1e-5  # cost per (rad/s^2)^2 of commanded pitch acceleration
RATE_PRICE = 2e-5  # cost per (1/s) of sensor rate: power and computing

# The values the sensitivity study holds fixed while the mean wind varies.
NOMINAL = {
    "gusts": jnp.zeros(STEPS),
    "sensor_noise": jnp.zeros((STEPS, 4)),
    "mass": NOMINAL_MASS,
}


def simulate(theta: dict[str, jax.Array], phi: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Fly STEPS steps; the trace holds the position error, thrust and pitch torque per step."""
    kp, kd = theta["position_gains"]
    kp_pitch, kd_pitch = theta["attitude_gains"]
    follow = 1.0 - jnp.exp(-theta["sensor_rate"] * DT)  # the estimate's step towards a reading
    decay = math.exp(-DT / GUST_TIME)
    mass = phi["mass"]

    def step(carry, noise):
        state, estimate, gust = carry  # state (x, z, θ, vx, vz, ω); estimate of (x, z, vx, vz)
        gust_noise, sensor_noise = noise
        x, z, pitch, vx, vz, rate = state
        # the sensor: a noisy reading, filtered with bandwidth `sensor_rate`
        reading = jnp.stack([x, z, vx, vz]) + jnp.asarray(SENSOR_NOISE) * sensor_noise
        estimate = estimate + follow * (reading - estimate)
        # the controller: position PD -> desired accelerations -> pitch and thrust; pitch PD
        ax = -kp * estimate[0] - kd * estimate[2]
        az = -kp * estimate[1] - kd * estimate[3]
        pitch_wanted = -ax / GRAVITY
        thrust = jnp.clip(NOMINAL_MASS * (GRAVITY + az) / jnp.cos(pitch), 0.0, MAX_THRUST)
        torque = INERTIA * (kp_pitch * (pitch_wanted - pitch) - kd_pitch * rate)
        # the wind: mean plus gusts, pushing through drag on the air speed
        gust = decay * gust + math.sqrt(1.0 - decay**2) * GUST_SPEED * gust_noise
        push = DRAG * (phi["wind_mean"] + gust - vx)
        # the vehicle, one semi-implicit Euler step
        vx = vx + DT * (-thrust * jnp.sin(pitch) + push) / mass
        vz = vz + DT * (thrust * jnp.cos(pitch) / mass - GRAVITY)
        rate = rate + DT * torque / INERTIA
        x, z, pitch = x + DT * vx, z + DT * vz, pitch + DT * rate
        state = jnp.stack([x, z, pitch, vx, vz, rate])
        return (state, estimate, gust), (jnp.hypot(x, z), thrust, torque)

    start = (jnp.zeros(6), jnp.zeros(4), jnp.zeros(()))
    noises = (phi["gusts"], phi["sensor_noise"])
    error, thrust, torque = jax.lax.scan(step, start, noises)[1]
    return {"error": error, "thrust": thrust, "torque": torque, "rate": theta["sensor_rate"]}


def cost(trace: dict[str, jax.Array]) -> jax.Array:
    """Mean squared position error, plus prices on control effort and on the sensor's rate."""
    thrust = THRUST_WEIGHT * jnp.mean(jnp.diff(trace["thrust"]) ** 2)
    torque = TORQUE_WEIGHT * jnp.mean((trace["torque"] / INERTIA) ** 2)
    return jnp.mean(trace["error"] ** 2) + thrust + torque + RATE_PRICE * trace["rate"]


def drift(trace: dict[str, jax.Array]) -> jax.Array:
    """The farthest the vehicle gets from its set point during the flight, m."""
    return jnp.max(trace["error"])


def make() -> assay.DesignProblem:
    """The hover problem, starting from soft position gains and a slow sensor."""
    return assay.DesignProblem(
        {
            "position_gains": jnp.array([2.0, 1.0]),
            "attitude_gains": jnp.array([100.0, 15.0]),
            "sensor_rate": jnp.array(5.0),
        },
        exogenous={
            "wind_mean": dist.Normal(2.0, 1.0),
            "gusts": dist.Normal(0.0, 1.0).expand([STEPS]).to_event(1),
            "sensor_noise": dist.Normal(0.0, 1.0).expand([STEPS, 4]).to_event(2),
            "mass": dist.Uniform(0.45, 0.6),
        },
        simulate=simulate,
        cost=cost,
        lower={
            "position_gains": jnp.array([0.5, 0.5]),
            "attitude_gains": jnp.array([10.0, 1.0]),
            "sensor_rate": jnp.array(2.0),
        },
        upper={
            "position_gains": jnp.array([30.0, 15.0]),
            "attitude_gains": jnp.array([600.0, 60.0]),
            "sensor_rate": jnp.array(50.0),
        },
        metrics={"drift": drift},
        name="planar quadrotor",
    )


CASE = Case(
    make,
    description="a planar quadrotor holding its position in gusty wind",
    certify_metric="drift",
    sensitivity=SensitivityStudy(vary=["wind_mean"], nominal=NOMINAL),
)
"""What `assay run docs/examples/quadrotor.py:make` certifies and studies besides the cost."""
