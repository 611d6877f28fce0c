"""Multi-seed sweeps: rows match direct optimizations, and Ray gives the same table."""

import json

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
        "message",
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


def test_a_sweep_store_keeps_finished_seeds_and_resumes(tmp_path, monkeypatch):
    import assay.sweep

    store = tmp_path / "sweep.json"
    complete = sweep("toy", {}, [0, 1, 2], **SETTINGS)
    real_task = assay.sweep.optimization_task
    ran = []

    def stop_at_the_third_seed(context, item):
        ran.append(item[2])
        if len(ran) == 3:
            raise KeyboardInterrupt
        return real_task(context, item)

    monkeypatch.setattr(assay.sweep, "optimization_task", stop_at_the_third_seed)
    with pytest.raises(KeyboardInterrupt):
        sweep("toy", {}, [0, 1, 2], store=store, **SETTINGS)
    assert [row["seed"] for row in json.loads(store.read_text())["rows"]] == [0, 1]

    ran.clear()
    progress = []

    def count(context, item):
        ran.append(item[2])
        return real_task(context, item)

    monkeypatch.setattr(assay.sweep, "optimization_task", count)
    resumed = sweep(
        "toy", {}, [0, 1, 2], store=store, progress=lambda d, t: progress.append((d, t)), **SETTINGS
    )
    assert ran == [2]
    assert progress == [(2, 3), (3, 3)]
    for got, want in zip(resumed.table(), complete.table(), strict=True):
        assert {k: v for k, v in got.items() if k != "time"} == {
            k: v for k, v in want.items() if k != "time"
        }
    np.testing.assert_array_equal(resumed.rows[0].design, complete.rows[0].design)


def test_a_sweep_store_of_other_settings_is_refused(tmp_path):
    store = tmp_path / "sweep.json"
    sweep("toy", {}, [0], store=store, **SETTINGS)
    with pytest.raises(ValueError, match="another problem or other settings"):
        sweep("toy", {}, [0], store=store, **{**SETTINGS, "samples": 8})
    store.write_text("not json")
    with pytest.raises(ValueError, match="cannot read the sweep store"):
        sweep("toy", {}, [0], store=store, **SETTINGS)
