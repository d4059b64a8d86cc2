"""A full ``all`` run on a library with two bad neutral scans: they never reach a graft or a render.

Three identities of a real-layout library (simulated, then written as a lab delivers them: no
truth). Two neutrals carry landmarks in another order. With ``registration.on_fail: refuse``
(the default) their registrations stop, each with one message in its log naming the scan and
the problem; everything that needs them (their expression scans, wrinkle maps, grafts, the
render pool and the shards) never runs, and the good identity's registration still finishes
(``--keep-going``).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from stages.landmarks import IBUG_GROUPS
from tests.conftest import copy_workflow, run_snakemake

pytestmark = pytest.mark.slow

QUIET = {"progress": lambda *_: None}
REVERSED = np.concatenate([np.arange(a, b) for _, a, b in IBUG_GROUPS[::-1]])


def test_two_bad_neutrals_stop_before_any_graft_or_render(demo_model, tmp_path):
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    work = copy_workflow(tmp_path / "work")
    lib = work / "lab"
    for i, name in enumerate(["ann", "bob", "cy"]):
        posed = {"smile": DEFAULT_POSED_EXPRESSIONS["smile"]} if name == "ann" else {}
        simulate_identity(demo_model, name, lib, seed=i, identity_index=i, expressions=posed,
                          texture_size=64, **QUIET)  # fmt: skip
        shutil.rmtree(lib / name / "truth")
    for bad in ("ann", "bob"):
        path = lib / bad / "neutral" / "landmarks.json"
        doc = json.loads(path.read_text())
        doc["points"] = np.asarray(doc["points"])[REVERSED].tolist()
        path.write_text(json.dumps(doc))
    (work / "config" / "lab.yaml").write_text(
        "scans:\n  source: lab\n  texture_size: 64\n"
        "render_shards:\n  count: 1\n  images_per_shard: 1\n  variants: [base, full]\n"
        "render:\n  resolution: 32\n  samples: 1\n"
        "showcase:\n  enabled: false\nevaluate:\n  enabled: false\n"
    )
    proc = run_snakemake(work, "all", "--keep-going", "--configfile", "config/lab.yaml",
                         check=False)  # fmt: skip
    assert proc.returncode != 0
    for bad in ("ann", "bob"):
        log = (work / "logs" / "register_scan" / bad / "neutral.log").read_text()
        errors = [ln for ln in log.splitlines() if "] error: " in ln]
        assert len(errors) == 1, log[-2000:]
        assert f"lab/{bad}/neutral/scan.obj" in errors[0]
        assert "landmark_residual (rigid)" in errors[0] and "whole iBUG groups" in errors[0]
        assert not (work / "results" / "registered" / bad / "neutral.npz").exists()
    results = work / "results"
    assert (results / "registered" / "cy" / "neutral.npz").exists()  # the good one finished
    assert not (results / "registered" / "ann" / "smile.npz").exists()
    for never in ("wrinkles", "graft", "renders"):
        made = (
            [p for p in (results / never).rglob("*") if p.is_file()]
            if (results / never).exists()
            else []
        )
        assert made == [], made
