"""The demo DAG end to end on tiny data, checked against the simulator's truth."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.conftest import copy_workflow, run_snakemake

CONFIG = """\
atlas:
  preview_size: 128
scans:
  identities: 2
  expression_identities: 1
  expressions: [surprise, frown, blink]
  texture_size: 512
render_shards:
  count: 1
  images_per_shard: 4
  variants: [base, full]
render:
  resolution: 256
  samples: 8
  expression: {blink_share: 0.3, wink_share: 0.0, squint_share: 0.3, neutral_share: 0.3}
fidelity:
  novel: 1
  framings: {own: {}, face: {framing: {mode: face}}}
"""
EXPRESSIONS = ("surprise", "frown", "blink")
#: What the scanned expressions' rendered wrinkles reach against the true wrinkles on all face
#: pixels (measured here: correlation median 0.91, gains 0.42-0.71; docs/fidelity.md): a
#: render without the wrinkles scores 0 on both.
FIDELITY_CORRELATION = 0.8
FIDELITY_GAIN = (0.3, 1.3)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    work = copy_workflow(tmp_path_factory.mktemp("pipeline"))
    (work / "config" / "tiny.yaml").write_text(CONFIG)
    targets = [
        "results/wrinkles/id000/manifest.json",
        "results/registered/id001/neutral.npz",
        "results/renders/full/1-of-1",
        "results/fidelity/fidelity.csv",
    ]
    run_snakemake(work, *targets, "--configfile", "config/tiny.yaml")
    return work


def test_registered_meshes_match_the_truth(pipeline):
    from stages.facemodel import load
    from stages.simulate import load_truth

    model = load(pipeline / "results/model/face_model.npz")
    face = model.regions["face"]
    diag = np.linalg.norm(np.ptp(model.template[face], axis=0))
    for identity, scan in [("id000", "neutral"), ("id000", "surprise"), ("id001", "neutral")]:
        reg = np.load(pipeline / f"results/registered/{identity}/{scan}.npz")["vertices"]
        truth = load_truth(pipeline / f"results/scans/{identity}", scan)["vertices"]
        err = np.linalg.norm(reg - truth, axis=1)[face] / diag
        print(
            f"{identity}/{scan}: median {100 * np.median(err):.3f}% p95 {100 * np.percentile(err, 95):.3f}%"
        )
        assert np.median(err) < 0.005 and np.percentile(err, 95) < 0.015, (identity, scan)


def test_fine_mask_finds_the_artefacts(pipeline):
    """The fine mask, from the pipeline's own clean neutral, against the true artefacts."""
    from stages.simulate.scores import fine_mask_scores

    s = fine_mask_scores(pipeline / "results", "id000")
    print(s)
    assert s["iou"] >= 0.7, s
    assert s["area_ratio"] <= 2.0, s
    # the clean neutral is the repaired baked neutral: outside the repaired texels it is the
    # baked raw neutral, bit for bit
    from stages.imageio import read_image

    report = (pipeline / "results/textures_clean/id000/neutral/repair.json").read_text()
    assert '"edit layer"' in report
    raw = read_image(pipeline / "results/textures/id000/neutral/albedo.1001.exr")
    clean = read_image(pipeline / "results/textures_clean/id000/neutral/albedo.1001.exr")
    edit = read_image(pipeline / "results/textures/id000/neutral/edit.1001.png")[..., 0]
    same = edit < 0.5
    np.testing.assert_array_equal(raw[same], clean[same])
    assert np.abs(raw[~same] - clean[~same]).mean() > 0.02


def test_wrinkles_survive_cleanup(pipeline):
    """Cleanup keeps the expression's wrinkles: what baking delivered is still there after it."""
    from stages.simulate.scores import wrinkle_corr

    for e in EXPRESSIONS:
        baked = wrinkle_corr(pipeline / "results", "id000", e, "baked")
        cleaned = wrinkle_corr(pipeline / "results", "id000", e, "cleaned")
        print(f"{e}: corr with the true wrinkles, baked {baked:.3f}, cleaned {cleaned:.3f}")
        # the weakest signal, blink (0.01 mm RMS), lies at 0.79-0.83 over the runs measured;
        # a mask that swallows the face gives 0.01-0.10
        assert baked >= 0.75, e
        assert cleaned >= max(baked - 0.03, 0.75), e


