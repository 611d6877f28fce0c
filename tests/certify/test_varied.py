"""`varied_names`: which names a sensitivity certificate varies, and the norm it says it takes."""

import math

import jax.numpy as jnp
import numpyro.distributions as dist
import pytest

from assay.cases import SensitivityStudy, load_problem
from assay.certify.varied import SCALE_RATIO_LIMIT, name_scales, varied_names
from assay.pipeline import SettingError
from assay.problem import DesignProblem


def scales_problem(push_scale=5.0, extra=None):
    # mass: 0.2 / sqrt(12) = 0.0577; push: 5, 86.6x wider
    exogenous = {"mass": dist.Uniform(0.9, 1.1), "push": dist.Normal(0.0, push_scale)}
    return DesignProblem(
        jnp.array([1.0]),
        exogenous={**exogenous, **(extra or {})},
        simulate=lambda theta, phi: theta[0] * phi["push"] / phi["mass"],
        cost=lambda trace: trace**2,
        name="scales",
    )


def test_every_name_varies_by_default_and_the_norm_names_their_scales():
    chosen = varied_names(load_problem("toy"))
    assert chosen.vary is None and chosen.nominal is None and chosen.caution is None
    # toy's scales, 0.1 and 1, are 10x apart: at the limit, accepted
    assert chosen.norm == (
        "Euclidean over the entries of initial_state, noise, unweighted "
        "(scales: initial_state 0.1, noise 1)"
    )


def test_scales_are_the_rms_of_the_entries_standard_deviations():
    problem = scales_problem(extra={"pair": dist.Normal(0.0, jnp.array([3.0, 4.0])).to_event(1)})
    scales = name_scales(problem, ["mass", "pair"])
    assert scales["mass"] == pytest.approx(0.2 / math.sqrt(12))
    assert scales["pair"] == pytest.approx(math.sqrt((9 + 16) / 2))


def test_every_name_of_different_scales_is_refused_but_may_be_chosen():
    problem = scales_problem()
    with pytest.raises(ValueError) as error:
        varied_names(problem)
    assert "differ by 86.6x, more than 10x (mass 0.0577, push 5)" in str(error.value)
    assert "--vary mass,push" in str(error.value)
    for given in ("mass,push", ["mass", "push"], " push , mass"):
        chosen = varied_names(problem, given)
        assert sorted(chosen.vary) == ["mass", "push"]
        assert chosen.caution.startswith("the scales differ by 86.6x (names chosen by --vary)")
    # just within the limit: no caution
    at_limit = scales_problem(push_scale=SCALE_RATIO_LIMIT * 0.2 / math.sqrt(12))
    assert varied_names(at_limit).caution is None


def test_a_name_without_a_finite_scale_is_refused_by_default():
    problem = scales_problem(extra={"gust": dist.Cauchy(0.0, 1.0)})
    with pytest.raises(ValueError, match="the scale of one of them is unknown"):
        varied_names(problem)


def test_the_case_s_study_chooses_and_holds_the_others_at_its_nominal_values():
    study = SensitivityStudy(vary=["push", "mass"], nominal={"gust": 0.0})
    chosen = varied_names(scales_problem(), study=study)
    assert chosen.vary == ["push", "mass"] and chosen.nominal == {"gust": 0.0}
    assert "(names chosen by the case's sensitivity study)" in chosen.caution
    # given names win over the study's, which still holds the others
    chosen = varied_names(scales_problem(), "push", study)
    assert chosen.vary == ["push"] and chosen.nominal == {"gust": 0.0}
    assert chosen.norm == "Euclidean over the entries of push, unweighted (scales: push 5)"


@pytest.mark.parametrize(
    ("given", "reason"), [("nose", "unknown: ['nose']"), (" , ", "no name given"), ([], "no name")]
)
def test_names_that_are_not_exogenous_are_a_setting_error(given, reason):
    with pytest.raises(SettingError) as error:
        varied_names(load_problem("toy"), given)
    assert error.value.setting == "vary"
    assert "comma-separated exogenous names of toy: ['initial_state', 'noise']" in str(error.value)
    assert reason in str(error.value)
