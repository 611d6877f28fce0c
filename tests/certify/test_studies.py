"""Coverage studies and batteries kept in a JSON file: what is saved, resumed and studied again.

The studies themselves are stood in for (their numbers are `test_coverage.py`'s), so these
tests see only what the store does: which keys each parent or cell gets, what is saved after
each, what a second call reads back, and that a store of other settings is refused.
"""

import json

import jax
import numpy as np
import pytest

from assay import _keys
from assay.certify import coverage
from assay.certify.coverage import BATTERIES, BatteryCell, CoverageResult, RuleCoverage
from assay.certify.studies import coverage_studies, read_battery_store, run_stored_battery


class Stopped(KeyboardInterrupt):
    pass


def rule(name):
    return RuleCoverage(name, 19, 20, 0, 0.95, 0.75, 0.99, 1.1)


@pytest.fixture
def studied(monkeypatch):
    """Stands in for `coverage_study`: records (parent, key data); the parent "pareto"
    interrupts."""
    calls = []

    def study(parent, *, key, block_size, blocks, repetitions, content, confidence, method,
              executor):  # fmt: skip
        data = np.asarray(jax.random.key_data(key)).tolist()
        calls.append((parent, data))
        if parent == "pareto":
            raise Stopped
        return CoverageResult(
            parent, block_size, blocks, repetitions, content, confidence, method, 1.0,
            {name: rule(name) for name in coverage.STUDY_RULES},
        )  # fmt: skip

    monkeypatch.setattr(coverage, "coverage_study", study)
    return calls


SETTINGS = dict(block_size=50, blocks=30, repetitions=4)


def key_data(key):
    return np.asarray(jax.random.key_data(key)).tolist()


def test_each_parent_has_the_key_of_its_place_in_the_parents_and_is_saved(tmp_path, studied):
    store = tmp_path / "coverage.json"
    results = coverage_studies(["gev0", "normal"], seed=3, store=store, **SETTINGS)
    places = {name: i for i, name in enumerate(coverage.PARENTS)}
    assert studied == [
        ("gev0", key_data(_keys.coverage_key(3, places["gev0"]))),
        ("normal", key_data(_keys.coverage_key(3, places["normal"]))),
    ]
    assert list(results) == ["gev0", "normal"]
    assert results["normal"]["seed"] == 3 and results["normal"]["key_index"] == places["normal"]
    assert json.loads(store.read_text()) == results
    assert coverage_studies(["gev0", "normal"], seed=3, **SETTINGS) == results  # no store


def test_a_second_call_reads_back_what_matches_and_refuses_other_settings(tmp_path, studied):
    store = tmp_path / "coverage.json"
    first = coverage_studies(["gev0", "normal"], seed=3, store=store, **SETTINGS)
    studied.clear()
    again = coverage_studies(["gev0", "normal"], seed=3, store=store, **SETTINGS)
    assert studied == [] and again == first
    # a parent asked for alone has its key still: read back, and the store keeps the other
    alone = coverage_studies(["normal"], seed=3, store=store, **SETTINGS)
    assert studied == [] and alone == {"normal": first["normal"]}
    # a new parent is studied and added
    coverage_studies(["gev0.2", "normal"], seed=3, store=store, **SETTINGS)
    assert [parent for parent, _ in studied] == ["gev0.2"]
    saved = store.read_text()
    assert sorted(json.loads(saved)) == ["gev0", "gev0.2", "normal"]
    # another setting: refused before any study, the store as it was
    studied.clear()
    with pytest.raises(ValueError, match=r"'gev0' studied with blocks 30 \(not 40\); delete"):
        coverage_studies(["gev0"], seed=3, store=store, **{**SETTINGS, "blocks": 40})
    assert studied == [] and store.read_text() == saved
    with pytest.raises(ValueError, match="unknown parents \\['cauchy'\\]"):
        coverage_studies(["cauchy"], seed=3, store=store, **SETTINGS)


def test_an_interrupted_study_keeps_the_parents_it_finished(tmp_path, studied):
    store = tmp_path / "coverage.json"
    with pytest.raises(KeyboardInterrupt):
        coverage_studies(["gev0", "pareto", "normal"], seed=0, store=store, **SETTINGS)
    assert list(json.loads(store.read_text())) == ["gev0"]


@pytest.mark.parametrize("text", ["[1, 2]", "{not json"])
def test_a_store_that_is_not_a_json_object_is_refused(tmp_path, studied, text):
    store = tmp_path / "coverage.json"
    store.write_text(text)
    with pytest.raises(ValueError, match=r"cannot read .*coverage\.json; delete it or choose"):
        coverage_studies(["gev0"], seed=0, store=store, **SETTINGS)
    assert studied == [] and store.read_text() == text


# --- batteries ----------------------------------------------------------------------------------


@pytest.fixture
def cells(monkeypatch):
    """Stands in for `battery_cell`: records (cell, key data); the cell "stop" interrupts."""
    calls = []

    def cell(parent, *, key, block_size, blocks, repetitions, content, confidence, pot):
        calls.append((coverage.cell_name(parent, block_size, blocks), key_data(key)))
        if len(calls) == stop_at[0]:
            raise Stopped
        return BatteryCell(
            parent, 0.0, block_size, blocks, repetitions, 1.0,
            rule("guarded"), rule("calibrated"), rule("order"),
            {"calibrated": 1, "order": 0, "none": 0}, 0.1,
        )  # fmt: skip

    stop_at = [0]
    monkeypatch.setattr(coverage, "battery_cell", cell)
    return calls, stop_at


QUICK = [coverage.cell_name(parent, 100, 200) for parent in BATTERIES["quick"][0]]


def test_a_battery_is_saved_after_every_cell_and_resumed(tmp_path, cells):
    calls, stop_at = cells
    store = tmp_path / "battery.json"
    stop_at[0] = 3
    with pytest.raises(KeyboardInterrupt):
        run_stored_battery("quick", seed=1, level=0.9, store=store)
    saved = json.loads(store.read_text())
    assert saved["identity"] == {"battery": "quick", "level": 0.9, "seed": 1}
    assert list(saved["cells"]) == QUICK[:2]
    # cell i has fold_in(battery_key(seed), i), whichever cells ran before
    key = _keys.battery_key(1)
    assert calls[2] == (QUICK[2], key_data(jax.random.fold_in(key, 2)))

    done = read_battery_store(store, "quick", level=0.9, seed=1)
    assert list(done) == QUICK[:2] and isinstance(done[QUICK[0]], BatteryCell)
    calls.clear()
    stop_at[0] = 0
    finished = run_stored_battery("quick", seed=1, level=0.9, store=store, done=done)
    assert [name for name, _ in calls] == QUICK[2:]
    assert calls[0][1] == key_data(jax.random.fold_in(key, 2))
    assert list(finished) == QUICK and list(json.loads(store.read_text())["cells"]) == QUICK


def test_a_store_of_another_battery_is_refused(tmp_path, cells):
    store = tmp_path / "battery.json"
    run_stored_battery("quick", seed=1, level=0.9, store=store)
    assert read_battery_store(tmp_path / "none.json", "quick", level=0.9, seed=1) == {}
    for name, level, seed in [("full", 0.9, 1), ("quick", 0.97, 1), ("quick", 0.9, 2)]:
        with pytest.raises(ValueError) as error:
            read_battery_store(store, name, level=level, seed=seed)
        assert "holds another battery ({'battery': 'quick', 'level': 0.9, 'seed': 1})" in str(
            error.value
        )
        assert str(error.value).endswith("delete it or give another --out")
