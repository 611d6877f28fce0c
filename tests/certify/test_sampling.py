"""Block maxima and slope maxima: determinism, chunking, sharding, resume, failures, arguments."""

import hashlib
import importlib
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from assay.certify.sampling import (
    TOP_VALUES,
    BlockMaxima,
    block_maxima,
    design_hash,
    slope_maxima,
)
from assay.problem import DesignProblem

DESIGN = jnp.array([1.0])


def simple_problem(**kwargs):
    return DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
        metrics={"wavy": lambda trace: jnp.sin(3.0 * trace) * jnp.exp(trace)},
        **kwargs,
    )


@pytest.fixture
def problem():
    return simple_problem()


def test_block_b_is_the_max_of_its_fold_in_draws(problem, key):
    result = block_maxima(problem, DESIGN, key=key, blocks=5, block_size=64, start=3)
    assert isinstance(result, BlockMaxima)
    assert result.block_indices.tolist() == [3, 4, 5, 6, 7]
    assert result.simulations == 5 * 64
    for position, b in enumerate(result.block_indices):
        phis = problem.sample_exogenous(jax.random.fold_in(key, int(b)), 64)
        expected = float(jnp.max(phis["a"] + phis["b"]))
        np.testing.assert_allclose(result.maxima[position], expected, rtol=1e-14)
    # the same key twice gives the same numbers; another key gives others
    again = block_maxima(problem, DESIGN, key=key, blocks=5, block_size=64, start=3)
    np.testing.assert_array_equal(result.maxima, again.maxima)
    other = block_maxima(problem, DESIGN, key=jax.random.key(1), blocks=5, block_size=64, start=3)
    assert not np.any(other.maxima == result.maxima)


def test_maxima_do_not_depend_on_chunking_to_the_bit(problem, key):
    runs = [
        block_maxima(
            problem, DESIGN, key=key, metric="wavy", blocks=11, block_size=37, chunk_blocks=c
        )
        for c in (1, 3, 11, None)
    ]
    for run in runs[1:]:
        assert run.maxima.tobytes() == runs[0].maxima.tobytes()
    assert runs[1].chunk_blocks == 3


def test_grouped_blocks_do_not_depend_on_chunking_to_the_bit(problem, key):
    # Blocks of 512 are computed four at a time (about 2,048 simulations per group at most);
    # chunks are rounded up to whole groups, and a block's bits do not depend on its chunk.
    runs = [
        block_maxima(
            problem, DESIGN, key=key, metric="wavy", blocks=5, block_size=512, chunk_blocks=c
        )
        for c in (1, 3, None)
    ]
    for run in runs[1:]:
        assert run.maxima.tobytes() == runs[0].maxima.tobytes()
    assert runs[0].chunk_blocks % 4 == 0 and runs[1].chunk_blocks % 4 == 0
    single = [
        block_maxima(
            problem, DESIGN, key=key, metric="wavy", blocks=1, block_size=512, start=b
        ).maxima[0]
        for b in range(5)
    ]
    np.testing.assert_array_equal(runs[0].maxima, single)


def test_starting_later_gives_the_same_blocks(problem, key):
    whole = block_maxima(problem, DESIGN, key=key, blocks=9, block_size=20, chunk_blocks=2)
    tail = block_maxima(problem, DESIGN, key=key, blocks=4, block_size=20, start=5)
    assert tail.maxima.tobytes() == whole.maxima[5:].tobytes()


def test_chunks_compile_once(key):
    traced = []

    def cost(trace):
        traced.append(1)  # runs only when the jitted chunk is traced
        return trace

    problem = DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"],
        cost=cost,
    )
    one_chunk = block_maxima(problem, DESIGN, key=key, blocks=3, block_size=8, chunk_blocks=3)
    assert len(traced) == 1
    four_chunks = block_maxima(problem, DESIGN, key=key, blocks=10, block_size=8, chunk_blocks=3)
    # Four chunks, the last one padded, and the compiled chunk of the first call is reused.
    assert len(traced) == 1
    assert four_chunks.maxima[:3].tobytes() == one_chunk.maxima.tobytes()
    other_design = block_maxima(
        problem, DESIGN * 2.0, key=key, blocks=3, block_size=8, chunk_blocks=3
    )
    assert len(traced) == 1  # another design of the same problem compiles nothing
    assert other_design.maxima.tobytes() != one_chunk.maxima.tobytes()


