"""assay.stl's exact robustness against rtamt's offline discrete-time STL (an independent
implementation) on random formulas over random signals."""

import jax.numpy as jnp
import numpy as np
import pytest

from assay.stl import Always, And, Eventually, Interval, Not, Or, Predicate, Until, robustness

# rtamt 0.4.10 imports antlr4 4.x, whose Lexer imports `typing.io`: Python 3.11 warns that it
# is deprecated. The warning is antlr4's, at import time, and says nothing about our results;
# rtamt is imported inside the fixture so that this filter (which applies while a test runs,
# not while the module is collected) covers the import, and this warning only.
pytestmark = pytest.mark.filterwarnings("ignore:typing.io is deprecated:DeprecationWarning")

SAMPLES = 16
NAMES = ("x", "y", "z")


@pytest.fixture(scope="module")
def rtamt():
    import rtamt

    return rtamt


def random_formula(rng, depth, inside_unbounded=False):
    """A random formula in the fragment both sides share: windows in whole steps (returned
    as step counts and converted with dt later), unbounded operators from 0, and under an
    unbounded operator only [0, 0] windows (a longer one would reach past the trace's end,
    which assay.stl rejects and rtamt pads)."""
    kind = "pred" if depth == 0 else rng.choice(["pred", "not", "and", "or", "G", "F", "U"])
    if kind == "pred":
        threshold = round(float(rng.normal()), 6)
        return ("pred", str(rng.choice(NAMES)), str(rng.choice([">", ">=", "<", "<="])), threshold)
    below = depth - 1
    if kind == "not":
        return ("not", random_formula(rng, below, inside_unbounded))
    if kind in ("and", "or"):
        count = int(rng.integers(2, 4))
        return (kind, *(random_formula(rng, below, inside_unbounded) for _ in range(count)))
    if rng.random() < 0.3:
        window, inside = None, True
    elif inside_unbounded:
        window, inside = (0, 0), True
    else:
        start = int(rng.integers(0, 3))
        window, inside = (start, start + int(rng.integers(0, 4))), False
    children = [random_formula(rng, below, inside) for _ in range(2 if kind == "U" else 1)]
    return (kind, window, *children)


def to_assay(node, dt):
    kind = node[0]
    if kind == "pred":
        return Predicate(node[1], node[2], node[3])
    if kind == "not":
        return Not(to_assay(node[1], dt))
    if kind in ("and", "or"):
        children = tuple(to_assay(child, dt) for child in node[1:])
        return And(children) if kind == "and" else Or(children)
    window = node[1]
    interval = Interval(0.0, None) if window is None else Interval(window[0] * dt, window[1] * dt)
    children = [to_assay(child, dt) for child in node[2:]]
    return {"G": Always, "F": Eventually, "U": Until}[kind](*children, interval)


def to_rtamt(node, dt_ms):
    """rtamt's syntax: binary and/or, not(...), always/eventually[a,b](...), (p until[a,b] q);
    interval ends with an explicit unit (ms: whole numbers, so no rounding on its side)."""
    kind = node[0]
    if kind == "pred":
        return f"({node[1]} {node[2]} {node[3]:.6f})"
    if kind == "not":
        return f"not({to_rtamt(node[1], dt_ms)})"
    if kind in ("and", "or"):
        text = to_rtamt(node[1], dt_ms)
        for child in node[2:]:
            text = f"({text} {kind} {to_rtamt(child, dt_ms)})"
        return text
    window = node[1]
    bounds = "" if window is None else f"[{window[0] * dt_ms}ms,{window[1] * dt_ms}ms]"
    if kind == "U":
        return f"({to_rtamt(node[2], dt_ms)} until{bounds} {to_rtamt(node[3], dt_ms)})"
    return f"{'always' if kind == 'G' else 'eventually'}{bounds}({to_rtamt(node[2], dt_ms)})"


def rtamt_robustness(rtamt, text, signals, dt_ms):
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in NAMES:
        spec.declare_var(name, "float")
    spec.set_sampling_period(dt_ms, "ms", 0.1)
    spec.spec = text
    spec.parse()
    dataset = {"time": [i * dt_ms / 1000 for i in range(SAMPLES)]}
    dataset.update({name: [float(v) for v in values] for name, values in signals.items()})
    return spec.evaluate(dataset)[0][1]  # [time, robustness] at t = 0


def test_the_translation_reads_as_intended(rtamt):
    node = ("U", (1, 2), ("pred", "x", ">", 0.5), ("not", ("pred", "y", "<=", -1.0)))
    assert to_rtamt(node, 250) == "((x > 0.500000) until[250ms,500ms] not((y <= -1.000000)))"
    assert str(to_assay(node, 0.25)) == "x > 0.5 U[0.25,0.5] !(y <= -1)"
    signals = {"x": [1.0, 2.0, 0.0] + [0.0] * 13, "y": [0.0, 0.0, -3.0] + [0.0] * 13}
    signals = {name: np.array(values) for name, values in signals.items()}
    # phi = x - 0.5, psi = y + 1; t' = 1 gives min(psi(1), phi(0)) = 0.5, t' = 2 psi(2) = -2.
    assert rtamt_robustness(rtamt, to_rtamt(node, 250), signals, 250) == 0.5
    assert float(robustness(to_assay(node, 0.25), signals, 0.25)) == 0.5


def test_robustness_equals_rtamt_on_random_formulas(rtamt):
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(220):
        dt_ms = int(rng.choice([100, 250, 500, 1000]))
        dt = dt_ms / 1000
        node = random_formula(rng, int(rng.integers(1, 4)))
        formula = to_assay(node, dt)
        signals = {name: rng.normal(size=SAMPLES) for name in NAMES}
        ours = float(robustness(formula, {k: jnp.asarray(v) for k, v in signals.items()}, dt))
        theirs = rtamt_robustness(rtamt, to_rtamt(node, dt_ms), signals, dt_ms)
        assert ours == pytest.approx(theirs, abs=1e-9), (str(formula), to_rtamt(node, dt_ms))
        compared += 1
    assert compared == 220
