"""Full ``all`` runs on a library with two bad neutral scans: they never reach a graft or a render.

Three identities of a real-layout library (simulated, then written as a lab delivers them: no
truth). Two neutrals carry landmarks in another order. With ``registration.on_fail: refuse``
(the default) their registrations stop, each with one message in its log naming the scan and
the problem; everything that needs them (their expression scans, wrinkle maps, grafts, the
render pool and the shards) never runs, and the good identity's registration still finishes
(``--keep-going``). With ``registration.on_fail: warn`` the run finishes with their
registrations flagged, and the graft candidates, the graft selections, the render pool and
the renders leave them out.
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


def _lab(demo_model, work, with_smile, names, extra=""):
    """A real-layout library (no truth) of ``names`` in ``work/lab``; ann's and bob's
    neutral landmarks listed by whole groups in reverse order; its tiny config lab.yaml."""
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    lib = work / "lab"
    smile = {"smile": DEFAULT_POSED_EXPRESSIONS["smile"]}
    for i, name in enumerate(names):
        simulate_identity(demo_model, name, lib, seed=i, identity_index=i,
                          expressions=smile if name in with_smile else {}, texture_size=64,
                          **QUIET)  # fmt: skip
        shutil.rmtree(lib / name / "truth")
    for bad in ("ann", "bob"):
        path = lib / bad / "neutral" / "landmarks.json"
        doc = json.loads(path.read_text())
        doc["points"] = np.asarray(doc["points"])[REVERSED].tolist()
        path.write_text(json.dumps(doc))
    (work / "config" / "lab.yaml").write_text(
        f"scans:\n  source: lab\n  texture_size: 64\n{extra}"
        "render_shards:\n  count: 1\n  images_per_shard: 4\n  variants: [base, full]\n"
        "render:\n  resolution: 32\n  samples: 1\n"
        "showcase:\n  enabled: false\nfidelity:\n  enabled: false\nevaluate:\n  enabled: false\n"
    )


def test_two_bad_neutrals_stop_before_any_graft_or_render(demo_model, tmp_path):
    work = copy_workflow(tmp_path / "work")
    _lab(demo_model, work, ["ann"], ["ann", "bob", "cy"])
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


def test_warn_mode_flags_bad_neutrals_and_leaves_them_out(demo_model, tmp_path):
    """With ``registration.on_fail: warn`` the run finishes; the two flagged identities are in
    no graft candidate listing, no graft selection, no render pool and no render."""
    import csv

    work = copy_workflow(tmp_path / "work")
    # ann and cy have a smile scan
    _lab(demo_model, work, ["ann", "cy"], ["ann", "bob", "cy", "dee"],
         "registration:\n  on_fail: warn\n")  # fmt: skip
    run_snakemake(work, "all", "--configfile", "config/lab.yaml")
    results = work / "results"
    for bad in ("ann", "bob"):
        log = (work / "logs" / "register_scan" / bad / "neutral.log").read_text()
        assert "quality gate: FAILED" in log and "landmark_residual" in log
        report = json.loads((results / "registered" / bad / "neutral.json").read_text())
        assert report["gate"]["passed"] is False
    candidates = json.loads((results / "graft" / "_candidates.json").read_text())
    assert list(candidates["candidates"]) == ["cy"] and list(candidates["excluded"]) == ["ann"]
    for target in ("bob", "dee"):
        selection = json.loads((results / "graft" / f"{target}.json").read_text())
        assert selection["source"] == "cy" and list(selection["table"]) == ["cy"]
    pool = json.loads((results / "renders" / "texture_pool.json").read_text())
    assert pool["identities"] == ["cy", "dee"] and sorted(pool["excluded"]) == ["ann", "bob"]
    assert not any("/ann/" in p or "/bob/" in p for p in pool["bytes"])
    for variant in ("base", "full"):
        (shard,) = (results / "renders" / variant).iterdir()
        with open(shard / "metadata.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 4 and {r["identity"] for r in rows} <= {"cy", "dee"}
    log = (work / "logs" / "list_render_pool" / "pool.log").read_text()
    assert "left out, flagged by the registration quality gate: ann" in log