def test_progress_reports_the_start_and_simulations_after_each_chunk(problem, key):
    calls = []
    block_maxima(
        problem,
        DESIGN,
        key=key,
        blocks=7,
        block_size=10,
        chunk_blocks=3,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(0, 70), (30, 70), (60, 70), (70, 70)]


def test_resume_equals_an_uninterrupted_run(problem, key, tmp_path):
    uninterrupted = block_maxima(problem, DESIGN, key=key, blocks=10, block_size=16)

    class StopError(Exception):
        pass

    def stop(done, total):
        if done > 0:
            raise StopError

    store = tmp_path / "maxima.npz"
    with pytest.raises(StopError):
        block_maxima(
            problem,
            DESIGN,
            key=key,
            blocks=10,
            block_size=16,
            chunk_blocks=4,
            store=store,
            progress=stop,
        )
    with np.load(store) as saved:
        assert saved["maxima"].shape == (4,)
    resumed = block_maxima(
        problem, DESIGN, key=key, blocks=10, block_size=16, chunk_blocks=3, store=store
    )
    assert resumed.resumed_blocks == 4
    assert resumed.maxima.tobytes() == uninterrupted.maxima.tobytes()
    # a finished store answers without simulating, also for a sub-range
    again = block_maxima(problem, DESIGN, key=key, blocks=6, block_size=16, start=2, store=store)
    assert again.resumed_blocks == 6
    assert again.maxima.tobytes() == uninterrupted.maxima[2:8].tobytes()
    assert not list(tmp_path.glob("*.tmp"))


def test_store_directory_and_mismatches(problem, key, tmp_path):
    store = tmp_path / "run"
    block_maxima(problem, DESIGN, key=key, blocks=3, block_size=8, store=store)
    assert (store / "block_maxima.npz").exists()
    mismatches = {
        "design_hash": dict(design=jnp.array([2.0])),
        "key_data": dict(key=jax.random.key(7)),
        "metric": dict(metric="wavy"),
        "block_size": dict(block_size=9),
        "precision": dict(precision="single"),
    }
    for field, change in mismatches.items():
        arguments = dict(design=DESIGN, key=key, blocks=3, block_size=8, store=store) | change
        design = arguments.pop("design")
        with pytest.raises(ValueError, match=field):
            block_maxima(problem, design, **arguments)
    with pytest.raises(ValueError, match="cannot continue"):
        block_maxima(problem, DESIGN, key=key, blocks=2, block_size=8, start=5, store=store)


def failing_problem():
    def simulate(theta, phi):
        # fails (NaN) whenever a > 2.2: a few simulations in a few blocks
        return jnp.where(phi["a"] > 2.2, jnp.nan, theta[0] * phi["a"])

    return DesignProblem(
        DESIGN, exogenous={"a": dist.Normal(0.0, 1.0)}, simulate=simulate, cost=lambda t: t
    )


def test_failed_simulations_are_counted_and_refused(key):
    problem = failing_problem()
    result = block_maxima(problem, DESIGN, key=key, blocks=20, block_size=50, nonfinite="inf")
    expected = [
        int(jnp.sum(problem.sample_exogenous(jax.random.fold_in(key, b), 50)["a"] > 2.2))
        for b in range(20)
    ]
    assert sum(expected) > 0
    assert result.failures.tolist() == expected
    assert np.all(np.isposinf(result.maxima[result.failures > 0]))
    assert np.all(np.isfinite(result.maxima[result.failures == 0]))
    failed = result.failed_blocks
    with pytest.raises(ValueError, match="nonfinite='inf'") as error:
        block_maxima(problem, DESIGN, key=key, blocks=20, block_size=50)
    message = str(error.value)
    assert f"{sum(expected)} of 1000 simulations" in message
    assert ", ".join(str(b) for b in failed[:10]) in message


def test_bad_arguments(problem, key):
    good = dict(key=key, blocks=2, block_size=3)
    for change, match in [
        (dict(blocks=0), "blocks must be an integer >= 1, got 0"),
        (dict(block_size=2.5), "block_size"),
        (dict(start=-1), "start"),
        (dict(chunk_blocks=0), "chunk_blocks"),
        (dict(nonfinite="drop"), "nonfinite must be 'error' or 'inf'"),
        (dict(metric="speed"), "unknown metric 'speed'"),
        (dict(key=None), "key is required"),
        (dict(key=jax.random.split(key, 2)), "single key"),
        (dict(progress=3), "progress"),
    ]:
        with pytest.raises(ValueError, match=match):
            block_maxima(problem, DESIGN, **(good | change))