def test_wrinkle_residual_is_what_the_correlation_misses(pipeline, tmp_path):
    from stages.simulate.scores import residual_figure, wrinkle_corr, wrinkle_residual

    results = pipeline / "results"
    for e in ("surprise", "blink"):
        res = wrinkle_residual(results, "id000", e)
        corr = wrinkle_corr(results, "id000", e)
        assert res["corr"] == pytest.approx(corr, abs=1e-9)
        assert res["residual_share"] == pytest.approx(1.0 - corr**2, abs=1e-6)
        assert 0.05 <= res["top5_share"] <= 1.0
        assert 0.3 < res["gain"] < 1.5, res["gain"]  # the folds arrive at about their depth
        truth, estimate, residual = res["tiles"][1001]
        np.testing.assert_allclose(estimate - truth, residual)
    img = residual_figure(res, tmp_path / "r.png", "id000 blink")
    assert (tmp_path / "r.png").is_file()
    assert img.shape[1] == 3 * truth.shape[1] and img.shape[0] > truth.shape[0]


def test_wrinkle_maps_hold_each_expressions_wrinkles(pipeline):
    import json

    from stages.simulate.scores import wrinkle_energy, wrinkle_map_corr

    results = pipeline / "results"
    manifest = json.loads((results / "wrinkles/id000/manifest.json").read_text())
    temperature = manifest["temperature"]
    scores = wrinkle_map_corr(results, "id000", EXPRESSIONS, temperature)
    print(scores)
    for e in EXPRESSIONS:
        assert scores[e]["texels"] > 500 and scores[e]["corr"] >= 0.7, (e, scores[e])
    # eye closure wrinkles: at least 0.3x the median energy of the other expressions
    energy = {e: wrinkle_energy(results, "id000", e) for e in EXPRESSIONS}
    sim = json.loads((results / "scans/id000/manifest.json").read_text())["wrinkle_energy_mm"]
    assert set(sim) == set(EXPRESSIONS)
    print(energy, sim)
    assert energy["blink"] >= 0.3 * np.median([energy["surprise"], energy["frown"]])


def test_render_shards_blend_the_wrinkles_only_where_the_face_compresses(pipeline):
    import pandas as pd

    from stages.simulate.scores import render_difference

    full = pipeline / "results/renders/full/1-of-1"
    base = pipeline / "results/renders/base/1-of-1"
    rows = render_difference(full, base)
    meta = pd.read_csv(base / "metadata.csv")
    kinds = list(meta["expression_kind"])
    comp = [
        float(np.load(base / f"{r['image'][:-4]}_weights.npz")["compression"].max()) for r in rows
    ]
    print(list(zip(kinds, comp, [(r["mean"], r["p99"]) for r in rows], strict=True)))
    neutral = [r for r, k in zip(rows, kinds, strict=True) if k == "neutral"]
    pressed = [r for r, c in zip(rows, comp, strict=True) if c > 0.5]
    assert neutral and pressed, (kinds, comp)
    assert all(r["p99"] <= 1.0 for r in neutral), neutral
    assert all(r["mean"] > 0.05 for r in pressed), pressed  # equal renders give exactly 0


def test_showcase_renders_show_the_folds(pipeline, tmp_path):
    """Frontal 256 px renders of the DAG's maps: folds where the face compresses, else nothing."""
    import yaml

    from stages.render.showcase import render_showcase
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS

    cfg = yaml.safe_load((pipeline / "config/config.yaml").read_text())
    out = render_showcase(
        pipeline / "results/model/face_model.npz",
        pipeline / "results/renders/texture_pool.json",
        tmp_path / "showcase.png",
        identity="id000",
        expressions={"surprise": DEFAULT_POSED_EXPRESSIONS["surprise"], "rest": {}},
        size=256,
        samples=8,
        config={"tension": cfg["tension"], "threads": 2},
        root=pipeline,
        progress=lambda *_: None,
    )
    print(out["stats"])
    assert out["stats"]["surprise"]["p99"] >= 10.0, out["stats"]
    assert out["stats"]["rest"]["p99"] <= 1.0, out["stats"]


