"""assay.stl: the formula values, the text syntax and the robustness semantics, exact and smooth,
checked by hand on each operator and against a direct (loop-per-time-point) reference."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.special import logsumexp

from assay.stl import (
    Always,
    And,
    Eventually,
    Interval,
    Not,
    Or,
    Predicate,
    Until,
    always,
    eventually,
    implies,
    parse,
    robustness,
    signal,
    smooth_error_bound,
    until,
)
from assay.stl.robustness import _sliding

x, y, z = signal("x") > 0, signal("y") > 0, signal("z") > 0


def rho(text_or_formula, dt=1.0, smooth=None, **signals):
    formula = parse(text_or_formula) if isinstance(text_or_formula, str) else text_or_formula
    trace = {name: jnp.asarray(values, dtype=float) for name, values in signals.items()}
    return float(robustness(formula, trace, dt, smooth=smooth))


# ---------------------------------------------------------------------------------------------
# A direct reference: the definitions, one time point at a time.


def _steps(value, dt):
    return round(value / dt)


def reference(formula, signals, dt, tau=None):
    """The robustness at t = 0 from the definitions (numpy, a loop per time point)."""
    samples = len(next(iter(signals.values())))

    def smin(values):
        values = np.asarray(values, float)
        return values.min() if tau is None else -tau * logsumexp(-values / tau)

    def smax(values):
        values = np.asarray(values, float)
        return values.max() if tau is None else tau * logsumexp(values / tau)

    def window(node, t):
        start = t + _steps(node.interval.start, dt)
        end = samples - 1 if node.interval.end is None else t + _steps(node.interval.end, dt)
        assert start <= end <= samples - 1, "the reference never pads"
        return range(start, end + 1)

    def value(node, t):
        if isinstance(node, Predicate):
            sample = signals[node.signal][t]
            return sample - node.threshold if node.op[0] == ">" else node.threshold - sample
        if isinstance(node, Not):
            return -value(node.child, t)
        if isinstance(node, And):
            return smin([value(c, t) for c in node.children])
        if isinstance(node, Or):
            return smax([value(c, t) for c in node.children])
        if isinstance(node, Always):
            return smin([value(node.child, s) for s in window(node, t)])
        if isinstance(node, Eventually):
            return smax([value(node.child, s) for s in window(node, t)])
        assert isinstance(node, Until)
        return smax(
            [
                smin([value(node.right, s)] + [value(node.left, u) for u in range(t, s)])
                for s in window(node, t)
            ]
        )

    return value(formula, 0)


def random_formula(rng, depth, dt, inside_unbounded=False, names=("x", "y", "z")):
    """A random formula whose windows fit a long enough trace: under an unbounded operator
    only [0, 0] windows and unbounded ones from 0."""
    kind = "pred" if depth == 0 else rng.choice(["pred", "not", "and", "or", "G", "F", "U"])
    if kind == "pred":
        name = str(rng.choice(names))
        return Predicate(name, str(rng.choice([">", ">=", "<", "<="])), float(rng.normal()))
    below = depth - 1
    if kind == "not":
        return Not(random_formula(rng, below, dt, inside_unbounded, names))
    if kind in ("and", "or"):
        children = tuple(
            random_formula(rng, below, dt, inside_unbounded, names)
            for _ in range(rng.integers(2, 4))
        )
        return And(children) if kind == "and" else Or(children)
    if rng.random() < 0.3:
        start = 0 if inside_unbounded else int(rng.choice([0, 0, 1, 2]))
        interval, inside = Interval(start * dt, None), True
    elif inside_unbounded:
        interval, inside = Interval(0.0, 0.0), True
    else:
        start = int(rng.integers(0, 3))
        interval, inside = Interval(start * dt, (start + int(rng.integers(0, 4))) * dt), False
    child = random_formula(rng, below, dt, inside, names)
    if kind == "G":
        return Always(child, interval)
    if kind == "F":
        return Eventually(child, interval)
    return Until(child, random_formula(rng, below, dt, inside, names), interval)


def samples_needed(formula, dt, length=1):
    """The samples a random_formula needs outside its unbounded operators."""
    if isinstance(formula, Predicate):
        return length
    if isinstance(formula, Always | Eventually | Until):
        start, end = formula.interval.start, formula.interval.end
        if end is None:
            return length + _steps(start, dt)
        length += _steps(end, dt)
    return max(samples_needed(child, dt, length) for child in formula.children_of())


SAMPLES = 16  # enough for any random_formula of depth 3 at any dt; one length keeps the
# shapes few, so that JAX compiles each operation for few shapes.


def random_case(rng, dt=0.5, depth=3):
    formula = random_formula(rng, depth, dt)
    assert samples_needed(formula, dt) <= SAMPLES
    signals = {name: rng.normal(size=SAMPLES) for name in ("x", "y", "z")}
    return formula, signals


# ---------------------------------------------------------------------------------------------
# The formula values and the builders.


def test_builders_make_predicates_with_every_comparison():
    assert (signal("x") > 0.2) == Predicate("x", ">", 0.2)
    assert (signal("x") >= 1) == Predicate("x", ">=", 1.0)
    assert (signal("x") < -1) == Predicate("x", "<", -1.0)
    assert (signal("x") <= np.float64(2.5)) == Predicate("x", "<=", 2.5)
    # Reflected: Python turns 0.2 < x into x > 0.2.
    assert (0.2 < signal("x")) == Predicate("x", ">", 0.2)  # noqa: SIM300
    assert (0.2 >= signal("x")) == Predicate("x", "<=", 0.2)  # noqa: SIM300


@pytest.mark.parametrize("other", ["1", jnp.array(1.0), None, True, signal("y")])
def test_a_signal_compares_only_with_a_real_number(other):
    with pytest.raises(TypeError, match="compares a signal with a real number"):
        signal("x") > other  # noqa: B015


@pytest.mark.parametrize("threshold", [math.inf, math.nan])
def test_a_threshold_is_finite(threshold):
    with pytest.raises(ValueError, match="must be finite"):
        signal("x") > threshold  # noqa: B015


@pytest.mark.parametrize("name", ["1x", "x-y", "", "G", "F", "U", 3])
def test_a_signal_name_is_an_identifier_other_than_an_operator(name):
    with pytest.raises(ValueError, match=r"identifier|operator of the text syntax"):
        signal(name)


def test_boolean_operators_flatten_and_compare_by_value():
    assert (x & y & z) == And((x, y, z)) == x & (y & z)
    assert (x | y | z) == Or((x, y, z))
    assert ~x == Not(x)
    assert implies(x, y) == Or((Not(x), y))
    assert hash(x & y) == hash(And((x, y)))
    assert len({x & y, And((x, y)), x | y}) == 2
    with pytest.raises(ValueError, match="at least two children"):
        And((x,))
    with pytest.raises(ValueError, match="combines formulas"):
        x & 1


def test_a_formula_has_no_truth_value():
    with pytest.raises(TypeError, match="combine formulas with &"):
        x and y  # noqa: B018
    with pytest.raises(TypeError, match="no truth value"):
        0 < signal("x") < 1  # noqa: B015


def test_temporal_builders():
    assert always[0, 3](x) == Always(x, Interval(0, 3))
    assert eventually[1, 2.5](x) == Eventually(x, Interval(1, 2.5))
    assert until[0, 5](x, y) == Until(x, y, Interval(0, 5))
    assert always(x) == Always(x, Interval(0, None)) == always[0, None](x)
    assert eventually[2, None](x).interval == Interval(2.0, None)
    assert until(x, y) == Until(x, y)
    with pytest.raises(ValueError, match=r"always\[start, end\]"):
        always[3]
    with pytest.raises(ValueError, match="until takes 2 formula"):
        until[0, 1](x)


@pytest.mark.parametrize(
    ("start", "end", "message"),
    [
        (-1, 2, "start must be >= 0"),
        (3, 2, "end must be >= its start"),
        (0, math.inf, "must be finite"),
        (math.nan, 1, "must be finite"),
        ("0", 1, "must be a real number"),
    ],
)
def test_interval_checks(start, end, message):
    with pytest.raises(ValueError, match=message):
        Interval(start, end)


def test_signals_horizon_temporal():
    phi = always[0, 3](x) & eventually[1, 2](always[0, 4](y) | z)
    assert phi.signals == {"x", "y", "z"}
    assert phi.horizon == 6.0
    assert phi.temporal and not (x & ~y).temporal
    assert (x & ~y).horizon == 0.0
    assert until[0, 2](always[0, 1](x), eventually[0, 3](y)).horizon == 5.0
    assert always(x).horizon is None
    assert (always[0, 1](x) | eventually(y)).horizon is None


# ---------------------------------------------------------------------------------------------
# The text syntax.


def test_the_example_of_the_issue_parses():
    phi = parse("G[0,3](clearance > 0.2) & F[0,6](goal_distance < 0.1)")
    assert phi == always[0, 3](signal("clearance") > 0.2) & eventually[0, 6](
        signal("goal_distance") < 0.1
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x > 0 | y > 0 & z > 0", x | (y & z)),
        ("x > 0 & y > 0 | z > 0", (x & y) | z),
        ("!x > 0 & y > 0", ~x & y),
        ("x > 0 U y > 0 & z > 0", until(x, y) & z),
        ("x > 0 | y > 0 U z > 0", x | until(y, z)),
        ("G x > 0 U y > 0", until(always(x), y)),
        ("G F x > 0", always(eventually(x))),
        ("!G[0,1] x > 0", ~always[0, 1](x)),
        ("x > 0 U y > 0 U z > 0", until(x, until(y, z))),
        ("x > 0 -> y > 0 -> z > 0", implies(x, implies(y, z))),
        ("x > 0 | y > 0 -> z > 0", implies(x | y, z)),
        ("x > 0 -> y > 0 | z > 0", implies(x, y | z)),
        ("(x > 0 -> y > 0) & z > 0", implies(x, y) & z),
        ("(x > 0 | y > 0) & z > 0", (x | y) & z),
        ("0 < x", x),
        ("-1.5e-3 >= x", signal("x") <= -1.5e-3),
        ("x>+2E2", signal("x") > 200),
        ("x>-.5", signal("x") > -0.5),
        ("x->y>0", None),
        ("G[0,inf](x > 0)", always(x)),
        ("F[1.5, inf] (x > 0)", eventually[1.5, None](x)),
        ("x > 0 U[0.5,2] y > 0", until[0.5, 2](x, y)),
        ("G[0,3](x > 0)\n  & y > 0", always[0, 3](x) & y),
        ("((x > 0))", x),
        ("G_x >= 1", signal("G_x") >= 1),
    ],
)
def test_precedence_and_forms(text, expected):
    if expected is None:  # "x->y>0" is x -> (y > 0): x alone is not a formula
        with pytest.raises(ValueError, match="expected a comparison"):
            parse(text)
        return
    assert parse(text) == expected


def _random_thresholds_formula(rng, depth):
    """A random formula with awkward numbers: many digits, exponents, sums of steps."""
    formula = random_formula(rng, depth, dt=0.1)

    def mangle(node):
        if isinstance(node, Predicate):
            scale = 10.0 ** rng.integers(-8, 8)
            return Predicate(node.signal, node.op, node.threshold * scale)
        if isinstance(node, Not):
            return Not(mangle(node.child))
        if isinstance(node, And | Or):
            return type(node)(tuple(mangle(c) for c in node.children))
        if isinstance(node, Until):
            return Until(mangle(node.left), mangle(node.right), node.interval)
        return type(node)(mangle(node.child), node.interval)

    return mangle(formula)


def test_str_round_trips_through_parse():
    rng = np.random.default_rng(0)
    for _ in range(300):
        formula = _random_thresholds_formula(rng, int(rng.integers(0, 5)))
        assert parse(str(formula)) == formula, str(formula)
    # The unary operators always parenthesize; until's operands when they bind more loosely.
    assert str(until(x | y, until(x, y)) & ~x) == "(x > 0 | y > 0) U (x > 0 U y > 0) & !(x > 0)"


def _column(message):
    return int(re.search(r"column (\d+)", message).group(1))


@pytest.mark.parametrize(
    ("text", "expected", "column"),
    [
        ("G[0,3](clearance > 0.2", "expected ')'", 23),
        ("", "expected a formula", 1),
        ("x > 0 $ y", "expected a name, a number or an operator", 7),
        ("x 0", "expected a comparison", 3),
        ("x >", "expected a number", 4),
        ("x > y", "expected a number", 5),
        ("x > 1e999", "expected a finite number", 5),
        ("1 < 2", "expected a signal name", 5),
        ("x > 0 y > 0", "expected an operator", 7),
        ("x > 0 &", "expected a formula", 8),
        ("x > 0 & & y > 0", "expected a formula", 9),
        ("G[0 3](x > 0)", "expected ','", 5),
        ("G[0,3(x > 0)", "expected ']'", 6),
        ("G[-1,3](x > 0)", "expected a non-negative number", 3),
        ("F[0,x](x > 0)", "expected a non-negative number or inf", 5),
        ("G[3,1](x > 0)", "expected an end >= the start 3", 5),
        ("G > 1", "expected a formula", 3),
        ("(x > 0", "expected ')'", 7),
        ("x > 0)", "expected an operator", 6),
        ("x > 0 U[0,1]", "expected a formula", 13),
        ("inf > 0 -> G[0,inf", "expected ']'", 19),
    ],
)
def test_parse_errors_say_where_and_what(text, expected, column):
    with pytest.raises(ValueError, match=re.escape(expected)) as error:
        parse(text)
    message = str(error.value)
    assert _column(message) == column
    # The text, then a caret under the column.
    text_line, caret_line = message.splitlines()[-2:]
    assert text_line == "    " + text
    assert caret_line == "    " + " " * (column - 1) + "^"


def test_parse_errors_on_a_later_line_name_the_line():
    with pytest.raises(ValueError, match="line 2, column 5") as error:
        parse("G[0,3](x > 0)\n& (y")
    assert error.value.args[0].endswith("    & (y\n        ^")


def test_parse_reads_text_only():
    with pytest.raises(ValueError, match="a str"):
        parse(x)


# ---------------------------------------------------------------------------------------------
# Robustness, by hand.


def test_predicates_and_boolean_operators():
    assert rho("x > 1", x=[3.0]) == 2.0
    assert rho("x >= 1", x=[3.0]) == 2.0
    assert rho("x < 1", x=[3.0]) == -2.0
    assert rho("x <= 1", x=[3.0]) == -2.0
    assert rho("!(x > 1)", x=[3.0]) == -2.0
    assert rho("x > 0 & y > 0 & z > 0", x=[3.0], y=[-1.0], z=[2.0]) == -1.0
    assert rho("x > 0 | y > 0 | z > 0", x=[3.0], y=[-1.0], z=[2.0]) == 3.0
    assert rho("x > 0 -> y > 0", x=[3.0], y=[-1.0]) == -1.0
    # Only t = 0 counts for a formula without temporal operators.
    assert rho("x > 0", x=[3.0, -100.0]) == 3.0


def test_windows_with_and_without_an_offset():
    trace = {"x": [5.0, 1.0, 4.0, 2.0, 6.0, 3.0]}
    assert rho("G[0,2](x > 0)", **trace) == 1.0
    assert rho("G[2,4](x > 0)", **trace) == 2.0
    assert rho("F[0,2](x > 0)", **trace) == 5.0
    assert rho("F[1,3](x > 0)", **trace) == 4.0
    assert rho("G[3,3](x > 0)", **trace) == 2.0
    # Interval ends are times: [1, 2] s at dt = 0.5 s are samples 2..4.
    assert rho("G[1,2](x > 0)", dt=0.5, **trace) == 2.0
    assert rho("F[1,2](x > 0)", dt=0.5, **trace) == 6.0
    # A window over a window: G[0,1] F[0,2] = min(max x[0..2], max x[1..3]).
    assert rho("G[0,1] F[0,2] (x > 0)", **trace) == 4.0


def test_unbounded_operators_run_to_the_last_sample():
    trace = {"x": [5.0, 1.0, 4.0, 2.0, 6.0, 0.5]}
    assert rho("G(x > 0)", **trace) == 0.5
    assert rho("F(x > 0)", **trace) == 6.0
    assert rho("G[2,inf](x > 0)", **trace) == 0.5
    assert rho("F[5,inf](x > 0)", **trace) == 0.5
    assert rho("F G (x > 1)", **trace) == -0.5
    assert rho("G F (x > 0)", **trace) == 0.5
    # Nested unbounded operators and a bounded one outside them.
    assert rho("F[0,2] G(x > 0)", **trace) == 0.5


def test_until_needs_the_left_side_strictly_before():
    # psi first holds at t' = 2; phi holds at 0 and 1 but not at 2: phi U psi still holds.
    trace = {"x": [1.0, 2.0, -5.0, -5.0], "y": [-3.0, -2.0, 4.0, -1.0]}
    assert rho("x > 0 U[0,3] y > 0", **trace) == 1.0
    assert rho("x > 0 U y > 0", **trace) == 1.0
    # When phi fails before psi holds, the until fails by the larger of the two shortfalls.
    trace = {"x": [1.0, -0.5, 3.0], "y": [-3.0, -2.0, 4.0]}
    assert rho("x > 0 U[0,2] y > 0", **trace) == -0.5
    # At t' = t nothing of phi is needed: phi U[0,b] psi >= psi(0).
    assert rho("x > 0 U[0,2] y > 0", x=[-9.0, -9.0, -9.0], y=[2.0, -1.0, 5.0]) == 2.0
    # U[0,0] is psi.
    assert rho("x > 0 U[0,0] y > 0", x=[-9.0], y=[-2.0]) == -2.0


def test_until_with_an_offset_needs_the_left_side_from_t():
    # U[2,3]: psi at 2 or 3, phi from 0 up to the chosen t' - 1, so phi on 0..1 always.
    trace = {"x": [0.5, 3.0, 2.0, -1.0], "y": [9.0, 9.0, 1.5, 7.0]}
    # t' = 2: min(psi=1.5, phi[0..1]=0.5) = 0.5; t' = 3: min(7, phi[0..2]) = 0.5.
    assert rho("x > 0 U[2,3] y > 0", **trace) == 0.5
    trace = {"x": [4.0, 3.0, -2.0, -1.0], "y": [9.0, 9.0, 1.5, 7.0]}
    # t' = 2: min(1.5, 3) = 1.5; t' = 3: min(7, -2) = -2.
    assert rho("x > 0 U[2,3] y > 0", **trace) == 1.5
    assert rho("x > 0 U[2,inf] y > 0", **trace) == 1.5
    assert rho("x > 0 U[1,inf] y > 0", **trace) == 4.0


def test_robustness_equals_the_reference_on_random_formulas():
    rng = np.random.default_rng(1)
    for _ in range(40):
        formula, signals = random_case(rng)
        trace = {name: jnp.asarray(values) for name, values in signals.items()}
        assert float(robustness(formula, trace, 0.5)) == pytest.approx(
            reference(formula, signals, 0.5), abs=1e-12
        ), str(formula)


def test_the_window_min_and_max_equal_numpy():
    rng = np.random.default_rng(9)
    for width in [*range(1, 10), 15, 16, 17, 31, 32, 33, 100]:
        values = rng.normal(size=(3, width + int(rng.integers(0, 40))))
        windows = np.lib.stride_tricks.sliding_window_view(values, width, axis=-1)
        both = jax.jit(
            lambda v, w=width: (_sliding(v, w, jnp.minimum), _sliding(v, w, jnp.maximum))
        )
        low, high = both(jnp.asarray(values))
        np.testing.assert_array_equal(low, windows.min(-1))
        np.testing.assert_array_equal(high, windows.max(-1))


# ---------------------------------------------------------------------------------------------
# Bad input.


def _trace(samples=6, **shapes):
    return {name: jnp.zeros((*shape, samples)) for name, shape in shapes.items()}


def test_a_missing_signal_is_named_with_the_ones_given():
    with pytest.raises(
        ValueError, match=r"'z', which the trace does not provide; it provides \['x', 'y'\]"
    ):
        robustness(x & z, _trace(x=(), y=()), 1.0)


def test_signals_of_different_lengths():
    trace = {"x": jnp.zeros(5), "y": jnp.zeros(6)}
    with pytest.raises(ValueError, match="different numbers of samples"):
        robustness(x & y, trace, 1.0)


@pytest.mark.parametrize("dt", [0.0, -1.0, math.nan, math.inf, jnp.array(0.5), "0.5", True])
def test_dt_is_a_positive_python_number(dt):
    with pytest.raises(ValueError, match="dt must be"):
        robustness(x, _trace(x=()), dt)


@pytest.mark.parametrize("value", [[1.0, 2.0], 1.0, np.float64(1.0), jnp.array(1.0), "abc"])
def test_signals_are_arrays_with_a_time_axis(value):
    with pytest.raises(ValueError, match="signal 'x'"):
        robustness(x, {"x": value}, 1.0)


def test_signals_have_samples_batches_that_broadcast_and_real_values():
    with pytest.raises(ValueError, match="no samples"):
        robustness(x, {"x": jnp.zeros(0)}, 1.0)
    with pytest.raises(ValueError, match="do not broadcast"):
        robustness(x & y, _trace(x=(2,), y=(3,)), 1.0)
    with pytest.raises(ValueError, match="dtype"):
        robustness(x, {"x": jnp.zeros(3, dtype=bool)}, 1.0)
    with pytest.raises(ValueError, match="mapping"):
        robustness(x, [jnp.zeros(3)], 1.0)
    with pytest.raises(ValueError, match="expected a Formula"):
        robustness("x > 0", _trace(x=()), 1.0)


def test_integer_samples_are_read_as_floats():
    assert float(robustness(x, {"x": jnp.array([2, 3])}, 1.0)) == 2.0


def test_interval_ends_must_be_whole_steps():
    with pytest.raises(
        ValueError, match=re.escape("G[0,0.75]: 0.75 s is not a whole number of steps of dt=0.5 s")
    ):
        robustness(always[0, 0.75](x), _trace(x=()), 0.5)
    with pytest.raises(ValueError, match=re.escape("U[0.25,inf]: 0.25 s")):
        robustness(until[0.25, None](x, y), _trace(x=(), y=()), 0.5)
    # Ends that are whole steps up to rounding pass: 0.3 / 0.1 = 2.9999999999999996.
    robustness(always[0, 0.3](x), _trace(x=()), 0.1)


def test_a_window_past_the_trace_says_what_it_needs():
    message = re.escape("the formula looks 31 s ahead (63 samples at dt=0.5), the trace has 60")
    with pytest.raises(ValueError, match=message):
        robustness(always[0, 30](eventually[0, 1](x)), _trace(60, x=()), 0.5)
    # Exactly enough samples is enough.
    robustness(always[0, 29.5](x), _trace(60, x=()), 0.5)
    with pytest.raises(ValueError, match=r"looks 3 s ahead through F\[0,3\]\(y > 0\) \(4 samples"):
        robustness(always(x) & eventually[0, 3](y), _trace(3, x=(), y=()), 1.0)
    with pytest.raises(ValueError, match=r"looks 4 s ahead through G\[4,inf\]"):
        robustness(always[4, None](x), _trace(3, x=()), 1.0)
    with pytest.raises(
        ValueError, match=r"F\[0,2\]\(x > 0\) lies under the unbounded G, .* 2 samples"
    ):
        robustness(always(eventually[0, 2](x)), _trace(10, x=()), 1.0)


@pytest.mark.parametrize("smooth", [0.0, -1.0, math.nan, math.inf, True, "1"])
def test_the_smooth_temperature_is_positive(smooth):
    with pytest.raises(ValueError, match="smooth temperature"):
        robustness(x, _trace(x=()), 1.0, smooth=smooth)


# ---------------------------------------------------------------------------------------------
# Batches and transformations.

SPEC = parse("G[0,1](x > 0.2) & F[0,2](y < 0.1) | (x > 0 U[0.5,1.5] !(y > 1)) & F G (z > -1)")


def _batch(rng, *shape, samples=8):
    return {name: jnp.asarray(rng.normal(size=(*shape, samples))) for name in ("x", "y", "z")}


def test_leading_axes_are_batch_axes_and_broadcast():
    rng = np.random.default_rng(2)
    trace = _batch(rng, 3, 4)
    trace["z"] = trace["z"][0]  # (4, T) broadcasts against (3, 4, T)
    values = robustness(SPEC, trace, 0.5)
    assert values.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            one = {"x": trace["x"][i, j], "y": trace["y"][i, j], "z": trace["z"][j]}
            one = {name: np.asarray(value) for name, value in one.items()}
            assert float(values[i, j]) == pytest.approx(reference(SPEC, one, 0.5), abs=1e-12)


def test_jit_and_vmap():
    rng = np.random.default_rng(3)
    trace = _batch(rng, 5)
    eager = robustness(SPEC, trace, 0.5)
    np.testing.assert_array_equal(jax.jit(lambda s: robustness(SPEC, s, 0.5))(trace), eager)
    np.testing.assert_array_equal(jax.vmap(lambda s: robustness(SPEC, s, 0.5))(trace), eager)


def test_the_exact_gradient_picks_the_critical_sample():
    trace = {"x": jnp.array([3.0, 1.0, 2.0, 0.5])}
    gradient = jax.grad(lambda s: robustness(always[0, 2](x), s, 1.0))(trace)["x"]
    np.testing.assert_array_equal(gradient, [0.0, 1.0, 0.0, 0.0])
    rng = np.random.default_rng(4)
    gradient = jax.jit(jax.grad(lambda s: robustness(SPEC, s, 0.5)))(_batch(rng))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in gradient.values())


# Each smooth construction: n-ary min and max, bounded and unbounded windows, bounded and
# unbounded until (with and without an offset).
EVERY_OPERATOR = parse(
    "G[0,0.5](x > 0.2) & F[0.5,inf](y < 0.1) | !(z > 0) | x > 0 U[0.5,1] y > 0 | x <= 1 U z > 0"
)


def test_smooth_gradients_match_finite_differences_and_are_finite_at_ties():
    smooth = jax.jit(lambda s: robustness(EVERY_OPERATOR, s, 0.5, smooth=0.3))
    check_grads(smooth, (_batch(np.random.default_rng(5), samples=4),), order=1, modes=["rev"])
    ties = jax.grad(smooth)({name: jnp.zeros(4) for name in ("x", "y", "z")})
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in ties.values())


# ---------------------------------------------------------------------------------------------
# Smooth mode and its bound.


def test_smooth_robustness_equals_the_flat_reference_and_keeps_to_the_bound():
    rng = np.random.default_rng(6)
    for _ in range(10):
        formula, signals = random_case(rng)
        trace = {name: jnp.asarray(values) for name, values in signals.items()}
        exact = float(robustness(formula, trace, 0.5))
        for tau in (0.01, 0.3):
            smooth = float(robustness(formula, trace, 0.5, smooth=tau))
            assert smooth == pytest.approx(
                reference(formula, signals, 0.5, tau=tau), rel=1e-10, abs=1e-10
            ), str(formula)
            bound = smooth_error_bound(formula, 0.5, tau, SAMPLES)
            assert abs(smooth - exact) <= bound + 1e-12, str(formula)


def test_the_smooth_bound_is_attained_where_every_value_ties():
    # A smooth min over w equal values is the value minus tau log w: the bound, exactly.
    tau, trace = 0.05, {"x": jnp.ones(10), "y": jnp.ones(10)}
    for formula in [always[0, 7](x), always[0, 4](x) & always[0, 4](y), always[1, 3](x & y)]:
        error = float(robustness(formula, trace, 1.0)) - float(
            robustness(formula, trace, 1.0, smooth=tau)
        )
        assert error == pytest.approx(smooth_error_bound(formula, 1.0, tau, 10), rel=1e-12)
    # An until on a flat trace: inner smooth mins of 1..4 equal values, then a smooth max of
    # them, leave tau log(1 + 1/2 + 1/3 + 1/4) of the bound's tau log(4 * 4).
    formula, trace = until[0, 3](x, y), {"x": jnp.ones(4), "y": jnp.ones(4)}
    error = float(robustness(formula, trace, 1.0, smooth=tau)) - 1.0
    assert error == pytest.approx(tau * math.log(25 / 12), rel=1e-12)
    assert smooth_error_bound(formula, 1.0, tau, 4) < 4 * error


def test_the_smooth_bound_counts_each_operator():
    tau = 0.1
    # The And adds log 3, the unbounded F log 10 (its widest window), the until log 3 (its
    # window [1, 3]) and log 4 (phi over at most [t, t + 2] and psi at t + 3).
    bound = smooth_error_bound(until[1, 3](x & y & z, eventually(y)), 1.0, tau, 10)
    assert bound == pytest.approx(tau * (math.log(10) + math.log(3) + math.log(4)))
    assert smooth_error_bound(x, 1.0, tau, 1) == 0.0
    assert smooth_error_bound(~always[2, None](x), 1.0, tau, 10) == pytest.approx(tau * math.log(8))
    with pytest.raises(ValueError, match="steps"):
        smooth_error_bound(x, 1.0, tau, 0)
    with pytest.raises(ValueError, match="whole number of steps"):
        smooth_error_bound(always[0, 0.3](x), 0.25, tau, 10)
    with pytest.raises(ValueError, match="smooth temperature"):
        smooth_error_bound(x, 1.0, 0.0, 10)