def test_design_hash_is_sha256_of_flat_float64(problem):
    expected = hashlib.sha256(np.array([1.0], dtype=np.float64).tobytes()).hexdigest()
    assert design_hash(problem, DESIGN) == expected
    assert design_hash(problem, jnp.array([1.5])) != expected


# --- slopes -------------------------------------------------------------------------------------


def linear_problem():
    # J = 3 x1 - 4 x2 + 5 noise: Lipschitz constant |a| = 5 in (x1, x2)
    return DesignProblem(
        jnp.array([1.0]),
        exogenous={
            "x1": dist.Normal(0.0, 1.0),
            "x2": dist.Normal(0.0, 1.0),
            "noise": dist.Uniform(0.0, 1.0),
        },
        simulate=lambda theta, phi: (
            theta[0] * (3.0 * phi["x1"] - 4.0 * phi["x2"]) + 5.0 * phi["noise"]
        ),
        cost=lambda trace: trace,
    )


def test_slopes_of_a_linear_function_are_bounded_by_its_norm(key):
    result = slope_maxima(
        linear_problem(),
        DESIGN,
        key=key,
        vary=["x2", "x1"],
        nominal={"noise": 0.5},
        blocks=20,
        block_size=200,
    )
    assert result.kind == "sensitivity"
    assert result.vary == ("x1", "x2")
    assert result.simulations == 2 * 20 * 200
    assert np.all(result.maxima <= 5.0 * (1 + 1e-12))
    # the best of 200 random directions in 2-D comes close to the gradient direction
    assert np.all(result.maxima > 4.9)


def test_slopes_use_pairs_from_the_block_key(key):
    problem = simple_problem()
    result = slope_maxima(
        problem, DESIGN, key=key, vary=["a", "b"], blocks=3, block_size=30, start=2
    )
    for position, b in enumerate(result.block_indices):
        phis = problem.sample_exogenous(jax.random.fold_in(key, int(b)), 60)
        values = phis["a"] + phis["b"]
        delta = jnp.stack([phis["a"][:30] - phis["a"][30:], phis["b"][:30] - phis["b"][30:]])
        slopes = jnp.abs(values[:30] - values[30:]) / jnp.linalg.norm(delta, axis=0)
        np.testing.assert_allclose(result.maxima[position], float(jnp.max(slopes)), rtol=1e-12)
    # vary=None varies every name that is not frozen
    default = slope_maxima(problem, DESIGN, key=key, blocks=3, block_size=30, start=2)
    assert default.vary == ("a", "b")
    np.testing.assert_array_equal(default.maxima, result.maxima)
    chunked = slope_maxima(
        problem, DESIGN, key=key, blocks=3, block_size=30, start=2, chunk_blocks=2
    )
    assert chunked.maxima.tobytes() == result.maxima.tobytes()


def test_slopes_respect_frozen_names(key):
    problem = simple_problem().freeze(b=0.25)
    result = slope_maxima(problem, DESIGN, key=key, blocks=4, block_size=50)
    assert result.vary == ("a",)
    np.testing.assert_allclose(result.maxima, 1.0, rtol=1e-12)


def test_vary_and_nominal_errors(key):
    problem = simple_problem()
    sizes = dict(key=key, blocks=2, block_size=4)
    with pytest.raises(ValueError, match=r"\['speed', 'zeta'\] are not exogenous names"):
        slope_maxima(problem, DESIGN, vary=["a", "zeta", "speed"], **sizes)
    with pytest.raises(ValueError, match=r"missing \['b'\]"):
        slope_maxima(problem, DESIGN, vary=["a"], **sizes)
    with pytest.raises(ValueError, match=r"nominal names \['c'\]"):
        slope_maxima(problem, DESIGN, vary=["a"], nominal={"b": 0.5, "c": 1.0}, **sizes)
    with pytest.raises(ValueError, match=r"\['a'\], which are varied"):
        slope_maxima(problem, DESIGN, vary=["a"], nominal={"a": 0.0, "b": 0.5}, **sizes)
    with pytest.raises(ValueError, match="frozen in this problem"):
        slope_maxima(problem.freeze(b=0.5), DESIGN, vary=["b"], **sizes)
    with pytest.raises(ValueError, match="nothing to vary"):
        slope_maxima(problem, DESIGN, vary=[], **sizes)