@pytest.fixture(scope="module")
def real_library(tmp_path_factory):
    """A scan library on disk in the real-scan layout (no truth/), run up to the wrinkle maps."""
    from stages.facemodel.demo import build_demo_model
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    root = tmp_path_factory.mktemp("library")
    lib = root / "scans"
    model = build_demo_model()
    posed = {"smile": DEFAULT_POSED_EXPRESSIONS["smile"]}
    for i, (name, expressions) in enumerate([("ann", posed), ("bob", posed), ("cy", {})]):
        simulate_identity(
            model, name, lib, seed=5, identity_index=i, expressions=expressions,
            texture_size=128, progress=lambda *_: None,
        )  # fmt: skip
        shutil.rmtree(lib / name / "truth")  # a real library has no truth
    work = copy_workflow(root / "work")
    (work / "config" / "lib.yaml").write_text(
        f"scans:\n  source: {lib}\n  texture_size: 128\nrender_shards:\n  enabled: false\n"
        "atlas:\n  preview_size: 128\n"
    )
    targets = [f"results/wrinkles/{i}/manifest.json" for i in ("ann", "bob", "cy")]
    run_snakemake(work, *targets, "--configfile", "config/lib.yaml")
    return work, lib, targets


def test_changing_one_raw_scan_reruns_only_what_depends_on_it(real_library):
    import json

    from stages.imageio import read_image, write_image

    work, lib, targets = real_library
    source = json.loads((work / "results/graft/cy.json").read_text())["source"]
    other = ({"ann", "bob"} - {source}).pop()
    # change the content of the source identity's raw expression albedo
    path = lib / source / "smile" / "albedo.exr"
    write_image(path, read_image(path) * 0.9)
    proc = run_snakemake(work, *targets, "-n", "--configfile", "config/lib.yaml")
    out = proc.stdout + proc.stderr
    outputs = " ".join(line for line in out.splitlines() if "output:" in line)
    # that identity's registration of the scan, its cleanup and its wrinkle jobs ...
    assert f"results/registered/{source}/smile.npz" in outputs
    assert f"results/textures_clean/{source}/smile/" in outputs
    assert f"results/wrinkles/{source}/manifest.json" in outputs
    # ... and the grafted identity that uses it as source
    assert "results/wrinkles/cy/manifest.json" in outputs
    # nothing of the other identity, and no neutral registration
    assert other not in outputs
    assert f"results/registered/{source}/neutral.npz" not in outputs


# ------------------------------------------------------------------ work directory and code
TARGETS = (
    "results/wrinkles/id000/manifest.json",
    "results/registered/id001/neutral.npz",
    "results/renders/full/1-of-1",
)


def _dry_run(work):
    proc = run_snakemake(work, *TARGETS, "-n", "--configfile", "config/tiny.yaml")
    return proc.stdout + proc.stderr


def _rules_with_input(work, module: str) -> set:
    """Rules of the DAG with ``module`` among their input files (``--detailed-summary``)."""
    proc = run_snakemake(work, *TARGETS, "-D", "--configfile", "config/tiny.yaml")
    rules = set()
    for line in proc.stdout.splitlines()[1:]:
        cols = line.split("\t")
        if len(cols) > 4 and module in cols[4].split(","):
            rules.add(cols[2])
    return rules


def test_copied_work_directory_plans_nothing(pipeline, tmp_path):
    copy = tmp_path / "moved"
    shutil.copytree(pipeline, copy, symlinks=True)
    text = _dry_run(copy)
    assert "Nothing to be done" in text, text[-3000:]


