"""A real-layout scan library, made from files no simulator made, through the whole DAG.

The ICT-FaceKit head, posed per scan, is exported through pymeshlab to ``scan.ply`` with its
own UVs (the face's UV tile), in millimetres; the albedo is a JPEG, the displacement a 16-bit
PNG around mid-grey, and ``scan.json`` says so. Landmarks listed by whole groups in another
order stop the run with one message naming the problem; in iBUG order, ``all`` runs end to
end from the raw scans alone (no clean textures, no edit layer, no truth): registration, the
clean neutral, the wrinkle maps, a graft for the identity without expression scans, renders
and the registration QA table.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from stages.landmarks import IBUG_GROUPS
from stages.mesh import Mesh, Polygons
from tests.conftest import copy_workflow, run_snakemake

pytestmark = [pytest.mark.slow, pytest.mark.ict]

#: The scans: identity -> {scan folder: expression weights}.
SCANS = {
    "p01": {"neutral": {}, "smile": {"mouthSmile_L": 1.0, "mouthSmile_R": 1.0}},
    "p02": {"neutral": {}},
}
#: Whole iBUG groups in another order (as another package may list them).
GROUP_ORDER = np.concatenate(
    [np.arange(a, b) for _, a, b in (IBUG_GROUPS[i] for i in (7, 8, 0, 5, 6, 1, 2, 3, 4))]
)
TARGETS = ("all", "--configfile", "config/real.yaml")


def _write_scan(folder, model, skin: Mesh, vertices, rng, order=None):
    """One scan folder: scan.ply (mm, through pymeshlab), JPEG albedo, PNG displacement."""
    from stages.mesh.meshlab import write_meshlab

    folder.mkdir(parents=True)
    mm = 10.0 * vertices  # the model is in cm
    scan = Mesh(vertices=mm[skin.used], faces=skin.faces, uvs=skin.uvs, uv_faces=skin.uv_faces)
    write_meshlab(folder / "scan.ply", scan)
    y, x = np.mgrid[0:256, 0:256] / 256.0
    skin_tone = np.array([0.36, 0.46, 0.66])  # BGR, 8-bit sRGB
    albedo = skin_tone * (0.9 + 0.1 * np.sin(40 * x) * np.cos(30 * y))[..., None]
    albedo += rng.normal(0, 0.01, albedo.shape)
    cv2.imwrite(str(folder / "albedo.jpg"), np.clip(albedo * 255, 0, 255).astype(np.uint8))
    height = 0.5 + 0.05 * np.sin(60 * x + 20 * y)  # +-0.1 mm around mid-grey
    cv2.imwrite(str(folder / "displacement.png"), (height * 65535).astype(np.uint16))
    points = mm[model.landmarks] + rng.normal(0, 0.5, (68, 3))  # a detector's noise, in mm
    if order is not None:
        points = points[order]
    (folder / "landmarks.json").write_text(
        json.dumps({"convention": "ibug68", "points": points.tolist()})
    )
    meta = {"units": "mm", "up": "+y", "forward": "+z",
            "displacement": {"units": "mm", "midlevel": 0.5, "scale": 2.0}}  # fmt: skip
    (folder / "scan.json").write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def lab(ict_model, ict_path, tmp_path_factory):
    """The workflow copy, its config and the library (landmarks of p01/neutral reordered)."""
    model = ict_model
    tris, uv_tris = model.faces.triangulate(), model.uv_faces.triangulate()
    corner = model.uvs[uv_tris]
    keep = ((corner >= 0) & (corner <= 1)).all(axis=(1, 2))  # the face's UV tile, 1001
    used = np.unique(tris[keep])
    index = np.zeros(model.n_vertices, dtype=np.int64)
    index[used] = np.arange(used.size)
    skin = Mesh(vertices=model.template[used], faces=Polygons.from_array(index[tris[keep]]),
                uvs=model.uvs, uv_faces=Polygons.from_array(uv_tris[keep]))  # fmt: skip
    skin.used = used
    work = copy_workflow(tmp_path_factory.mktemp("real"))
    rng = np.random.default_rng(0)
    for identity, scans in SCANS.items():
        coeffs = rng.normal(0, 0.6, len(model.identity_names))
        for name, weights in scans.items():
            v = model.vertices(identity=coeffs, expression=weights or None)
            order = GROUP_ORDER if (identity, name) == ("p01", "neutral") else None
            _write_scan(work / "lab" / identity / name, model, skin, v, rng, order)
    (work / "config" / "real.yaml").write_text(
        f"model:\n  source: ict\n  path: {ict_path}\n  expressions: [mouthSmile_L, mouthSmile_R]\n"
        "scans:\n  source: lab\n  texture_size: 64\n"
        "render_shards:\n  count: 1\n  images_per_shard: 2\n  variants: [base, full]\n"
        "render:\n  resolution: 32\n  samples: 1\n"
        "showcase:\n  enabled: false\nfidelity:\n  enabled: false\nevaluate:\n  enabled: false\n"
    )
    return work, model, rng


def test_reordered_landmarks_stop_the_run_with_one_message(lab):
    work, _, _ = lab
    proc = run_snakemake(work, *TARGETS, check=False, timeout=1200)
    assert proc.returncode != 0
    log = (work / "logs" / "register_scan" / "p01" / "neutral.log").read_text()
    errors = [ln for ln in log.splitlines() if "] error: " in ln]
    assert len(errors) == 1, log[-3000:]
    assert "landmark_residual (rigid)" in errors[0]
    assert "whole iBUG groups in another order (outer_lip at 0-11, inner_lip at 12-19" in errors[0]
    assert "lab/p01/neutral/scan.ply" in errors[0]
    assert not (work / "results" / "registered" / "p01" / "neutral.npz").exists()


def test_fixed_order_runs_all_end_to_end_from_raw_scans(lab):
    work, model, _ = lab
    path = work / "lab" / "p01" / "neutral" / "landmarks.json"
    doc = json.loads(path.read_text())
    points = np.empty((68, 3))
    points[GROUP_ORDER] = np.asarray(doc["points"])  # back into iBUG order
    doc["points"] = points.tolist()
    path.write_text(json.dumps(doc))
    run_snakemake(work, *TARGETS, timeout=1800)
    results = work / "results"
    qa = pd.read_csv(results / "evaluation" / "registration.csv")
    assert sorted(zip(qa["identity"], qa["scan"], strict=True)) == [
        ("p01", "neutral"), ("p01", "smile"), ("p02", "neutral")
    ]  # fmt: skip
    assert (qa["gate"] == "passed").all() and (qa["landmarks rigid %"] < 5).all()
    report = json.loads((results / "registered" / "p01" / "smile.json").read_text())
    assert report["mesh_cleanup"]["duplicate_vertices"] > 0  # the PLY's seams, merged
    # scan.json's mm: the pose's scale is about 10 (model cm -> scan mm)
    assert 8 < report["transform"]["scale"] < 12
    for identity in SCANS:
        assert (results / "wrinkles" / identity / "manifest.json").exists()
    assert json.loads((results / "graft" / "p02.json").read_text())["source"] == "p01"
    assert not list((work / "lab").rglob("clean_*"))  # from raw scans only
    shard = results / "renders" / "full" / "1-of-1"
    assert len(list(shard.glob("*.png"))) >= 2
