"""Render shards: geometry truth, blinks, variant pairing, normals, bad input (tiny renders)."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import time

import numpy as np
import pytest

import stages.render as R
from stages.errors import InputError
from stages.facemodel.model import resample_polyline
from stages.imageio import read_image, write_image
from stages.render.outputs import segmentation
from stages.render.sampling import image_geometry, project, vertex_normals

#: Class ids by name (the one class table).
ID = R.SEGMENTATION_IDS
EYES = (ID["left_eye"], ID["right_eye"])

ONLY_BLINKS = {"blink_share": 1.0, "wink_share": 0.0, "squint_share": 0.0, "neutral_share": 0.0}
TINY = {
    "resolution": 80,
    "samples": 4,
    "denoise": False,
    "max_bounces": 2,
    "displacement": {"dicing_rate": 2.0},
    "tension": {"strength": 8.0},
}


def make_textures(folder, tiles, size=32, seed=0):
    """Small synthetic maps: neutral skin + noise, compressed darker with furrows and sunken,
    expanded lighter and raised. Returns ``kind -> <UDIM> path``."""
    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    skin = np.array([0.6, 0.42, 0.35], np.float32)
    furrow = (np.sin(np.arange(size) * 1.3) > 0.3).astype(np.float32)[:, None, None]
    out = {}
    for t in tiles:
        neutral = skin + rng.normal(0, 0.01, (size, size, 3)).astype(np.float32)
        maps = {
            "neutral_albedo": neutral,
            "compressed_albedo": neutral * (0.25 + 0.2 * (1 - furrow)),
            "expanded_albedo": np.minimum(neutral * 1.5, 1.0),
            "neutral_displacement": np.zeros((size, size, 1), np.float32),
            "compressed_displacement": np.full((size, size, 1), -0.08, np.float32) * furrow,
            "expanded_displacement": np.full((size, size, 1), 0.04, np.float32),
        }
        for kind, a in maps.items():
            write_image(os.path.join(folder, f"{kind}.{t}.exr"), a.astype(np.float32))
    for kind in R.TEXTURE_KINDS:
        out[kind] = os.path.join(folder, f"{kind}.<UDIM>.exr")
    return out


def load_shard(folder):
    import pandas as pd

    meta = pd.read_csv(os.path.join(folder, "metadata.csv"))
    images = {}
    for idx in meta["index"]:
        s = os.path.join(folder, f"{idx:06d}")
        with open(s + "_landmarks.json") as fh:
            truth = json.load(fh)
        w = np.load(s + "_weights.npz")
        images[int(idx)] = {
            "rgb": read_image(s + ".png"),
            "depth": read_image(s + "_depth.exr")[..., 0],
            "normal": read_image(s + "_normal.exr"),
            "seg": np.rint(read_image(s + "_seg.png")[..., 0] * 255).astype(int),
            "truth": truth,
            "weights_image": w["image"].astype(np.float32),
            "compression": w["compression"],
        }
    return meta, images


@pytest.fixture(scope="module")
def demo_shard(demo_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("render_demo")
    tex = make_textures(tmp / "tex", demo_model.skin_tiles)
    cfg = dict(TINY, expression={"blink_share": 0.5, "neutral_share": 0.0})
    log = []
    res = R.render_shard(
        None,
        {"id000": tex},
        tmp / "renders",
        shard=1,
        n_shards=3,
        images_per_shard=3,
        variants=["base", "full"],
        seed=3,
        config=cfg,
        model=demo_model,
        progress=log.append,
    )
    res["log"] = log
    return demo_model, R.resolve_config(cfg), tmp / "renders", res


@pytest.fixture(scope="module")
def ict_shard(ict_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("render_ict")
    tex = make_textures(tmp / "tex", ict_model.skin_tiles)
    cfg = dict(TINY, resolution=96, expression=ONLY_BLINKS)
    cfg["camera"] = {"yaw": [-10.0, 10.0], "pitch": [-5.0, 5.0]}
    res = R.render_shard(
        None,
        {"idA": tex},
        tmp / "renders",
        shard=0,
        n_shards=1,
        images_per_shard=2,
        variants=["full"],
        seed=1,
        config=cfg,
        model=ict_model,
        progress=lambda s: None,
    )
    return ict_model, R.resolve_config(cfg), tmp / "renders", res


def _geometry_check(model, cfg, folder):
    meta, images = load_shard(folder)
    checked = 0
    for idx, im in images.items():
        t = im["truth"]
        uv = np.asarray(t["landmarks"])
        vis = np.asarray(t["landmarks_visible"])
        z = np.asarray(t["landmarks_depth"])
        H, W = im["depth"].shape
        ij = np.floor(uv).astype(int)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
        sel = vis & inside
        assert sel.sum() >= 30, f"image {idx}: only {sel.sum()} visible landmarks"
        rendered = im["depth"][ij[sel, 1], ij[sel, 0]]
        err = np.abs(rendered - z[sel])
        assert np.median(err) < 0.2, (idx, np.sort(err))
        # landmarks on the silhouette or the lips' edge straddle a depth step: accept the best
        # match in the pixel's 3x3 neighbourhood (the projection is still checked to ~1 px)
        padded = np.pad(im["depth"], 1)
        ring = np.stack(
            [
                padded[ij[sel, 1] + 1 + dy, ij[sel, 0] + 1 + dx]
                for dy in (-1, 0, 1)
                for dx in (-1, 0, 1)
            ]
        )
        best = np.abs(ring - z[sel]).min(axis=0)
        # the jaw contour (0-16) lies on the silhouette at grazing angles (depth changes by
        # over 1 cm per pixel there): a looser bound
        contour = np.flatnonzero(sel) < 17
        assert np.mean(best[~contour] < 0.5) >= 0.95, (idx, np.sort(best[~contour])[-10:])
        assert np.mean(best[contour] < 2.0) >= 0.8, (idx, np.sort(best[contour]))
        checked += 1
    return checked


def test_landmarks_land_on_rendered_face(demo_shard):
    model, cfg, out, _ = demo_shard
    assert _geometry_check(model, cfg, out / "full" / "1") == 3


def test_shard_layout_and_indices(demo_shard):
    model, cfg, out, res = demo_shard
    assert res["indices"] == [3, 4, 5]
    for v in ("base", "full"):
        d = out / v / "1"
        names = set(os.listdir(d))
        assert {"metadata.csv", "contact_sheet.png", "manifest.json"} <= names
        assert not [n for n in os.listdir(out / v) if n.startswith(".")]
        for i in (3, 4, 5):
            for suffix in (
                ".png",
                "_depth.exr",
                "_normal.exr",
                "_seg.png",
                "_landmarks.json",
                "_weights.npz",
            ):
                assert f"{i:06d}{suffix}" in names
    meta, _ = load_shard(out / "full" / "1")
    assert list(meta["index"]) == [3, 4, 5]
    # the same (seed, index) gives the same parameters whatever the shard layout
    p = R.sample_params(model, ["id000"], 4, 3, cfg)
    row = meta[meta["index"] == 4].iloc[0]
    assert row["hdri"] == p["hdri"] and np.isclose(row["camera_yaw"], p["camera_yaw"])
    assert np.isclose(row["expr.jawOpen"], p["expression"][model.expression_index("jawOpen")])


def test_sampling_is_deterministic_and_varied(demo_model):
    cfg = R.resolve_config({})
    a = R.sample_params(demo_model, ["x", "y"], 17, 5, cfg)
    b = R.sample_params(demo_model, ["x", "y"], 17, 5, cfg)
    c = R.sample_params(demo_model, ["x", "y"], 18, 5, cfg)
    assert np.array_equal(a["expression"], b["expression"]) and a["hdri"] == b["hdri"]
    assert not np.array_equal(a["identity_coeffs"], c["identity_coeffs"])
    cfg_blink = R.resolve_config({"expression": ONLY_BLINKS})
    kinds = {
        R.sample_params(demo_model, ["x"], i, 0, cfg_blink)["expression_kind"] for i in range(5)
    }
    assert kinds == {"blink"}
    lo, hi = cfg["camera"]["focal_length"]
    f = [R.sample_params(demo_model, ["x"], i, 0, cfg)["focal_length"] for i in range(20)]
    assert lo <= min(f) < max(f) <= hi


def test_face_framing_fills_its_share_of_the_frame(demo_model):
    """Face framing: the 68 landmarks span the drawn share of a frontal frame's width; the
    footprint is distance / focal length in pixels; head framing draws the distance as before."""
    still = {"head_pose": {k: [0.0, 0.0] for k in ("yaw", "pitch", "roll")},
             "camera": {"yaw": [0.0, 0.0], "pitch": [0.0, 0.0]}, "resolution": 320}  # fmt: skip
    head = R.resolve_config(still)
    face = R.resolve_config({**still, "framing": {"mode": "face", "face_share": [0.5, 0.8]}})
    shares = []
    for i in range(6):
        ph, pf = (R.sample_params(demo_model, ["x"], i, 2, c) for c in (head, face))
        assert "face_share" not in ph and 0.5 <= pf["face_share"] <= 0.8
        assert {k: str(v) for k, v in ph.items()} == {
            k: str(v) for k, v in pf.items() if k != "face_share"
        }  # the other draws do not move
        gh, gf = image_geometry(demo_model, ph, head), image_geometry(demo_model, pf, face)
        assert gh["camera_distance"] == ph["camera_distance"]
        for g in (gh, gf):
            assert g["mm_per_pixel"] == pytest.approx(10 * g["camera_distance"] / g["K"][0, 0])
        uv, _, _ = project(gf["world"][demo_model.landmarks], gf["world_to_camera"], gf["K"])
        shares.append((np.ptp(uv[:, 0]) / 320, pf["face_share"]))
    measured, drawn = np.array(shares).T
    # exact for the neutral; the sampled expression moves the landmarks a little
    assert np.all(np.abs(measured / drawn - 1) < 0.03), shares


def test_framing_is_validated():
    with pytest.raises(InputError, match="framing.mode must be head or face"):
        R.resolve_config({"framing": {"mode": "crop"}})
    with pytest.raises(InputError, match="framing.face_share"):
        R.resolve_config({"framing": {"face_share": [0.9, 0.5]}})


def _aperture_2d(truth, side):
    up = resample_polyline(np.asarray(truth["eyelids"][f"upper_{side}"]["points"]), 9)
    lo = resample_polyline(np.asarray(truth["eyelids"][f"lower_{side}"]["points"]), 9)
    return np.linalg.norm(up - lo, axis=-1).mean()


def _interocular(truth):
    lm = np.asarray(truth["landmarks"])
    return np.linalg.norm(lm[36] - lm[45])


def test_blink_closes_projected_eyelids(demo_shard):
    model, cfg, out, _ = demo_shard
    meta, images = load_shard(out / "full" / "1")
    blink = meta[(meta["expr.eyeBlink_L"] == 1) & (meta["expr.eyeBlink_R"] == 1)]
    other = meta[(meta["expr.eyeBlink_L"] == 0) & (meta["expr.eyeBlink_R"] == 0)]
    assert len(blink) and len(other), "the fixture shard must hold a blink and an open image"
    for idx in blink["index"]:
        t = images[int(idx)]["truth"]
        for side in "LR":
            assert _aperture_2d(t, side) < 0.01 * _interocular(t)
    t = images[int(other["index"].iloc[0])]["truth"]
    assert _aperture_2d(t, "L") > 0.04 * _interocular(t)


def test_variants_differ_only_where_weights_are_positive(demo_shard):
    import cv2

    model, cfg, out, _ = demo_shard
    _, base = load_shard(out / "base" / "1")
    _, full = load_shard(out / "full" / "1")
    total_inside = 0
    for idx in base:
        b, f = base[idx], full[idx]
        assert np.array_equal(b["truth"]["landmarks"], f["truth"]["landmarks"])
        w = f["weights_image"].sum(-1)
        mask = cv2.dilate((w > 0.02).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        diff = np.abs(b["rgb"] - f["rgb"]).max(-1)
        outside = diff[~mask]
        assert np.mean(outside > 0.08) < 0.01, np.sort(outside)[-20:]
        depth_diff = np.abs(b["depth"] - f["depth"])
        assert depth_diff[~mask].max() < 0.01  # true displacement moves only wrinkled areas
        strong = w > 0.3
        if strong.sum() >= 5:
            assert diff[strong].mean() > 0.05
            assert depth_diff[strong].mean() > 0.01
            total_inside += 1
    assert total_inside >= 1, "no image had wrinkle weights large enough to test"


def test_normals_match_mesh(demo_shard):
    model, cfg, out, _ = demo_shard
    meta, images = load_shard(out / "base" / "1")
    tris = model.faces.triangulate()
    rng = np.random.default_rng(0)
    for idx, im in images.items():
        p = R.sample_params(model, ["id000"], idx, 3, cfg)
        g = image_geometry(model, p, cfg)
        assert np.allclose(
            R.project(g["world"][model.landmarks], g["world_to_camera"], g["K"])[0],
            im["truth"]["landmarks"],
            atol=1e-3,
        )
        n_world = vertex_normals(g["world"], tris)
        verts = rng.choice(np.flatnonzero(model.regions["face"]), 400, replace=False)
        uv, z, _ = R.project(g["world"][verts], g["world_to_camera"], g["K"])
        ij = np.floor(uv).astype(int)
        H, W = im["depth"].shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
        ij, z, verts = ij[ok], z[ok], verts[ok]
        front = np.abs(im["depth"][ij[:, 1], ij[:, 0]] - z) < 0.1
        assert front.sum() > 50
        n_cam = n_world[verts[front]] @ g["world_to_camera"][:3, :3].T
        rendered = im["normal"][ij[front, 1], ij[front, 0]]
        cos = np.sum(n_cam * rendered, -1) / np.linalg.norm(rendered, axis=-1)
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert np.median(angle) < 8, np.median(angle)
        assert np.percentile(angle, 90) < 25
        assert np.all(rendered[:, 2] < 0.3)  # visible surfaces face the camera (-z)


def test_segmentation_classes(demo_shard):
    model, cfg, out, _ = demo_shard
    _, images = load_shard(out / "full" / "1")
    for im in images.values():
        classes = set(np.unique(im["seg"]))
        assert classes <= set(R.SEGMENTATION_CLASSES)
        assert {ID["background"], ID["skin"], ID["lips"]} <= classes
        assert (
            np.all((im["seg"] == 0) == (im["depth"] == 0))
            or np.mean((im["seg"] == 0) != (im["depth"] == 0)) < 0.01
        )


def test_class_table():
    """One table, ids 0..n-1, eyes and brows split by the subject's side, enough AOV slots."""
    from stages.render.blender import SEG_AOVS

    assert R.SEGMENTATION_CLASSES == {
        0: "background",
        1: "skin",
        2: "left_brow",
        3: "right_brow",
        4: "left_eye",
        5: "right_eye",
        6: "lips",
        7: "mouth interior",
        8: "neck",
        9: "hair/other",
    }
    assert {ID[n]: n for n in ID} == R.SEGMENTATION_CLASSES
    for part, (left, right) in R.SIDED_CLASSES.items():
        assert left == f"left_{part}" and right == f"right_{part}"
    assert 3 * len(SEG_AOVS) >= len(R.SEGMENTATION_CLASSES)