@pytest.mark.parametrize("module", ["stages/tension.py", "stages/uvraster.py"])
def test_editing_a_module_reruns_the_rules_that_import_it(pipeline, tmp_path, module):
    """Exactly the rules whose import closure holds the module are planned for it.

    A rule's ``code`` parameter is the hash of its script's closure: the edit changes the
    parameter of exactly the rules whose scripts import the module (Snakemake's params
    trigger), and no source file is an input of any job.
    """
    import re

    from stages.closure import import_closure

    copy = tmp_path / "edited"
    shutil.copytree(pipeline, copy, symlinks=True)
    with open(copy / module, "a") as fh:
        fh.write("\n# edited\n")
    text = _dry_run(copy)
    # the jobs planned because their code parameter changed (a job whose inputs change too is
    # planned for those, and its reason names them)
    direct, rule = set(), None
    for line in text.splitlines():
        m = re.match(r"\s*(?:local)?(?:rule|checkpoint) (\w+):", line)
        if m:
            rule = m.group(1)
        elif rule and "reason:" in line and "Params have changed" in line:
            direct.add(rule)
    planned = set(re.findall(r"(?m)^\s*(?:local)?(?:rule|checkpoint) (\w+):", text))
    assert _rules_with_input(copy, module) == set()  # code is a parameter, not an input
    forced = run_snakemake(copy, *TARGETS, "-n", "--forceall", "--configfile", "config/tiny.yaml")
    in_dag = set(
        re.findall(r"(?m)^\s*(?:local)?(?:rule|checkpoint) (\w+):", forced.stdout + forced.stderr)
    )
    scripts = copy / "workflow" / "scripts"
    expected = {
        rule
        for rule in in_dag
        if (scripts / f"{rule}.py").exists()
        and str((copy / module).resolve()) in import_closure(scripts / f"{rule}.py", copy)
    }
    print(module, "planned for their params", sorted(direct), "planned", sorted(planned))
    assert expected and direct and direct <= expected <= planned
    assert "build_face_model" not in planned  # the face model does not use it


def test_touching_a_module_reruns_nothing(pipeline, tmp_path):
    import os

    copy = tmp_path / "touched"
    shutil.copytree(pipeline, copy, symlinks=True)
    os.utime(copy / "stages" / "tension.py")
    assert "Nothing to be done" in _dry_run(copy)


def test_dry_run_does_not_import_bpy(pipeline):
    import subprocess
    import sys

    code = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('BPY-LOADED' if 'bpy' in sys.modules else 'BPY-ABSENT'))\n"
        "from snakemake.cli import main\n"
        "sys.argv = ['snakemake', 'all', '-n', '--cores', '1', '--configfile', 'config/tiny.yaml']\n"
        "main()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=pipeline, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "BPY-ABSENT" in proc.stdout, proc.stdout[-2000:]


def test_rendered_wrinkles_follow_the_truth(pipeline):
    """The pipeline's wrinkle maps, rendered, against the simulator's own textures of the same
    expression meshes: the rendered change full - base follows the true wrinkles' change
    (truth - true_neutral) on the face pixels, at a measured share of its size."""
    import pandas as pd

    t = pd.read_csv(pipeline / "results/fidelity/fidelity.csv")
    assert set(t["framing"]) == {"own", "face"}
    # face framing: the neutral's landmarks span the drawn face share (0.65-0.75) of the
    # 256 px frame, so the footprint at the face centre is their width over that many pixels
    from stages.facemodel import load
    from stages.render.sampling import face_box_width
    from stages.simulate import load_truth

    model = load(pipeline / "results/model/face_model.npz")
    neutral = load_truth(pipeline / "results/scans/id000", "neutral")["vertices"]
    width_mm = 10.0 * face_box_width(model, neutral)
    own, face = (t[(t["framing"] == f) & (t["region"] == "all")] for f in ("own", "face"))
    share = width_mm / (256 * face["mm_per_pixel"])
    assert share.between(0.6, 0.8).all(), (width_mm, face["mm_per_pixel"].unique())
    assert (own["compression_mean"] > 0).all() and (own["compression_mean"] <= 1).all()
    print(t[t["region"] == "all"].to_string())
    t = t[t["framing"] == "own"]
    whole = t[t["region"] == "all"].set_index("expression")
    cols = ["kind", "normal_correlation", "wrinkle_normal_correlation", "wrinkle_normal_gain",
            "truth_normal_change_deg", "neutral_error_deg"]  # fmt: skip
    print(whole[cols].round(3).to_string())
    assert set(whole.index) >= set(EXPRESSIONS) and (whole["kind"] == "novel").sum() == 1
    scanned = whole.loc[list(EXPRESSIONS)]
    assert (scanned["truth_normal_change_deg"] > 0.3).all(), scanned
    assert scanned["wrinkle_normal_correlation"].median() >= FIDELITY_CORRELATION, scanned
    assert scanned["wrinkle_normal_gain"].between(*FIDELITY_GAIN).all(), scanned
    # against truth - base, which also holds the pipeline neutral's own error
    assert scanned["normal_correlation"].median() >= 0.6, scanned
    for framing in ("own", "face"):
        assert (pipeline / "results/fidelity" / framing / "id000.png").is_file()
