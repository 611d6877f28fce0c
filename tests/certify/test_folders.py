"""`certificate_folder`: a certificate's default folder names everything its blocks depend on."""

import jax.numpy as jnp

from assay.cases import load_problem
from assay.certify.folders import certificate_folder

BASE = dict(metric="cost", vary=None, seed=0, block_size=1000, precision="double")


def folder(command="certify", case="toy", options=None, design=None, **changes):
    problem = load_problem("toy")
    design = problem.design if design is None else design
    return certificate_folder(command, case, options or {}, problem, design, **{**BASE, **changes})


def test_the_same_certification_gets_the_same_folder():
    assert folder() == folder()
    assert folder().parent.as_posix() == "runs" and folder().name.startswith("certify-toy-")
    assert folder("sensitivity").name.startswith("sensitivity-toy-")
    # the varied names in any order, and the default: every name that is not frozen
    assert folder(vary=["noise", "initial_state"]) == folder(vary=None)


def test_whatever_the_blocks_depend_on_changes_the_folder():
    others = [
        folder(options={"gain": 1.0}),
        folder(design=jnp.array([2.0])),
        folder(metric="peak"),
        folder(vary=["noise"]),
        folder(seed=1),
        folder(block_size=10),
        folder(precision="single"),
    ]
    hashes = {path.name.rpartition("-")[2] for path in [folder(), *others]}
    assert len(hashes) == len(others) + 1


def test_a_problem_file_is_named_by_its_stem_and_known_by_its_full_path(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")
    relative = folder(case="../mine.py:make")
    assert relative.name.startswith("certify-mine-")
    assert relative == folder(case=f"{tmp_path}/mine.py:make")
    assert relative != folder(case=f"{tmp_path}/mine.py:other")
    assert relative != folder(case=f"{tmp_path}/sub/mine.py:make")
