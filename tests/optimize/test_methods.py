"""Optimizer methods as values, their names and shorthand options, and the typed status."""

import dataclasses
import json
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay.optimize import CONSTRAINED_METHODS, METHODS, Method, Minimization, Outcome, Status
from assay.optimize.choice import UNSET, choose_method


def constrained_problem(constraints):
    return assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"phi": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] + phi["phi"],
        cost=lambda x: (x - 1.0) ** 2,
        constraints=constraints,
    )


def same_run(first, second):
    assert np.array_equal(first.design, second.design)
    assert [dataclasses.replace(r, elapsed=0.0) for r in first.history] == [
        dataclasses.replace(r, elapsed=0.0) for r in second.history
    ]
    assert (first.status, first.message, first.method) == (
        second.status,
        second.message,
        second.method,
    )
    assert first.settings == second.settings


def test_the_names_the_command_line_takes():
    assert METHODS == ("L-BFGS-B", "SLSQP", "trust-constr", "adam", "cma-es+L-BFGS-B")
    assert CONSTRAINED_METHODS == ("SLSQP", "trust-constr")
    assert [choose_method(name) for name in METHODS] == [
        assay.LBFGSB(),
        assay.SLSQP(),
        assay.TrustConstr(),
        assay.Adam(),
        assay.CMAES(),
    ]


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("L-BFGS-B", assay.LBFGSB()),
        ("SLSQP", assay.SLSQP()),
        ("trust-constr", assay.TrustConstr()),
        ("adam", assay.Adam()),
    ],
)
def test_a_name_runs_its_method_with_the_defaults(rosenbrock, key, name, value):
    by_name = assay.optimize(rosenbrock(), key=key, samples=8, method=name, max_iterations=8)
    by_value = assay.optimize(rosenbrock(), key=key, samples=8, method=value, max_iterations=8)
    same_run(by_name, by_value)
    assert by_value.method == name and by_value.settings["method"] == name


@pytest.mark.parametrize(
    ("name", "options", "value"),
    [
        ("adam", {"learning_rate": 0.05, "resample": True}, assay.Adam(0.05, True)),
        ("L-BFGS-B", {"tolerance": 1e-3, "scale": None}, assay.LBFGSB(tolerance=1e-3, scale=None)),
        ("trust-constr", {"tolerance": 1e-6}, assay.TrustConstr(tolerance=1e-6)),
    ],
)
def test_shorthand_options_are_the_method_value(name, options, value):
    assert choose_method(name, **options) == value


def test_a_shorthand_run_is_the_method_value_run(rosenbrock, key):
    shorthand = assay.optimize(
        rosenbrock(), key=key, samples=8, method="adam", learning_rate=0.05, resample=True
    )
    value = assay.optimize(rosenbrock(), key=key, samples=8, method=assay.Adam(0.05, resample=True))
    same_run(shorthand, value)


def test_settings_record_what_they_recorded_before_methods_were_values(rosenbrock, key):
    # The format of `OptimizeResult.settings`, of the checkpoint's identity and of
    # optimize.json, keys in order: a checkpoint written before stays readable.
    common = {
        "gradient": "ad",
        "samples": 8,
        "variance_weight": 0.1,
        "risk": "mean + 0.1*variance",
        "key": [0, 0],
        "initial_design": [-1.2, 1.0],
        "max_iterations": 3,
        "precision": "double",
    }
    lbfgsb = assay.optimize(
        rosenbrock(), key=key, samples=8, max_iterations=3, tolerance=1e-3
    ).settings
    assert list(lbfgsb) == [
        "method",
        "gradient",
        "samples",
        "variance_weight",
        "risk",
        "resample",
        "learning_rate",
        "key",
        "initial_design",
        "max_iterations",
        "tolerance",
        "scale",
        "precision",
    ]
    assert lbfgsb == {
        **common,
        "method": "L-BFGS-B",
        "resample": False,
        "learning_rate": None,
        "tolerance": 1e-3,
        "scale": "auto",
    }
    adam = assay.optimize(
        rosenbrock(), key=key, samples=8, max_iterations=3, method=assay.Adam(0.05, True)
    ).settings
    assert list(adam) == list(lbfgsb)
    assert adam == {
        **common,
        "method": "adam",
        "resample": True,
        "learning_rate": 0.05,
        "tolerance": None,
        "scale": None,
    }