def test_normals_face_pixels_are_skin_brows_and_lips():
    from stages.evaluate.normals import FACE_CLASSES

    assert sorted(FACE_CLASSES) == sorted(
        ID[n] for n in ("skin", "left_brow", "right_brow", "lips")
    )


def _header(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    out = tuple(spec.channelnames), {a.name: a.value for a in spec.extra_attribs}, spec.format
    inp.close()
    return out


def test_shard_exrs_are_named_data_with_units(demo_shard):
    """Depth: channel Z (float), normals: N.X N.Y N.Z; no colour space; units in the header."""
    import OpenImageIO as oiio

    _, _, out, res = demo_shard
    d = out / "full" / "1"
    names, attrs, fmt = _header(d / "000003_depth.exr")
    assert names == ("Z",) and fmt == oiio.FLOAT
    assert attrs["tw:units"] == "cm (model units)"
    assert attrs["tw:convention"].startswith("camera-space depth z; OpenCV camera space: x right")
    assert "oiio:ColorSpace" not in attrs
    names, attrs, _ = _header(d / "000003_normal.exr")
    assert names == ("N.X", "N.Y", "N.Z")
    assert attrs["tw:units"] == "unit vector"
    assert "x right, y down, z forward" in attrs["tw:convention"]
    assert "oiio:ColorSpace" not in attrs
    normal = read_image(d / "000003_normal.exr")  # by index, in the order written
    assert normal.shape[-1] == 3 and np.all(normal[..., 2] < 0.3)  # N.Z: faces the camera
    with open(d / "manifest.json") as fh:
        manifest = json.load(fh)
    assert manifest["classes"] == {str(k): n for k, n in R.SEGMENTATION_CLASSES.items()}
    assert "subject's own left" in manifest["class_sides"]
    assert manifest["device"] == "CPU" == manifest["config"]["device"] == res["device"]
    framing = manifest["framing"]
    assert framing["mode"] == "head" and "footprint on the skin" in framing["about"]
    lo, mid, hi = framing["mm_per_pixel"]
    assert 0 < lo <= mid <= hi and 0 < framing["face_box_share"][0] < 1
    with open(d / "metadata.csv", newline="") as fh:
        footprints = [float(row["mm_per_pixel"]) for row in csv.DictReader(fh)]
    assert lo == min(footprints) and max(footprints) == hi


def test_shard_log_names_the_shard_one_way_with_eta(demo_shard):
    """Every line names the shard as the scatter item does; image lines carry time and ETA."""
    log = demo_shard[3]["log"]
    assert all(line.startswith("render shard 2-of-3: ") for line in log), log
    assert "device CPU" in log[0]
    images = [line for line in log if ": image " in line]
    assert len(images) == 6  # 3 images x 2 variants
    line = re.compile(
        r"image [1-3]/3 (base|full) \(index [3-5], id000, \w+\) \d+\.\d\d s "
        r"\(mean \d+\.\d\d s, ETA \d+:\d\d:\d\d\)$"
    )
    assert all(line.search(m) for m in images), images
    assert images[-1].endswith("ETA 0:00:00)")
    assert re.search(r"6 renders in \d+\.\d s \(\d+\.\d\d s each", log[-1]), log[-1]


def test_shard_log_names_the_shard_after_a_warning():
    from stages.render.blender import NO_GPU_WARNING
    from stages.render.shard import _shard_log

    lines = []
    log = _shard_log(lines.append, "1-of-2")
    log(NO_GPU_WARNING)
    log("scene built")
    assert lines == [
        "warning: render shard 1-of-2: " + NO_GPU_WARNING.removeprefix("warning: "),
        "render shard 1-of-2: scene built",
    ]


def test_render_clock():
    from stages.render.images import RenderClock, clock

    assert clock(3725.4) == "1:02:05" and clock(0) == "0:00:00"
    c = RenderClock(4, start=10.0)  # the mean is wall time per render, preparation included
    assert c.tick(2.0, now=12.5) == "2.00 s (mean 2.50 s, ETA 0:00:08)"
    assert c.tick(3.0, now=16.0) == "3.00 s (mean 3.00 s, ETA 0:00:06)"
    c.tick(3.0, now=19.0)
    assert c.tick(3.0, now=22.0).endswith("ETA 0:00:00)")
    assert RenderClock(3601, start=0.0).tick(0.5, now=1.0).endswith("ETA 1:00:00)")
    assert RenderClock(2).start <= time.perf_counter()  # starts now by default


def test_left_and_right_are_the_subjects(demo_model, tmp_path):
    """Frontal view: the subject's left eye and brow (iBUG 42-47, 22-26) are on the image's
    right and are classed left_eye / left_brow; the right ones (36-41, 17-21) the mirror."""
    tex = make_textures(tmp_path / "tex", demo_model.skin_tiles, size=16)
    out, view = frontal_renders(demo_model, tex, {"open": {}}, ["base"], size=96, samples=4)
    seg = segmentation(out[("open", "base")]["seg"])
    world = (demo_model.vertices()[demo_model.landmarks] - view["centre"]) @ view["rotation"].T
    uv = R.project(world, view["world_to_camera"], view["K"])[0]
    cols = np.arange(seg.shape[1])[None].repeat(seg.shape[0], 0)
    parts = {
        "right_eye": range(36, 42),
        "left_eye": range(42, 48),
        "right_brow": range(17, 22),
        "left_brow": range(22, 27),
    }
    for name, idx in parts.items():
        side, part = name.split("_")
        other = f"{'right' if side == 'left' else 'left'}_{part}"
        px = uv[list(idx)]
        assert (seg == ID[name]).sum() >= 10, name
        if side == "left":  # the subject's left: the image's right
            assert px[:, 0].mean() > seg.shape[1] / 2, name
            assert cols[seg == ID[name]].mean() > cols[seg == ID[other]].mean(), name
        if part == "eye":  # the eye's centre shows its eyeball
            x, y = px.mean(0).astype(int)
            assert seg[y, x] == ID[name], (name, seg[y - 1 : y + 2, x - 1 : x + 2])
        else:  # brow pixels around the brow's landmarks are of that side only
            near = np.zeros(seg.shape, bool)
            for x, y in px.astype(int):
                near[max(y - 3, 0) : y + 4, max(x - 3, 0) : x + 4] = True
            assert (seg[near] == ID[name]).sum() >= 5, name
            assert not (seg[near] == ID[other]).any(), name


def test_ict_geometry_blink_and_eyes(ict_shard):
    model, cfg, out, _ = ict_shard
    d = out / "full" / "0"
    assert _geometry_check(model, cfg, d) == 2
    meta, images = load_shard(d)
    for idx, im in images.items():
        t = im["truth"]
        assert meta.loc[meta["index"] == idx, "expr.eyeBlink_L"].iloc[0] == 1
        for side in "LR":
            assert _aperture_2d(t, side) < 0.03 * _interocular(t)  # ICT lids keep a margin
            pts = np.concatenate(
                [t["eyelids"][f"upper_{side}"]["points"], t["eyelids"][f"lower_{side}"]["points"]]
            )
            (x0, y0), (x1, y1) = np.floor(pts.min(0)).astype(int), np.ceil(pts.max(0)).astype(int)
            box = im["seg"][max(y0, 0) : y1 + 1, max(x0, 0) : x1 + 1]
            # ICT's closed lids keep a seam; through its clear tear film a pixel or two of
            # eyeball may show at this size
            assert np.mean(np.isin(box, EYES)) < 0.1, np.mean(np.isin(box, EYES))
        assert {ID["skin"], ID["hair/other"]} <= set(np.unique(im["seg"]))


def test_ict_open_eyes_show_eyes(ict_model, tmp_path):
    tex = make_textures(tmp_path / "tex", ict_model.skin_tiles, size=16)
    cfg = dict(
        TINY,
        resolution=64,
        expression={
            "neutral_share": 1.0,
            "blink_share": 0.0,
            "wink_share": 0.0,
            "squint_share": 0.0,
        },
    )
    cfg["camera"] = {"yaw": [0.0, 0.0], "pitch": [0.0, 0.0]}
    cfg["head_pose"] = {"yaw": [0.0, 0.0], "pitch": [0.0, 0.0], "roll": [0.0, 0.0]}
    R.render_shard(
        None,
        {"idA": tex},
        tmp_path / "r",
        shard=0,
        n_shards=1,
        images_per_shard=1,
        variants=["base"],
        seed=0,
        config=cfg,
        model=ict_model,
        progress=lambda s: None,
    )
    _, images = load_shard(tmp_path / "r" / "base" / "0")
    seg = images[0]["seg"]
    for eye in EYES:
        assert (seg == eye).sum() >= 5  # sclera/iris of each eye visible when they are open


# ------------------------------------------------------------------------------ bad input
@pytest.fixture(scope="module")
def good_textures(demo_model, tmp_path_factory):
    return make_textures(tmp_path_factory.mktemp("tex"), demo_model.skin_tiles, size=8)


def _bad(demo_model, tmp_path, textures, match, **kw):
    args = dict(
        shard=0,
        n_shards=1,
        images_per_shard=1,
        variants=["base"],
        seed=0,
        config=TINY,
        model=demo_model,
        progress=lambda s: None,
    )
    args.update(kw)
    with pytest.raises(InputError, match=match):
        R.render_shard(None, {"id000": textures}, tmp_path / "out", **args)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.png"))


def test_missing_texture_file(demo_model, tmp_path, good_textures):
    tex = dict(good_textures, compressed_albedo=str(tmp_path / "nope.<UDIM>.exr"))
    _bad(demo_model, tmp_path, tex, r"nope\.1001\.exr: texture file does not exist")


def test_texture_wrong_channels(demo_model, tmp_path, good_textures):
    write_image(tmp_path / "disp.1001.exr", np.zeros((8, 8, 3), np.float32))
    tex = dict(good_textures, neutral_displacement=str(tmp_path / "disp.<UDIM>.exr"))
    _bad(demo_model, tmp_path, tex, "disp.1001.exr: neutral_displacement texture must have 1")


def test_model_without_uvs(demo_model, tmp_path, good_textures):
    from stages.mesh import Polygons

    f = demo_model.faces
    no_uv = dataclasses.replace(
        demo_model,
        uvs=np.zeros((0, 2)),
        uv_faces=Polygons(np.zeros(0, np.int64), np.zeros(1, np.int64)),
    )
    _bad(no_uv, tmp_path, good_textures, "no UVs", model=no_uv)
    assert f is demo_model.faces


def test_unknown_hdri(demo_model, tmp_path, good_textures):
    cfg = dict(TINY, lighting={"hdris": ["studio", "moonbase"]})
    _bad(demo_model, tmp_path, good_textures, "unknown HDRI 'moonbase'", config=cfg)
    assert {"studio", "forest", "city"} <= set(R.available_hdris())


@pytest.mark.parametrize("res", [0, -4, [64, 0]])
def test_bad_resolution(demo_model, tmp_path, good_textures, res):
    _bad(demo_model, tmp_path, good_textures, "resolution", config=dict(TINY, resolution=res))


def test_unknown_variant_and_config_key(demo_model, tmp_path, good_textures):
    _bad(
        demo_model,
        tmp_path,
        good_textures,
        "unknown render variant 'wrinkly'",
        variants=["base", "wrinkly"],
    )
    _bad(
        demo_model,
        tmp_path,
        good_textures,
        "unknown render config key 'sampels'",
        config={"sampels": 4},
    )


@pytest.mark.parametrize(
    "cfg, words",
    [
        ({"denoise_quality": "ULTRA"}, "denoise_quality must be HIGH, BALANCED or FAST"),
        ({"lighting": {"world_map_resolution": -1}}, "world_map_resolution must be an integer"),
        ({"lighting": {"world_map_resolution": 2.5}}, "world_map_resolution must be an integer"),
    ],
)
def test_render_speed_settings_are_validated(cfg, words):
    with pytest.raises(InputError, match=words):
        R.resolve_config(cfg)


def test_render_speed_settings_reach_blender():
    """The scene uses a fixed world importance map and the configured denoiser quality."""
    import bpy

    from stages.render import blender

    cfg = R.resolve_config({"resolution": 32, "samples": 1, "denoise_quality": "fast"})
    quad = (np.array([0, 1, 2, 3]), np.array([0, 4]))
    uvs = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    scene = blender.Scene(
        blender.SceneGeometry(quad, uvs, 4, [0], [0]), [("skin", "skin", None)], cfg
    )
    try:
        assert bpy.context.scene.world.cycles.sampling_method == "MANUAL"
        assert bpy.context.scene.world.cycles.sample_map_resolution == 512
        assert bpy.context.scene.cycles.denoising_quality == "FAST"
    finally:
        scene.close()


@pytest.mark.parametrize(
    "displacement, method",
    [
        ({}, "BOTH"),
        ({"bump": False}, "DISPLACEMENT"),
        ({"method": "fixed"}, "BOTH"),
        ({"method": "fixed", "bump": False}, "DISPLACEMENT"),
        ({"method": "bump"}, "BUMP"),
    ],
)
def test_displacement_method_reaches_the_skin_material(displacement, method):
    """True displacement shades with the maps' bump unless ``bump`` is off."""
    import bpy

    from stages.render import blender

    cfg = R.resolve_config({"resolution": 32, "samples": 1, "displacement": displacement})
    quad = (np.array([0, 1, 2, 3]), np.array([0, 4]))
    uvs = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    scene = blender.Scene(
        blender.SceneGeometry(quad, uvs, 4, [0], [0]), [("skin", "skin", None)], cfg
    )
    try:
        skin = [m for m in bpy.data.materials if m.name.startswith("skin")]
        assert skin and {m.displacement_method for m in skin} == {method}
    finally:
        scene.close()


class _Device:
    def __init__(self, name, kind):
        self.name, self.type, self.use = name, kind, False


class _CyclesPrefs:
    """The Cycles add-on preferences that :func:`pick_gpu` uses, with given devices."""

    def __init__(self, devices, built=("CUDA", "OPTIX", "HIP")):
        self.devices, self._built, self._type = devices, built, "NONE"

    @property
    def compute_device_type(self):
        return self._type

    @compute_device_type.setter
    def compute_device_type(self, value):
        if value not in ("NONE", *self._built):  # bpy: a backend not built in is no enum item
            raise TypeError(f'enum "{value}" not found')
        self._type = value

    def get_devices_for_type(self, kind):  # as Cycles: the backend's devices, then the CPU
        found = [d for d in self.devices if d.type == kind]
        return found + [d for d in self.devices if d.type == "CPU"] if found else []


def test_gpu_backend_preference():
    """OptiX before CUDA before HIP; only the chosen backend's devices are used."""
    from stages.render.blender import pick_gpu

    cpu, cuda, optix = _Device("Xeon", "CPU"), _Device("H100", "CUDA"), _Device("H100", "OPTIX")
    prefs = _CyclesPrefs([cpu, cuda, optix])
    assert pick_gpu(prefs) == ("OPTIX", ["H100"]) and prefs.compute_device_type == "OPTIX"
    assert optix.use and not cuda.use and not cpu.use
    prefs = _CyclesPrefs([cpu, cuda, optix], built=("CUDA", "HIP"))  # a Blender without OptiX
    assert pick_gpu(prefs) == ("CUDA", ["H100"]) and cuda.use and not optix.use
    assert pick_gpu(_CyclesPrefs([cpu, _Device("MI300", "HIP")])) == ("HIP", ["MI300"])
    prefs = _CyclesPrefs([_Device("Xeon", "CPU")])
    assert pick_gpu(prefs) is None and prefs.compute_device_type == "NONE"


def _quad_scene(cfg, log):
    from stages.render import blender

    quad = (np.array([0, 1, 2, 3]), np.array([0, 4]))
    uvs = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    return blender.Scene(
        blender.SceneGeometry(quad, uvs, 4, [0], [0]), [("skin", "skin", None)], cfg, log=log
    )


def test_render_device_cpu_by_default_and_gpu_falls_back():
    """CPU by default; GPU takes a GPU when Blender finds one, else warns and renders on the CPU."""
    import bpy

    from stages.render.blender import NO_GPU_WARNING

    tiny = {"resolution": 16, "samples": 1, "denoise": False}
    log = []
    scene = _quad_scene(R.resolve_config(tiny), log.append)
    try:
        assert scene.device == "CPU" and bpy.context.scene.cycles.device == "CPU" and not log
    finally:
        scene.close()
    scene = _quad_scene(R.resolve_config(dict(tiny, device="GPU")), log.append)
    try:
        if scene.device == "CPU":  # no GPU here
            assert log == [NO_GPU_WARNING], log
            assert bpy.context.scene.cycles.device == "CPU"
        else:
            assert bpy.context.scene.cycles.device == "GPU"
            assert log == [f"rendering on {scene.device}"], log
        assert scene.render()["rgb"].shape == (16, 16, 3)
    finally:
        scene.close()


def test_render_device_config_key():
    import jsonschema

    from stages.schema import section

    schema = section("render")
    assert schema["properties"]["device"]["enum"] == ["CPU", "GPU"]
    assert R.DEFAULTS["device"] == "CPU" == R.resolve_config({})["device"]
    assert R.resolve_config({"device": "GPU"})["device"] == "GPU"
    jsonschema.validate({"device": "GPU"}, schema)
    with pytest.raises(jsonschema.ValidationError, match="'CUDA' is not one of"):
        jsonschema.validate({"device": "CUDA"}, schema)
    with pytest.raises(InputError, match="device must be CPU or GPU, got 'CUDA'"):
        R.resolve_config({"device": "CUDA"})


# ------------------------------------------------------------------------ wrinkle blend
#: Synthetic wrinkle maps of known strength: furrows 0.05 cm deep, 5 mm apart, 20% darker.
STRIPE_DEPTH, STRIPE_PERIOD, STRIPE_DARKEN = 0.05, 0.5, 0.2
FOREHEAD_UP = {
    "browInnerUp_L": 1.0,
    "browInnerUp_R": 1.0,
    "browOuterUp_L": 1.0,
    "browOuterUp_R": 1.0,
}


def cm_per_uv(model) -> float:
    """Median ratio of 3D edge length (cm) to UV edge length over the skin's polygon edges."""
    f, uf = model.faces, model.uv_faces
    start = np.repeat(np.cumsum(np.r_[0, f.sizes[:-1]]), f.sizes)
    nxt = np.arange(len(f.indices)) + 1
    nxt = np.where(nxt - start < np.repeat(f.sizes, f.sizes), nxt, start)
    v = model.vertices()
    l3 = np.linalg.norm(v[f.indices[nxt]] - v[f.indices], axis=1)
    luv = np.linalg.norm(model.uvs[uf.indices[nxt]] - model.uvs[uf.indices], axis=1)
    corner_material = np.asarray(model.materials)[np.repeat(model.face_materials, f.sizes)]
    ok = np.isin(corner_material, model.skin_materials) & (luv > 1e-9)
    return float(np.median(l3[ok] / luv[ok]))


def stripe_textures(folder, model, size=256, which="compressed"):
    """Neutral skin; the ``which`` (compressed or expanded) maps = neutral with furrows
    (``STRIPE_*``) along UV rows, the other maps = neutral. Returns ``kind -> {tile: path}``."""
    os.makedirs(folder, exist_ok=True)
    v = (np.arange(size) + 0.5) / size
    stripe = 0.5 + 0.5 * np.cos(2 * np.pi * v * cm_per_uv(model) / STRIPE_PERIOD)
    stripe = stripe.astype(np.float32)[:, None, None]
    rng = np.random.default_rng(0)
    out = {}
    for t in model.skin_tiles:
        albedo = np.array([0.45, 0.3, 0.24], np.float32) * (
            1 + 0.02 * rng.standard_normal((size, size, 1)).astype(np.float32)
        )
        disp = np.zeros((size, size, 1), np.float32)
        other = "expanded" if which == "compressed" else "compressed"
        maps = {
            "neutral_albedo": albedo,
            "neutral_displacement": disp,
            f"{which}_albedo": albedo * (1 - STRIPE_DARKEN * stripe),
            f"{which}_displacement": disp - STRIPE_DEPTH * stripe,
            f"{other}_albedo": albedo,
            f"{other}_displacement": disp,
        }
        for kind, a in maps.items():
            path = os.path.join(folder, f"{kind}.{t}.exr")
            write_image(path, a, dtype="float")
            out.setdefault(kind, {})[t] = path
    return out


def frontal_renders(model, textures, expressions, variants, size, samples=8):
    """Renders of posed expressions framed on the eyes and forehead (the showcase's path)."""
    from stages.render.showcase import (
        ShowcaseSettings,
        expression_weights,
        frontal_view,
        render_expressions,
    )
    from stages.render.textures import check_textures

    textures = check_textures({"face": textures}, model.skin_tiles)["face"]
    cfg = R.resolve_config({"resolution": size, "samples": samples, "tension": {"strength": 8.0}})
    view = frontal_view(model, model.vertices(), size, 60.0, cfg["camera"]["sensor_width"])
    cfg["resolution"] = view["resolution"]
    weights = expression_weights(model, expressions)
    out = render_expressions(
        model,
        textures,
        weights,
        cfg,
        view,
        variants=variants,
        settings=ShowcaseSettings(seed=5),
        progress=lambda s: None,
    )
    return out, view


@pytest.fixture(scope="module")
def stripe_renders(demo_model, tmp_path_factory):
    """Forehead-up and neutral renders of furrowed compressed maps in every variant (plus
    ``view``), and ``expanded``: forehead-up base and full with the furrows in the expanded
    maps instead."""
    tmp = tmp_path_factory.mktemp("stripes")
    variants = ["base", "albedo_only", "displacement_only", "full"]
    expressions = {"forehead_up": FOREHEAD_UP, "neutral": {}}
    tex = stripe_textures(tmp / "c", demo_model)
    out, view = frontal_renders(demo_model, tex, expressions, variants, size=112)
    tex = stripe_textures(tmp / "x", demo_model, which="expanded")
    out["expanded"], _ = frontal_renders(
        demo_model, tex, {"forehead_up": FOREHEAD_UP}, ["base", "full"], size=112
    )
    out["view"] = view
    return out


def _rgb8(passes):
    from stages.render.outputs import srgb8

    return srgb8(passes["rgb"]).astype(np.int16)


def test_wrinkle_maps_show_where_the_skin_compresses(stripe_renders):
    """full differs clearly from base where c > 0; the depth moves by the furrows' 0.05 cm."""
    import cv2

    base, full = stripe_renders[("forehead_up", "base")], stripe_renders[("forehead_up", "full")]
    comp, _ = stripe_renders["forehead_up"]
    assert comp.max() > 0.9, "the expression must compress the forehead"
    head = base["depth"] < 1e9
    c = full["weights"][..., 0]
    diff = np.abs(_rgb8(full) - _rgb8(base)).max(-1)
    wrinkled = head & (c > 0.5)
    assert wrinkled.sum() > 300, wrinkled.sum()
    print(
        f"\nfull vs base on the head: mean {diff[head].mean():.2f}, p99 {np.percentile(diff[head], 99):.1f} (8-bit); "
        f"where c > 0.5: mean {diff[wrinkled].mean():.2f}"
    )
    assert np.percentile(diff[head], 99) > 10
    assert diff[wrinkled].mean() > 3
    # skin far from any weight looks the same up to the denoiser's reach (glossy eyes may
    # reflect the furrowed skin)
    weighted = (full["weights"].sum(-1) > 1e-3).astype(np.uint8)
    skin = segmentation(base["seg"]) == 1
    calm = skin & (cv2.dilate(weighted, np.ones((7, 7), np.uint8)) == 0)
    assert calm.sum() > 100
    assert np.mean(diff[calm] > 1) < 0.01, np.sort(diff[calm])[-10:]
    # true displacement in model units: furrows 0.05 cm deep, into the skin (frontal view:
    # away from the camera)
    dz = (full["depth"] - base["depth"])[wrinkled & (c > 0.9)]
    assert 0.6 * STRIPE_DEPTH < np.percentile(dz, 99) < 1.3 * STRIPE_DEPTH, np.percentile(dz, 99)
    assert np.percentile(dz, 1) > -0.1 * STRIPE_DEPTH, np.percentile(dz, 1)
    # each channel of the blend on its own
    alb, disp = (stripe_renders[("forehead_up", v)] for v in ("albedo_only", "displacement_only"))
    assert np.abs(alb["depth"] - base["depth"])[head].max() < 1e-4  # albedo moves no surface
    dark = (_rgb8(alb) - _rgb8(base)).mean(-1)[wrinkled]
    assert dark.mean() < -2, dark.mean()  # the furrows' albedo is darker
    assert np.abs(disp["depth"] - base["depth"])[wrinkled].max() > 0.6 * STRIPE_DEPTH
    assert np.abs(_rgb8(disp) - _rgb8(base)).max(-1)[wrinkled].mean() > 1


def test_expansion_maps_show_where_the_skin_stretches(stripe_renders):
    """The expansion weight x drives the expanded maps, and not the compressed ones."""
    base, full = (stripe_renders["expanded"][("forehead_up", v)] for v in ("base", "full"))
    head = base["depth"] < 1e9
    c, x = full["weights"][..., 0], full["weights"][..., 1]
    diff = np.abs(_rgb8(full) - _rgb8(base)).max(-1)
    stretched, compressed = head & (x > 0.5) & (c < 0.05), head & (c > 0.5) & (x < 0.05)
    assert stretched.sum() > 30 and compressed.sum() > 100, (stretched.sum(), compressed.sum())
    assert diff[stretched].mean() > 3, diff[stretched].mean()
    assert np.abs(full["depth"] - base["depth"])[stretched].max() > 0.6 * STRIPE_DEPTH
    assert np.mean(diff[compressed] > 1) < 0.05


def test_base_surface_is_the_mesh(demo_model, stripe_renders):
    """Zero neutral displacement leaves the surface on the mesh (midlevel 0, model units)."""
    view, base = stripe_renders["view"], stripe_renders[("neutral", "base")]
    face = np.flatnonzero(demo_model.regions["face"])
    world = (demo_model.vertices()[face] - view["centre"]) @ view["rotation"].T
    uv, z, _ = R.project(world, view["world_to_camera"], view["K"])
    H, W = base["depth"].shape
    ij = np.floor(uv).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
    err = np.abs(base["depth"][ij[inside, 1], ij[inside, 0]] - z[inside])
    front = err < 0.3  # not hidden behind another part of the face
    assert front.mean() > 0.7 and front.sum() > 200, (front.mean(), front.sum())
    assert np.median(err[front]) < 0.03, np.median(err[front])


def test_neutral_expression_renders_the_same_in_every_variant(stripe_renders):
    """c = x = 0 everywhere: the wrinkle maps must not show (same seed: only render noise)."""
    comp, expa = stripe_renders["neutral"]
    assert comp.max() < 1e-6 and expa.max() < 1e-6
    base = stripe_renders[("neutral", "base")]
    head = base["depth"] < 1e9
    for v in ("albedo_only", "displacement_only", "full"):
        other = stripe_renders[("neutral", v)]
        assert np.abs(_rgb8(other) - _rgb8(base)).max(-1)[head].max() <= 1, v
        assert np.abs(other["depth"] - base["depth"])[head].max() < 1e-4, v


def test_texture_colour_spaces(demo_model, tmp_path):
    """Albedo EXRs are scene-linear colour, displacement maps non-colour data."""
    import bpy

    from stages.render.scene import build_scene
    from stages.render.textures import stage_udim

    tex = stripe_textures(tmp_path / "tex", demo_model, size=16)
    scene = build_scene(demo_model, R.resolve_config({"resolution": 16, "samples": 1}))
    try:
        scene.set_textures(stage_udim(tex, os.fspath(tmp_path / "stage")))
        spaces = {
            os.path.basename(img.filepath).split(".")[0]: img.colorspace_settings.name
            for img in bpy.data.images
            if img.filepath
        }
        assert set(spaces) == set(R.TEXTURE_KINDS), spaces
        for kind, space in spaces.items():
            want = "Non-Color" if kind.endswith("displacement") else "Linear Rec.709"
            assert space == want, (kind, space)
    finally:
        scene.close()


# ------------------------------------------------------------------------------- eyes
def test_material_styles_of_eye_and_mouth_parts():
    from stages.render.blender_styles import is_clear, other_material_style

    for name in ("M_EyeSclera", "M_ScleraLeft", "M_EyeIris", "M_IrisRight", "M_EyePupil"):
        assert other_material_style(name)[2] == "eye", name  # left or right by position
    assert max(other_material_style("M_EyePupil")[0]) < 0.02  # near black
    assert min(other_material_style("M_EyeSclera")[0]) > 0.5  # white of the eye
    iris = other_material_style("M_EyeIris")[0]
    assert max(iris) < 0.3 and iris != other_material_style("M_EyePupil")[0]
    assert other_material_style("M_MouthInterior")[2] == "mouth interior"
    assert other_material_style("M_Teeth")[2] == "mouth interior"
    assert other_material_style("M_EyeLashes")[2] == "hair/other"
    assert other_material_style("M_Unknown")[2] == "hair/other"
    assert is_clear("M_LacrimalFluid") and not is_clear("M_EyeSclera")


def test_eye_shading_finds_layered_ict_eyes(ict_model, demo_model):
    from stages.render.eyes import OFF_EYE_ANGLE, eye_shading

    eyes = eye_shading(ict_model)
    assert eyes.cornea == {"M_ScleraLeft", "M_ScleraRight"}  # the sclera covers the iris
    assert eyes.pupil == {"M_IrisLeft", "M_IrisRight"}  # no pupil material
    v = ict_model.vertices()
    for side, sign in (("L", 1), ("R", -1)):
        centre, axis, radius = eyes.axes[side]
        assert np.sign(centre[0]) == sign and 1.0 < radius < 2.0
        assert axis[2] > 0.98 and np.sign(axis[0]) == sign  # forward, a little outward
    iris = np.isin(ict_model.face_materials, [ict_model.materials.index("M_IrisLeft")])
    iv = np.unique(ict_model.faces.indices[np.repeat(iris, ict_model.faces.sizes)])
    assert eyes.angle[iv].min() < 6 and eyes.angle[iv].max() > 150  # a whole inner ball
    assert np.all(eyes.angle[ict_model.regions["face"] & (v[:, 2] > 12)] == OFF_EYE_ANGLE)
    # blinking moves the lids and the films along them, not the eyeballs
    w = np.zeros(len(ict_model.expression_names))
    w[[ict_model.expression_index(n) for n in ("eyeBlink_L", "eyeBlink_R")]] = 1.0
    moved = np.linalg.norm(ict_model.vertices(expression=w) - v, axis=1)
    assert moved[eyes.angle < OFF_EYE_ANGLE].max() < 1e-6
    demo = eye_shading(demo_model)
    assert not demo.cornea and not demo.pupil


def _luminance(rgb):
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_ict_open_eye_shows_iris_and_pupil_closed_eye_shows_lid(ict_model, tmp_path):
    """Open: a dark pupil at the eye's axis and white sclera beside it; closed: lid skin."""
    from stages.render.eyes import eye_shading

    tex = make_textures(tmp_path / "tex", ict_model.skin_tiles, size=16)
    poses = {"open": {}, "blink": {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0}}
    out, view = frontal_renders(ict_model, tex, poses, ["base"], size=128)
    eyes = eye_shading(ict_model)

    def to_pixels(points):
        world = (np.atleast_2d(points) - view["centre"]) @ view["rotation"].T
        return R.project(world, view["world_to_camera"], view["K"])[0]

    for state, pose in poses.items():
        passes = out[(state, "base")]
        lum, seg = _luminance(passes["rgb"]), segmentation(passes["seg"])
        w = np.zeros(len(ict_model.expression_names))
        for name, value in pose.items():
            w[ict_model.expression_index(name)] = value
        verts = ict_model.vertices(expression=w)
        for side, (centre, axis, radius) in eyes.axes.items():
            px, py = to_pixels(centre + radius * axis)[0].astype(int)
            lid_ix = np.concatenate([ict_model.eyelids[f"{k}_{side}"] for k in ("upper", "lower")])
            uv = to_pixels(verts[lid_ix])
            (x0, y0), (x1, y1) = np.floor(uv.min(0)).astype(int), np.ceil(uv.max(0)).astype(int)
            box = (slice(y0, y1 + 1), slice(x0, x1 + 1))
            near = (slice(py - 1, py + 2), slice(px - 1, px + 2))
            # side "L" is the subject's left (+x): its eyeball is class left_eye
            eye = ID["left_eye" if side == "L" else "right_eye"]
            if state == "open":
                assert seg[py, px] == eye, (side, seg[near])
                assert lum[near].min() < 0.06, (side, lum[near])  # the pupil (and a faint gloss)
                white = (seg[box] == eye) & (lum[box] > 0.25)
                assert white.sum() >= 5, side  # the sclera beside the iris
            else:
                assert seg[py, px] == ID["skin"], (side, seg[near])
                assert np.mean(np.isin(seg[box], EYES)) < 0.05, side  # the lid covers the eye
                # skin, no lash strips over the lid
                assert np.mean(seg[box] == ID["skin"]) > 0.9, side
                assert np.mean(lum[box] < 0.08) < 0.1, side  # no dark band over the lid


# ---------------------------------------------------------------------------- showcase
def _pool_file(path, identity, textures):
    doc = {
        "identities": [identity],
        "tiles": sorted({int(t) for by_tile in textures.values() for t in by_tile}),
        "textures": {identity: {k: {str(t): p for t, p in v.items()} for k, v in textures.items()}},
    }
    path.write_text(json.dumps(doc))
    return path


def test_showcase_figure(demo_model, tmp_path):
    from stages.render.showcase import render_showcase

    pool = _pool_file(tmp_path / "pool.json", "idS", stripe_textures(tmp_path / "t", demo_model))
    res = render_showcase(
        None,
        pool,
        tmp_path / "fig" / "showcase.png",
        identity="idS",
        expressions=("frown", "surprise"),
        size=48,
        samples=2,
        config={"tension": {"strength": 8.0}},
        model=demo_model,
        progress=lambda s: None,
    )
    fig = read_image(res["out"])
    w, h = res["resolution"]
    assert h == 48 and w > h  # wider than high: both eyes and the forehead
    assert fig.shape[0] > 3 * h and fig.shape[1] > 2 * w  # base, full, difference; 2 columns
    assert res["stats"]["surprise"]["p99"] > 10 and res["stats"]["surprise"]["compressed_pixels"]
    # the third row is the stretched |full - base|: bright where surprise's forehead folds
    band = max(24, h // 8)
    gap = 4
    diff_row = fig[band + 2 * (h + gap) + gap : band + 3 * (h + gap), band + gap :]
    assert diff_row.shape[0] == h
    assert (
        diff_row[:, w + gap :].max() > 0.5
        and diff_row[:, w + gap :].mean() > diff_row[:, :w].mean() * 0.5
    )
    assert len(res["seconds"]) == 4


def test_showcase_bad_input(demo_model, tmp_path):
    from stages.render.showcase import render_showcase

    pool = _pool_file(tmp_path / "pool.json", "idS", stripe_textures(tmp_path / "t", demo_model, 8))
    kw = dict(model=demo_model, progress=lambda s: None)
    with pytest.raises(
        InputError, match=r"pool\.json: identity 'nobody' is not in the render pool"
    ):
        render_showcase(None, pool, tmp_path / "a.png", identity="nobody", **kw)
    with pytest.raises(InputError, match="unknown showcase expression 'yawn'"):
        render_showcase(None, pool, tmp_path / "a.png", identity="idS", expressions=["yawn"], **kw)
    with pytest.raises(InputError, match=r"missing\.json: render pool listing does not exist"):
        render_showcase(None, tmp_path / "missing.json", tmp_path / "a.png", identity="idS", **kw)
    assert not (tmp_path / "a.png").exists()