def test_store_of_slopes_knows_vary_and_nominal(key, tmp_path):
    problem = simple_problem()
    store = tmp_path / "slopes.npz"
    sizes = dict(key=key, blocks=2, block_size=4, store=store)
    slope_maxima(problem, DESIGN, vary=["a"], nominal={"b": 0.5}, **sizes)
    with pytest.raises(ValueError, match="frozen"):
        slope_maxima(problem, DESIGN, vary=["a"], nominal={"b": 0.7}, **sizes)
    with pytest.raises(ValueError, match="vary"):
        slope_maxima(problem, DESIGN, vary=["a", "b"], **sizes)


# --- two host devices ---------------------------------------------------------------------------

_TWO_DEVICES = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpyro.distributions as dist
    jax.config.update("jax_enable_x64", True)
    from assay.certify.sampling import block_maxima, slope_maxima
    from assay.problem import DesignProblem
    problem = DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
        metrics={"wavy": lambda trace: jnp.sin(3.0 * trace) * jnp.exp(trace)},
    )
    worst = block_maxima(problem, jnp.array([1.0]), key=jax.random.key(0), metric="wavy",
                         blocks=11, block_size=37, chunk_blocks=3)
    slopes = slope_maxima(problem, jnp.array([1.0]), key=jax.random.key(0), blocks=5,
                          block_size=37)
    print(len(jax.devices()), worst.devices, worst.chunk_blocks)
    print(worst.maxima.tobytes().hex())
    print(slopes.maxima.tobytes().hex())
    """
)


def test_two_host_devices_give_identical_maxima(problem, key):
    environment = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    environment.pop("JAX_PLATFORMS", None)
    completed = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES],
        env=environment,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    counts, worst_hex, slopes_hex = completed.stdout.split()[:3], *completed.stdout.split()[3:]
    assert counts == ["2", "2", "4"]  # chunk of 3 rounded up to a multiple of the devices
    worst = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=11, block_size=37)
    slopes = slope_maxima(problem, DESIGN, key=key, blocks=5, block_size=37)
    assert worst_hex == worst.maxima.tobytes().hex()
    assert slopes_hex == slopes.maxima.tobytes().hex()


def test_single_precision_simulates_the_same_draws_in_float32(problem, key):
    double = block_maxima(problem, DESIGN, key=key, blocks=6, block_size=50)
    single = block_maxima(problem, DESIGN, key=key, blocks=6, block_size=50, precision="single")
    assert double.precision == "double" and single.precision == "single"
    # The same runs, rounded to float32: |error| of a + b is at most a few float32 ulps of it.
    np.testing.assert_allclose(single.maxima, double.maxima, rtol=4 * 2.0**-23)
    assert not np.array_equal(single.maxima, double.maxima)
    in_float32 = simple_problem()
    in_float32 = DesignProblem(
        DESIGN,
        exogenous=in_float32.exogenous,
        simulate=lambda theta, phi: theta[0] * 0.0 + (1.0 if theta.dtype == jnp.float32 else 0.0),
        cost=lambda trace: trace,
    )
    flags = block_maxima(in_float32, DESIGN, key=key, blocks=2, block_size=4, precision="single")
    np.testing.assert_array_equal(flags.maxima, [1.0, 1.0])


def test_single_precision_slopes_divide_by_the_float32_draws(problem, key):
    single = slope_maxima(
        problem,
        DESIGN,
        key=key,
        vary=["a"],
        nominal={"b": 0.0},
        blocks=3,
        block_size=40,
        precision="single",
    )
    # theta * a + b with theta = 1 and b = 0: numerator and distance are the same float32
    # difference of the draws, so every slope is 1 up to the norm's rounding (an ulp or two).
    np.testing.assert_allclose(single.maxima, 1.0, rtol=4 * 2.0**-23)


def test_an_unknown_precision_is_an_error(problem, key):
    with pytest.raises(ValueError, match='precision must be "double" or "single"'):
        block_maxima(problem, DESIGN, key=key, blocks=2, block_size=4, precision="half")


# --- the k largest samples of each block --------------------------------------------------------


def wavy_samples(problem, key, block, size):
    """Block `block`'s "wavy" metrics, recomputed in NumPy from its draws."""
    phis = problem.sample_exogenous(jax.random.fold_in(key, block), size)
    trace = np.asarray(phis["a"]) + np.asarray(phis["b"])
    return np.sin(3.0 * trace) * np.exp(trace)