def test_a_checkpoint_of_a_name_resumes_with_its_value(rosenbrock, key, tmp_path):
    checkpoint = tmp_path / "run.npz"

    def interrupt(record):
        if record.iteration == 4:
            raise KeyboardInterrupt

    uninterrupted = assay.optimize(rosenbrock(), key=key, samples=8)
    stopped = assay.optimize(
        rosenbrock(), key=key, samples=8, checkpoint=checkpoint, callback=interrupt
    )
    assert stopped.status is Status.INTERRUPTED
    with pytest.raises(ValueError, match=r"another run \(different tolerance"):
        assay.optimize(
            rosenbrock(),
            key=key,
            samples=8,
            method=assay.LBFGSB(tolerance=1e-3),
            checkpoint=checkpoint,
        )
    resumed = assay.optimize(
        rosenbrock(), key=key, samples=8, method=assay.LBFGSB(), checkpoint=checkpoint
    )
    assert np.array_equal(resumed.design, uninterrupted.design)
    assert resumed.status is Status.CONVERGED and resumed.success


@pytest.mark.parametrize(
    ("method", "options", "message"),
    [
        (
            "L-BFGS-B",
            {"learning_rate": 0.05},
            r"learning_rate is an option of Adam, not of 'L-BFGS-B'; pass "
            r"method=Adam\(learning_rate=0\.05\) to run Adam, or leave learning_rate out",
        ),
        (
            "SLSQP",
            {"resample": True},
            r"resample is an option of Adam, not of 'SLSQP'; pass method=Adam\(resample=True\)",
        ),
        (
            "adam",
            {"tolerance": 1e-8},
            r"tolerance is an option of LBFGSB, SLSQP, TrustConstr and CMAES, not of 'adam'; pass "
            r"method=LBFGSB\(tolerance=1e-08\)",
        ),
        ("adam", {"scale": None}, r"scale is an option of LBFGSB, SLSQP, TrustConstr and CMAES"),
        (
            assay.LBFGSB(scale=None),
            {"tolerance": 1e-8},
            r"tolerance=1e-08 was given beside method=LBFGSB\(tolerance=None, scale=None\), "
            r"which holds its own options; pass method=LBFGSB\(tolerance=1e-08, scale=None\) "
            "instead",
        ),
        (
            assay.Adam(),
            {"scale": "auto"},
            r"scale is an option of LBFGSB, SLSQP, TrustConstr and CMAES, not of 'adam'",
        ),
        ("BFGS", {}, r"unknown method 'BFGS'; choose one of \['L-BFGS-B', 'SLSQP', "),
        (assay.LBFGSB, {}, r"got the class LBFGSB: pass method=LBFGSB\(\)"),
        (3, {}, r"method must be a method name .* or a method value .*, got 3"),
    ],
)
def test_an_option_the_method_does_not_take_is_an_error(rosenbrock, key, method, options, message):
    problem = rosenbrock()
    with pytest.raises(ValueError, match=message):
        assay.optimize(problem, key=key, samples=8, method=method, **options)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: assay.LBFGSB(scale="unit"), r"scale must be \"auto\" .* or None .*'unit'"),
        (lambda: assay.SLSQP(tolerance=-1.0), r"tolerance must be None .* > 0, got -1\.0"),
        (lambda: assay.TrustConstr(tolerance=float("nan")), "tolerance must be"),
        (lambda: assay.Adam(learning_rate=0.0), r"learning_rate must be .* > 0, got 0\.0"),
        (lambda: assay.Adam(learning_rate=True), "learning_rate must be"),
        (lambda: assay.Adam(resample="yes"), r"resample must be True .* or False .*'yes'"),
    ],
)
def test_a_bad_option_value_is_refused_when_the_method_is_made(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_a_shorthand_value_is_checked_by_its_method(rosenbrock, key):
    with pytest.raises(ValueError, match="scale must be"):
        assay.optimize(rosenbrock(), key=key, samples=8, scale="unit")


def test_methods_are_frozen_values():
    method = assay.Adam(learning_rate=0.05)
    with pytest.raises(dataclasses.FrozenInstanceError):
        method.learning_rate = 0.1  # type: ignore[misc]
    assert method == assay.Adam(0.05) and hash(method) == hash(assay.Adam(0.05))
    assert method != assay.Adam(0.05, resample=True)
    assert assay.SLSQP() != assay.TrustConstr()  # same options, another method
    assert repr(assay.LBFGSB()) == "LBFGSB(tolerance=None, scale='auto')"
    assert (assay.LBFGSB.constrained, assay.SLSQP.constrained) == (False, True)
    assert assay.Adam(resample=True).resamples and not assay.LBFGSB().resamples


def test_a_method_that_cannot_honour_constraints_is_refused(key):
    problem = constrained_problem(lambda theta: 0.5 - theta)
    for method in ("L-BFGS-B", assay.LBFGSB(), assay.Adam()):
        with pytest.raises(ValueError, match=r"cannot honour problem\.constraints; use one of"):
            assay.optimize(problem, key=key, samples=4, method=method)


def test_the_status_is_an_enum_that_reads_and_writes_as_its_value(rosenbrock, key):
    result = assay.optimize(rosenbrock(), key=key, samples=8, max_iterations=3)
    assert result.status is Status.MAX_ITERATIONS and not result.success
    assert result.status == "max_iterations" and f"{result.status}" == "max_iterations"
    assert json.loads(json.dumps({"status": result.status})) == {"status": "max_iterations"}
    assert [Status(s.value) for s in Status] == list(Status)
    assert [s.value for s in Status] == [
        "converged",
        "max_iterations",
        "stalled",
        "stopped",
        "interrupted",
        "failed",
    ]
    stopped = assay.optimize(rosenbrock(), key=key, samples=8, callback=lambda record: True)
    assert stopped.status is Status.STOPPED and stopped.iterations == 1


def test_a_line_search_that_fails_after_progress_is_stalled(key):
    # The gradient misses the ripple the cost has, so L-BFGS-B's line search fails once it is
    # near the minimum of the parabola: below the initial design's objective.
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"phi": dist.Normal(0.0, 0.1)},
        simulate=lambda theta, phi: theta[0] + phi["phi"],
        cost=lambda x: (x - 1.0) ** 2 + 0.05 * jax.lax.stop_gradient(jnp.sin(40 * x)),
    )
    result = assay.optimize(problem, key=key, samples=4)
    assert result.status is Status.STALLED, result.message
    assert result.message.startswith("ABNORMAL")
    assert result.objective < result.initial_objective and not result.success


