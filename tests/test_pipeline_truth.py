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
  expressions: [surprise, smile]
  texture_size: 256
"""


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    work = copy_workflow(tmp_path_factory.mktemp("pipeline"))
    (work / "config" / "tiny.yaml").write_text(CONFIG)
    targets = [
        "results/textures_clean/id000/surprise/preview.png",
        "results/textures_clean/id000/smile/preview.png",
        "results/registered/id001/neutral.npz",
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


def test_cleaned_textures_approach_the_truth(pipeline):
    from stages.imageio import read_image

    coarse = read_image(pipeline / "results/masks/coarse.1001.png")[..., 0] >= 0.5
    for expr in ("surprise", "smile"):
        truth = read_image(pipeline / f"results/scans/id000/truth/{expr}/albedo.1001.exr")
        raw = read_image(pipeline / f"results/scans/id000/truth/{expr}/raw_albedo.1001.exr")
        cleaned = read_image(pipeline / f"results/textures_clean/id000/{expr}/albedo.1001.exr")
        baked = read_image(pipeline / f"results/textures/id000/{expr}/albedo.1001.exr")
        cover = (
            read_image(pipeline / f"results/textures/id000/{expr}/coverage.1001.png")[..., 0] > 0.5
        )
        region = coarse & cover

        def psnr(a, truth=truth, region=region):
            return 10 * np.log10(1.0 / np.mean((a[region] - truth[region]) ** 2))

        print(
            f"{expr}: PSNR raw(model UV) {psnr(raw):.1f} baked {psnr(baked):.1f} cleaned {psnr(cleaned):.1f} dB"
        )
        # registration + baking + cleanup recover the artefact-free expression texture
        assert psnr(cleaned) > psnr(baked) + 3, expr
        assert psnr(cleaned) > 30, expr
        assert psnr(raw) < psnr(cleaned)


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