def descending(values, k):
    return np.sort(values)[::-1][:k]


# NumPy's and XLA's float64 sin and exp agree to a few ulps: below 1e-14 absolute for metric
# values of at most e^5 (a + b stays within 5 here), so 1e-13 both ways is a safe margin.
WAVY = dict(rtol=1e-13, atol=1e-13)


def test_top_values_are_each_blocks_largest_samples_sorted(problem, key):
    result = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=5, block_size=64, start=3)
    assert TOP_VALUES == 16
    assert result.top.shape == (5, 16) and result.top.dtype == np.float64
    for position, b in enumerate(result.block_indices):
        expected = descending(wavy_samples(problem, key, int(b), 64), 16)
        np.testing.assert_allclose(result.top[position], expected, **WAVY)
    assert result.top[:, 0].tobytes() == result.maxima.tobytes()
    assert np.all(np.diff(result.top, axis=1) <= 0)
    # a block smaller than TOP_VALUES keeps all its samples
    small = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=3, block_size=5)
    assert small.top.shape == (3, 5)
    for b in range(3):
        np.testing.assert_allclose(
            small.top[b], descending(wavy_samples(problem, key, b, 5), 5), **WAVY
        )


def test_failed_samples_are_inf_among_the_top_values(key):
    problem = failing_problem()
    result = block_maxima(problem, DESIGN, key=key, blocks=20, block_size=50, nonfinite="inf")
    assert result.total_failures > 0
    for b in range(20):
        a = np.asarray(problem.sample_exogenous(jax.random.fold_in(key, b), 50)["a"])
        # theta = 1, so the metric is a itself, to the bit
        np.testing.assert_array_equal(result.top[b], descending(np.where(a > 2.2, np.inf, a), 16))
        assert np.isposinf(result.top[b, : result.failures[b]]).all()
        assert np.isfinite(result.top[b, result.failures[b] :]).all()
    assert result.top[:, 0].tobytes() == result.maxima.tobytes()


def test_top_values_do_not_depend_on_chunking_to_the_bit(problem, key):
    # Blocks of 37 run one at a time; blocks of 512 in groups of four.
    for block_size, chunks in ((37, (1, 3, None)), (512, (1, 3, None))):
        runs = [
            block_maxima(
                problem,
                DESIGN,
                key=key,
                metric="wavy",
                blocks=5,
                block_size=block_size,
                chunk_blocks=c,
            )
            for c in chunks
        ]
        for run in runs[1:]:
            assert run.top.tobytes() == runs[0].top.tobytes()
    alone = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=1, block_size=512, start=3)
    assert alone.top.tobytes() == runs[0].top[3:4].tobytes()


def test_store_keeps_the_top_values_and_resumes_them(problem, key, tmp_path):
    uninterrupted = block_maxima(problem, DESIGN, key=key, blocks=10, block_size=40)

    class StopError(Exception):
        pass

    def stop(done, total):
        if done > 0:
            raise StopError

    store = tmp_path / "maxima.npz"
    with pytest.raises(StopError):
        block_maxima(
            problem,
            DESIGN,
            key=key,
            blocks=10,
            block_size=40,
            chunk_blocks=4,
            store=store,
            progress=stop,
        )
    with np.load(store) as saved:
        assert saved["top"].shape == (4, 16)
        assert saved["top"].tobytes() == uninterrupted.top[:4].tobytes()
    resumed = block_maxima(
        problem, DESIGN, key=key, blocks=10, block_size=40, chunk_blocks=3, store=store
    )
    assert resumed.resumed_blocks == 4
    assert resumed.top.tobytes() == uninterrupted.top.tobytes()
    again = block_maxima(problem, DESIGN, key=key, blocks=6, block_size=40, start=2, store=store)
    assert again.resumed_blocks == 6
    assert again.top.tobytes() == uninterrupted.top[2:8].tobytes()