def test_an_infeasible_problem_fails(key):
    problem = constrained_problem(lambda theta: jnp.array([theta[0] - 2.0, 1.0 - theta[0]]))
    result = assay.optimize(problem, key=key, samples=4, method=assay.SLSQP())
    assert result.status is Status.FAILED and not result.success
    assert "linesearch" in result.message


def test_adam_reports_its_steps_as_converged(rosenbrock, key):
    result = assay.optimize(
        rosenbrock(), key=key, samples=8, method=assay.Adam(0.01), max_iterations=4
    )
    assert result.status is Status.CONVERGED and result.success
    assert (result.iterations, result.message) == (4, "completed 4 Adam steps")


@dataclasses.dataclass(frozen=True)
class HalfSteps(Method):
    """A new back-end in a few lines: fixed steps of `rate` times the negative gradient."""

    rate: float = 0.5
    name: ClassVar[str] = "half-steps"

    def settings(self) -> dict[str, Any]:
        return {"rate": self.rate}

    def run(self, task: Minimization) -> Outcome:
        x = task.x0
        for _ in range(task.max_iterations):
            x = np.clip(x - self.rate * task.evaluator(x).gradient, task.lower, task.upper)
            if task.on_iteration(x):
                return Outcome(x, Status.STOPPED, "stopped")
        return Outcome(x, Status.MAX_ITERATIONS, f"{task.max_iterations} steps")


def test_a_method_of_ones_own_plugs_in(key):
    # J = (θ - 1)^2 with no noise: a step of 1/2 the gradient lands on θ = 1 at once.
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"phi": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0],
        cost=lambda x: (x - 1.0) ** 2,
    )
    result = assay.optimize(problem, key=key, samples=4, method=HalfSteps(), max_iterations=2)
    assert float(result.design[0]) == 1.0
    assert (result.status, result.message, result.method) == (
        Status.MAX_ITERATIONS,
        "2 steps",
        "half-steps",
    )
    assert result.settings["rate"] == 0.5 and list(result.settings)[-1] == "rate"
    assert result.settings["learning_rate"] is None and result.settings["scale"] is None
    with pytest.raises(ValueError, match=r"rate=0\.1 was given beside"):
        choose_method(HalfSteps(), rate=0.1, tolerance=UNSET)
