"""The library checker (``python -m stages.register.check``) and the library layout rules.

A real-layout library is checked without running the DAG: every problem is one line naming
its file (the layout, a scan folder's files and ``scan.json``, the landmark order against the
model's), the exit status says whether there was one, and a good library passes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from stages.errors import InputError
from stages.landmarks import IBUG_GROUPS
from stages.library import library_rows
from stages.register.check import check_library, main
from tests.conftest import ROOT

QUIET = {"progress": lambda *_: None}


@pytest.fixture(scope="module")
def library(demo_model, tmp_path_factory):
    """Two simulated identities (64 px), one with a smile: a good library."""
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    root = tmp_path_factory.mktemp("library") / "lib"
    for i, name in enumerate(["ann", "bob"]):
        posed = {"smile": DEFAULT_POSED_EXPRESSIONS["smile"]} if i == 0 else {}
        simulate_identity(demo_model, name, root, seed=i, identity_index=i, expressions=posed,
                          texture_size=64, **QUIET)  # fmt: skip
        shutil.rmtree(root / name / "truth")  # what a scanning lab delivers
    return root


def _copy(library, tmp_path):
    dst = tmp_path / "lib"
    shutil.copytree(library, dst)
    return dst


def test_good_library_passes(library, demo_model, capsys):
    assert check_library(library, demo_model, **QUIET) == []
    assert main([str(library), "--quiet"]) == 0
    assert capsys.readouterr().out.strip() == f"{library}: OK"


def test_every_problem_is_one_line_naming_its_file(library, demo_model, tmp_path, capsys):
    lib = _copy(library, tmp_path)
    os.rename(lib / "bob" / "neutral", lib / "bob" / "Neutral")  # case variant
    (lib / "ann" / "smile" / "scan.json").write_text('{"albedo": {"colour_space": "aces"}}')
    lm_path = lib / "ann" / "neutral" / "landmarks.json"
    lm = json.loads(lm_path.read_text())
    order = [7, 0, 5, 6, 1, 2, 3, 4, 8]  # whole groups in another order
    lm["points"] = np.asarray(lm["points"])[
        np.concatenate([np.arange(*IBUG_GROUPS[i][1:]) for i in order])
    ].tolist()
    lm_path.write_text(json.dumps(lm))
    obj = lib / "ann" / "neutral" / "scan.obj"
    problems = check_library(lib, demo_model, **QUIET)
    assert len(problems) == 3, [str(p) for p in problems]
    text = [str(p) for p in problems]  # the layout first, then the scans in folder order
    assert text[0] == f"{lib / 'bob'}: identity folder has no neutral/ scan (found Neutral/: " \
        "names are case-sensitive)"  # fmt: skip
    assert text[1].startswith(f"{lm_path}: the landmarks lie ")
    assert "whole iBUG groups in another order (outer_lip at 0-11" in text[1]
    assert text[2].startswith(f"{lib / 'ann' / 'smile' / 'scan.json'}: scan metadata albedo")
    assert main([str(lib), "--quiet"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[:3] == text and out[3] == f"3 problems in {lib}"
    # a cut OBJ: the last face without its line end
    obj.write_bytes(obj.read_bytes().rstrip(b"\n")[:-1])
    problems = check_library(lib, demo_model, **QUIET)
    assert any(f"{obj}:" in str(p) and "ends inside a record" in str(p) for p in problems)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda d: os.mkdir(d / "ann" / "Smile"), r"scan folders 'Smile' and 'smile' differ only"),
        (lambda d: os.symlink(d / "ann" / "loop", d / "ann" / "loop"),
         r"broken or looping symbolic link"),
        (lambda d: os.mkdir(d / "Ann"), r"identity names 'Ann' and 'ann' differ only in case"),
    ],
)  # fmt: skip
def test_layout_problems(library, tmp_path, make, message):
    lib = _copy(library, tmp_path)
    make(lib)
    if (lib / "Ann").exists():
        os.mkdir(lib / "Ann" / "neutral")
    with pytest.raises(InputError, match=message):
        library_rows(lib)
    problems = []
    rows = library_rows(lib, problems)
    assert len(problems) == 1 and re.search(message, str(problems[0]))
    assert "bob" in [r["identity"] for r in rows]


def test_checker_is_an_entry_point(library):
    proc = subprocess.run(
        [sys.executable, "-m", "stages.register.check", str(library), "--quiet"],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith(": OK")