def test_a_store_without_top_values_is_refused(problem, key, tmp_path, monkeypatch):
    run = dict(key=key, blocks=3, block_size=40)
    old = tmp_path / "old.npz"
    block_maxima(problem, DESIGN, store=old, **run)
    with np.load(old) as data:
        arrays = {name: data[name] for name in data.files if name != "top"}
    np.savez(old, **arrays)  # as an assay without top values wrote it
    with pytest.raises(ValueError, match=r"no top values.*delete it .*or pass another store="):
        block_maxima(problem, DESIGN, store=old, **run)
    # a store that keeps another number of top values is refused the same way
    other = tmp_path / "other.npz"
    # (`assay.certify` is also the name of a function in `assay`: import the module by name)
    planning = importlib.import_module("assay.certify.planning")  # where a job's top count is
    monkeypatch.setattr(planning, "TOP_VALUES", 8)
    assert block_maxima(problem, DESIGN, store=other, **run).top.shape == (3, 8)
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"shape \(3, 8\).*keeps the 16 largest"):
        block_maxima(problem, DESIGN, store=other, **run)


def test_exceedances_count_the_samples_above_a_threshold(problem, key):
    blocks, size = 6, 200
    result = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=blocks, block_size=size)
    samples = np.stack([wavy_samples(problem, key, b, size) for b in range(blocks)])
    ordered = np.sort(samples.ravel())
    seen = set()
    for quantile in (0.3, 0.9, 0.95, 0.97, 0.99, 0.999):
        # midway between two samples, far from either next to the ulps NumPy and XLA differ by
        j = int(quantile * ordered.size)
        threshold = 0.5 * (ordered[j - 1] + ordered[j])
        above = (samples > threshold).sum(axis=1)
        count, exact = result.exceedances(threshold)
        # each block contributes its count, or the 16 kept when it has at least 16 above
        assert count == int(np.minimum(above, 16).sum())
        assert exact == bool(np.all(above < 16))
        if exact:
            assert count == int(above.sum())
        else:
            assert count < int(above.sum())
        seen.add(exact)
    assert seen == {True, False}  # both cases were met
    assert result.exceedances(np.inf) == (0, True)
    # a block of at most TOP_VALUES samples is counted exactly, whatever the threshold
    small = block_maxima(problem, DESIGN, key=key, blocks=4, block_size=16)
    assert small.exceedances(-1e300) == (64, True)


def test_exceedances_count_failures_as_above_every_threshold(key):
    problem = failing_problem()
    result = block_maxima(problem, DESIGN, key=key, blocks=20, block_size=50, nonfinite="inf")
    assert result.exceedances(1e300) == (result.total_failures, True)


def test_exceedances_refuse_a_threshold_that_is_not_a_number(problem, key):
    result = block_maxima(problem, DESIGN, key=key, blocks=2, block_size=4)
    for bad in (np.nan, "2.0", None, True, [1.0, 2.0]):
        with pytest.raises(ValueError, match="threshold must be a real number"):
            result.exceedances(bad)
    assert result.exceedances(np.float32(10.0)) == (0, True)


def test_top_slopes_are_each_blocks_largest_slopes(key):
    problem = simple_problem()
    result = slope_maxima(problem, DESIGN, key=key, blocks=3, block_size=30, start=2)
    assert result.top.shape == (3, 16)
    for position, b in enumerate(result.block_indices):
        phis = problem.sample_exogenous(jax.random.fold_in(key, int(b)), 60)
        a, u = np.asarray(phis["a"]), np.asarray(phis["b"])
        values = a + u  # theta = 1: the same float64 sums the simulator makes
        slopes = np.abs(values[:30] - values[30:]) / np.hypot(a[:30] - a[30:], u[:30] - u[30:])
        # numerators are the same bits; the norms differ by an ulp or two at most
        np.testing.assert_allclose(result.top[position], descending(slopes, 16), rtol=1e-12)
    assert result.top[:, 0].tobytes() == result.maxima.tobytes()
    chunked = slope_maxima(
        problem, DESIGN, key=key, blocks=3, block_size=30, start=2, chunk_blocks=2
    )
    assert chunked.top.tobytes() == result.top.tobytes()


