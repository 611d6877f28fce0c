"""Multi-seed sweeps: rows match direct optimizations, and Ray gives the same table."""

import jax
import numpy as np
import pytest

import _ray  # tests/_ray.py (pytest puts tests/ on the path)
from assay.cases import load_problem
from assay.optimize import optimize
from assay.sweep import sweep

ray_executor = _ray.ray_executor  # the session's Ray instance (a fixture)

SETTINGS = dict(samples=16, max_iterations=4)


def test_rows_are_the_optimizations_of_their_seeds():
    progress = []
    result = sweep("toy", {}, [3, 1], progress=lambda d, t: progress.append((d, t)), **SETTINGS)
    assert [row.seed for row in result.rows] == [3, 1]
    assert progress == [(1, 2), (2, 2)]
    direct = optimize(load_problem("toy"), key=jax.random.fold_in(jax.random.key(1), 0), **SETTINGS)
    row = result.rows[1]
    assert row.objective == direct.objective
    assert np.array_equal(row.design, np.asarray(direct.design))
    assert row.status == direct.status and row.evaluations == direct.evaluations
    assert result.rows[0].objective != row.objective
    table = result.table()
    assert set(table[0]) == {
        "seed",
        "objective",
        "mean",
        "variance",
        "status",
        "iterations",
        "evaluations",
        "time",
        "design",
    }
    assert result.best.objective == min(r.objective for r in result.rows)
    assert result.to_dict()["executor"] == "local"


def test_bad_arguments():
    for kwargs, match in [
        (dict(seeds=[]), "at least one seed"),
        (dict(seeds=[1, 1]), "distinct"),
        (dict(seeds=[-1]), "integers >= 0"),
        (dict(seeds=[0], key=1), "does not take 'key'"),
        (dict(seeds=[0], steps=3), "unknown optimize argument 'steps'"),
    ]:
        with pytest.raises(ValueError, match=match):
            sweep("toy", {}, **kwargs)
    with pytest.raises(ValueError, match="unknown case"):
        sweep("nope", {}, [0])


def test_a_sweep_on_ray_gives_the_local_table(ray_executor):
    local = sweep("toy", None, [0, 1, 2], **SETTINGS)
    progress = []
    remote = sweep(
        "toy",
        None,
        [0, 1, 2],
        executor=ray_executor,
        progress=lambda *p: progress.append(p),
        **SETTINGS,
    )
    assert remote.executor == "ray (2 workers, local)"
    assert sorted(progress) == [(1, 3), (2, 3), (3, 3)]
    assert [row.seed for row in remote.rows] == [0, 1, 2]
    for a, b in zip(local.table(), remote.table(), strict=True):
        a.pop("time"), b.pop("time")
        assert a == b
    assert len({row.objective for row in remote.rows}) == 3  # the seeds differ