_TWO_DEVICES_TOP = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpyro.distributions as dist
    jax.config.update("jax_enable_x64", True)
    from assay.certify.sampling import block_maxima, slope_maxima
    from assay.problem import DesignProblem
    problem = DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
        metrics={"wavy": lambda trace: jnp.sin(3.0 * trace) * jnp.exp(trace)},
    )
    worst = block_maxima(problem, jnp.array([1.0]), key=jax.random.key(0), metric="wavy",
                         blocks=11, block_size=37, chunk_blocks=3)
    slopes = slope_maxima(problem, jnp.array([1.0]), key=jax.random.key(0), blocks=5,
                          block_size=37)
    print(worst.devices, worst.top.tobytes().hex(), slopes.top.tobytes().hex())
    """
)


def test_two_host_devices_give_identical_top_values(problem, key):
    environment = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    environment.pop("JAX_PLATFORMS", None)
    completed = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES_TOP],
        env=environment,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    devices, worst_hex, slopes_hex = completed.stdout.split()
    assert devices == "2"
    worst = block_maxima(problem, DESIGN, key=key, metric="wavy", blocks=11, block_size=37)
    slopes = slope_maxima(problem, DESIGN, key=key, blocks=5, block_size=37)
    assert worst_hex == worst.top.tobytes().hex()
    assert slopes_hex == slopes.top.tobytes().hex()


def test_the_non_finite_error_quotes_the_first_failed_draws(key):
    problem = failing_problem()
    with pytest.raises(ValueError, match="nonfinite='inf'") as error:
        block_maxima(problem, DESIGN, key=key, blocks=20, block_size=50)
    first = next(
        b
        for b in range(20)
        if jnp.any(problem.sample_exogenous(jax.random.fold_in(key, b), 50)["a"] > 2.2)
    )
    a = np.asarray(problem.sample_exogenous(jax.random.fold_in(key, first), 50)["a"])
    runs = np.flatnonzero(a > 2.2)[:3]
    shown = "; ".join(f"run {r} drew a={a[r]:.6g}" for r in runs)
    assert f"in block {first}, {shown} (run r is draw r of " in str(error.value)
    assert f"problem.sample_exogenous(jax.random.fold_in(key, {first}), 50))" in str(error.value)


def test_the_non_finite_slope_error_quotes_both_draws_of_a_pair(key):
    problem = failing_problem()
    with pytest.raises(ValueError, match="nonfinite='inf'") as error:
        slope_maxima(problem, DESIGN, key=key, blocks=20, block_size=50)

    def failed_pairs(block):
        a = np.asarray(problem.sample_exogenous(jax.random.fold_in(key, block), 100)["a"])
        return a, np.flatnonzero((a[:50] > 2.2) | (a[50:] > 2.2))

    first = next(b for b in range(20) if failed_pairs(b)[1].size)
    a, failed = failed_pairs(first)
    pair = failed[0]
    assert f"in block {first}, pair {pair} drew (a={a[pair]:.6g}) and (a={a[50 + pair]:.6g})" in (
        str(error.value)
    )


def test_a_seed_as_key_gets_the_key_hint(problem):
    with pytest.raises(ValueError, match=r"pass jax\.random\.key\(0\)"):
        block_maxima(problem, DESIGN, key=0, blocks=2, block_size=3)


# --- the store belongs to one problem -----------------------------------------------------------


def test_a_store_of_another_problem_is_refused_and_says_what_differs(problem, key, tmp_path):
    import dataclasses

    from assay.fingerprint import problem_fingerprint

    store = tmp_path / "maxima.npz"
    block_maxima(problem, DESIGN, key=key, blocks=3, block_size=8, store=store)
    scaled = dataclasses.replace(problem, cost=lambda trace: 100.0 * trace)
    with pytest.raises(ValueError, match="belongs to a different run") as error:
        block_maxima(scaled, DESIGN, key=key, blocks=3, block_size=8, store=store)
    assert "another problem: the cost" in str(error.value)
    assert "delete it" in str(error.value)
    # the same problem built again (new function objects, same code) resumes
    again = block_maxima(simple_problem(), DESIGN, key=key, blocks=3, block_size=8, store=store)
    assert again.resumed_blocks == 3
    assert again.problem_fingerprint == problem_fingerprint(problem)


def test_a_store_without_a_fingerprint_is_refused(problem, key, tmp_path):
    import json

    store = tmp_path / "maxima.npz"
    block_maxima(problem, DESIGN, key=key, blocks=3, block_size=8, store=store)
    with np.load(store) as saved:
        arrays = {name: saved[name] for name in saved.files}
    identity = json.loads(str(arrays["identity"]))
    del identity["problem"]  # as an assay from before fingerprints wrote it
    arrays["identity"] = np.asarray(json.dumps(identity, sort_keys=True))
    np.savez(store, **arrays)
    with pytest.raises(ValueError, match="without a problem fingerprint") as error:
        block_maxima(problem, DESIGN, key=key, blocks=3, block_size=8, store=store)
    assert "delete it" in str(error.value)
