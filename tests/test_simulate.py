"""Scan simulator: layout, readers, misalignment, wrinkle physics, artefacts, determinism."""

from __future__ import annotations

import hashlib
import json
import os

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from stages.errors import InputError
from stages.facemodel.surface import rasterize_vertex_values
from stages.imageio import read_image
from stages.mesh import read_mesh
from stages.simulate import (
    DEFAULT_POSED_EXPRESSIONS,
    check_sim_config,
    identity_table,
    load_truth,
    read_manifest,
    simulate_identity,
    to_model_frame,
    verify_manifest,
)
from stages.simulate.scan import subdivide

SIZE = 256
EXPRS = {k: DEFAULT_POSED_EXPRESSIONS[k] for k in ("surprise", "frown")}
QUIET = {"progress": lambda *_: None}


def _tree(root) -> dict[str, str]:
    out = {}
    for folder, _, files in os.walk(root):
        for name in files:
            p = os.path.join(folder, name)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


@pytest.fixture(scope="module")
def demo_lib(demo_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("scans")
    manifest = simulate_identity(
        demo_model, "id000", out, seed=7, identity_index=0, expressions=EXPRS,
        texture_size=SIZE, **QUIET,
    )  # fmt: skip
    return out / "id000", manifest


def expected_files(scans, tiles, expressions):
    files = {"manifest.json", "preview.png", "truth/identity.json"}
    for s in scans:
        files |= {f"{s}/{n}" for n in ("scan.obj", "albedo.exr", "displacement.exr")}
        files.add(f"{s}/landmarks.json")
        files |= {
            f"truth/{s}/{n}"
            for n in (
                "vertices.npy", "transform.json", "expression.json", "artefacts.json",
                "artefacts_scan.png",
            )
        }  # fmt: skip
        for t in tiles:
            files |= {
                f"truth/{s}/{n}.{t}.exr"
                for n in ("albedo", "displacement", "raw_albedo", "raw_displacement")
            }
            files.add(f"truth/{s}/artefacts.{t}.png")
    files.add("neutral/edit_mask.png")  # the artist's edit layer, scan UV
    for e in expressions:
        files.add(f"truth/{e}/tension.npy")
        for t in tiles:
            files |= {
                f"truth/{e}/{n}.{t}.exr"
                for n in ("wrinkle_displacement", "wrinkle_albedo", "compression")
            }
    return files


# ---------------------------------------------------------------- layout and readers
def test_layout_and_readers(demo_lib, demo_model):
    root, manifest = demo_lib
    assert read_manifest(root) == manifest
    assert manifest["scans"] == ["neutral", "surprise", "frown"]
    assert manifest["tiles"] == demo_model.skin_tiles == [1001]
    files = {os.path.relpath(p, root) for p in map(str, root.rglob("*")) if os.path.isfile(p)}
    assert files == expected_files(manifest["scans"], manifest["tiles"], EXPRS)
    assert set(manifest["files"]) == files - {"manifest.json"}
    assert verify_manifest(root) == []
    assert not [p for p in os.listdir(root.parent) if p.startswith(".")]  # no partial left
    scan_size = manifest["scan_texture_size"]  # 1.5x the baked density on the coarsest tile
    assert scan_size % 64 == 0 and 1.5 * SIZE <= scan_size <= 4 * SIZE
    for scan in manifest["scans"]:
        mesh = read_mesh(root / scan / "scan.obj")
        assert mesh.uvs is not None and mesh.n_faces > 0
        assert read_image(root / scan / "albedo.exr", channels=3, size=scan_size).min() >= 0
        read_image(root / scan / "displacement.exr", channels=1, size=scan_size)
        lm = json.loads((root / scan / "landmarks.json").read_text())
        assert lm["convention"] == "ibug68" and np.shape(lm["points"]) == (68, 3)
    # the edit layer marks the neutral's artefacts in the scan atlas, nothing in model UV
    edit = read_image(root / "neutral" / "edit_mask.png", channels=1, size=scan_size)[..., 0]
    truth_scan = read_image(root / "truth" / "neutral" / "artefacts_scan.png")[..., 0]
    assert np.array_equal(edit > 0.5, truth_scan > 0.5) and (edit > 0.5).sum() > 50
    assert set(manifest["wrinkle_energy_mm"]) == set(EXPRS)
    assert all(v > 0 for v in manifest["wrinkle_energy_mm"].values())
    preview = read_image(root / "preview.png")
    assert preview.shape[1] == 3 * preview.shape[0] and preview.std() > 0.01
    ident = load_truth(root)
    assert 20 <= ident["age"] <= 80 and len(ident["coefficients"]) == len(demo_model.identity_names)


# ---------------------------------------------------------------- scans are raw
def _dense_truth(model, vertices):
    from stages.facemodel.surface import skin_triangles

    vt, ut = skin_triangles(model)
    v, t, _ = subdivide(vertices, vt, model.uvs[ut])
    v, _, _ = subdivide(v, t, np.zeros((len(t), 3, 2)))
    return cKDTree(v)


@pytest.mark.parametrize("scan", ["neutral", "surprise"])
def test_scans_are_raw_and_unaligned(demo_lib, demo_model, scan):
    root, _ = demo_lib
    mesh = read_mesh(root / scan / "scan.obj")
    truth = load_truth(root, scan)
    assert mesh.n_vertices != demo_model.n_vertices
    assert len(mesh.uvs) != len(demo_model.uvs) or not np.allclose(mesh.uvs, demo_model.uvs)
    tree = _dense_truth(demo_model, truth["vertices"])
    before, _ = tree.query(mesh.vertices)
    after, _ = tree.query(to_model_frame(mesh.vertices, truth["transform"]))
    assert before.mean() > 5.0  # cm: not aligned
    # within sensor noise + displacement (+ the sampling of the truth surface)
    assert np.median(after) < 0.04 and np.percentile(after, 99) < 0.12
    # partial coverage: the back of the head is missing
    assert mesh.n_vertices < 4**1 * 0.9 * demo_model.n_vertices


def test_scan_landmarks_near_truth(demo_lib, demo_model):
    root, _ = demo_lib
    truth = load_truth(root, "surprise")
    pts = np.asarray(json.loads((root / "surprise" / "landmarks.json").read_text())["points"])
    err = np.linalg.norm(
        to_model_frame(pts, truth["transform"]) - truth["vertices"][demo_model.landmarks], axis=1
    )
    assert 0.05 < err.mean() < 0.25  # 0.5 .. 2.5 mm of noise


# ---------------------------------------------------------------- wrinkle physics
def _forehead(model, vertices, size):
    lm = vertices[model.landmarks]
    above = vertices[:, 1] > lm[17:27, 1].max() + 0.5
    mask = (model.regions["hockey"] & above).astype(np.float32)
    img, cov = rasterize_vertex_values(model, mask, size)[1001]
    return (img[..., 0] > 0.99) & cov


def furrow_alignment(wrinkle, compression, region, sigma):
    """Mean |cos| between the structure-tensor main axis of ``wrinkle`` and the compression."""
    gy, gx = np.gradient(wrinkle.astype(np.float64))
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), sigma)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), sigma)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), sigma)
    ang = 0.5 * np.arctan2(2 * jxy, jxx - jyy)
    e = np.stack([np.cos(ang), np.sin(ang)], -1)
    return np.abs((e * compression[..., 1:3]).sum(-1))[region]


def test_furrows_follow_compression(demo_lib, demo_model):
    root, _ = demo_lib
    truth = load_truth(root, "surprise")
    wrinkle = read_image(truth["paths"]["wrinkle_displacement"][1001])[..., 0]
    comp = read_image(truth["paths"]["compression"][1001])
    forehead = _forehead(demo_model, truth["vertices"], SIZE)
    compressed = comp[..., 0] > 0.04
    region = forehead & compressed
    assert region.sum() > 200
    cos = furrow_alignment(wrinkle, comp, region, sigma=4.0)
    assert cos.mean() > 0.8, cos.mean()
    assert np.abs(comp[..., 2][region]).mean() > 0.8  # compression vertical: horizontal lines
    skin = rasterize_vertex_values(demo_model, np.ones(demo_model.n_vertices), SIZE)[1001][1]
    energy_in = np.mean(wrinkle[skin & compressed] ** 2)
    energy_out = np.mean(wrinkle[skin & (comp[..., 0] < 0.01)] ** 2)
    assert energy_in > 50 * energy_out
    assert wrinkle[region].min() < -0.005  # tenths of a millimetre deep
    # the truth tension file agrees with the rasterised compression
    t = truth["tension"]
    assert t.shape == (demo_model.n_vertices,) and t.max() > 0.04
    # furrows darken the albedo where they are deep
    walb = read_image(truth["paths"]["wrinkle_albedo"][1001]).mean(-1)
    deep = wrinkle < -0.5 * (-wrinkle.min())
    assert (
        walb[deep].mean() < 0
        and np.abs(walb[~compressed & skin]).mean() < 0.25 * np.abs(walb[deep]).mean()
    )


def test_glabella_lines_in_frown(demo_lib, demo_model):
    root, _ = demo_lib
    truth = load_truth(root, "frown")
    wrinkle = read_image(truth["paths"]["wrinkle_displacement"][1001])[..., 0]
    comp = read_image(truth["paths"]["compression"][1001])
    region = comp[..., 0] > 0.04
    assert region.sum() > 50
    cos = furrow_alignment(wrinkle, comp, region, sigma=4.0)
    assert cos.mean() > 0.7
    # between the inner brow ends the skin is pushed together sideways: vertical lines
    v = truth["vertices"]
    lm = v[demo_model.landmarks]
    glabella = (
        (np.abs(v[:, 0] - 0.5 * (lm[21, 0] + lm[22, 0])) < 0.4 * abs(lm[22, 0] - lm[21, 0]))
        & (v[:, 1] > lm[27, 1])
        & (v[:, 1] < lm[21, 1] + 1.5)
        & demo_model.regions["hockey"]
    )
    img, cov = rasterize_vertex_values(demo_model, glabella.astype(np.float32), SIZE)[1001]
    gl = (img[..., 0] > 0.99) & cov & region
    assert gl.sum() > 10
    assert np.abs(comp[..., 1][gl]).mean() > 0.7, np.abs(comp[..., 1][gl]).mean()


# ---------------------------------------------------------------- artefacts
@pytest.mark.parametrize("scan", ["neutral", "surprise"])
def test_artefacts_only_inside_mask(demo_lib, demo_model, scan):
    root, _ = demo_lib
    p = load_truth(root, scan)["paths"]
    for t in (1001,):
        mask = read_image(p["artefacts"][t])[..., 0] > 0.5
        for key in ("albedo", "displacement"):
            raw = read_image(p[f"raw_{key}"][t])
            true = read_image(p[key][t])
            diff = np.any(raw != true, axis=-1)
            assert not (diff & ~mask).any()
            assert diff.sum() > 0.5 * mask.sum()
        _, hockey_cov = rasterize_vertex_values(
            demo_model, demo_model.regions["hockey"].astype(np.float32), SIZE
        )[t]
        hockey = (
            rasterize_vertex_values(
                demo_model, demo_model.regions["hockey"].astype(np.float32), SIZE
            )[t][0][..., 0]
            > 0.5
        )
        inside = (mask & hockey).sum()
        assert mask.sum() > 500
        assert 0 < inside < 0.35 * mask.sum()  # mostly hairline/ears/neck, a few on the face
    scan_mask = read_image(p["artefacts_scan"])
    scan_size = demo_lib[1]["scan_texture_size"]
    assert scan_mask.shape[:2] == (scan_size, scan_size) and scan_mask.max() == 1.0


# ---------------------------------------------------------------- determinism
def test_same_seed_same_files_other_seed_differs(demo_model, tmp_path):
    kw = dict(identity_index=3, expressions={"blink": DEFAULT_POSED_EXPRESSIONS["blink"]},
              texture_size=128, **QUIET)  # fmt: skip
    simulate_identity(demo_model, "id003", tmp_path / "a", seed=11, **kw)
    simulate_identity(demo_model, "id003", tmp_path / "b", seed=11, **kw)
    simulate_identity(demo_model, "id003", tmp_path / "c", seed=12, **kw)
    a, b, c = (_tree(tmp_path / x / "id003") for x in "abc")
    assert a == b
    assert set(a) == set(c)
    differ = [k for k in a if a[k] != c[k]]
    assert "neutral/scan.obj" in differ and "neutral/albedo.exr" in differ


# ---------------------------------------------------------------- ICT
@pytest.mark.ict
def test_ict_model(ict_model, tmp_path):
    manifest = simulate_identity(
        ict_model, "id000", tmp_path, seed=3, identity_index=0,
        expressions={"surprise": DEFAULT_POSED_EXPRESSIONS["surprise"]}, texture_size=SIZE,
        **QUIET,
    )  # fmt: skip
    root = tmp_path / "id000"
    assert manifest["tiles"] == [1001, 1002]
    files = {os.path.relpath(p, root) for p in map(str, root.rglob("*")) if os.path.isfile(p)}
    assert files == expected_files(manifest["scans"], [1001, 1002], ["surprise"])
    truth = load_truth(root, "surprise")
    mesh = read_mesh(root / "surprise" / "scan.obj")
    assert mesh.n_vertices != ict_model.n_vertices
    tree = _dense_truth(ict_model, truth["vertices"])
    after, _ = tree.query(to_model_frame(mesh.vertices, truth["transform"]))
    assert np.median(after) < 0.05
    for t in (1001, 1002):
        mask = read_image(truth["paths"]["artefacts"][t])[..., 0] > 0.5
        raw = read_image(truth["paths"]["raw_albedo"][t])
        true = read_image(truth["paths"]["albedo"][t])
        assert not (np.any(raw != true, axis=-1) & ~mask).any()
    wrinkle = read_image(truth["paths"]["wrinkle_displacement"][1001])[..., 0]
    comp = read_image(truth["paths"]["compression"][1001])
    forehead = _forehead(ict_model, truth["vertices"], SIZE) & (comp[..., 0] > 0.04)
    assert forehead.sum() > 100
    assert furrow_alignment(wrinkle, comp, forehead, sigma=4.0).mean() > 0.8
    assert np.abs(comp[..., 2][forehead]).mean() > 0.8  # raised brows: horizontal lines
    assert (root / "preview.png").exists()


# ---------------------------------------------------------------- config
def test_identity_table():
    table = identity_table(6, 3, ["smile"])
    assert table == identity_table(6, 3, ["smile"])
    assert [n for n, _ in table] == [f"id{i:03d}" for i in range(6)]
    assert [h for _, h in table] == [True] * 3 + [False] * 3
    assert not any(h for _, h in identity_table(4, 2, []))


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"expressions": ["smile", "laugh"]}, ["laugh", "surprise"]),
        ({"expressions": {"x": {"browUp": 1.0}}}, ["browUp", "browInnerUp_L"]),
        ({"texture_size": 1000}, ["power of two", "1000"]),
        ({"n_identities": 2, "n_with_expressions": 3}, ["n_with_expressions", "3", "2"]),
        ({"expressions": {"neutral": {"jawOpen": 1}}}, ["neutral"]),
    ],
)
def test_bad_config(demo_model, kwargs, words):
    with pytest.raises(InputError) as err:
        check_sim_config(demo_model, **kwargs)
    for w in words:
        assert w in str(err.value)


def test_good_config_resolves(demo_model):
    out = check_sim_config(demo_model, expressions=list(DEFAULT_POSED_EXPRESSIONS))
    assert list(out) == list(DEFAULT_POSED_EXPRESSIONS)


def test_simulate_rejects_bad_shape(demo_model, tmp_path):
    with pytest.raises(InputError, match="unknown shape 'nope'"):
        simulate_identity(demo_model, "id000", tmp_path, seed=0, identity_index=0,
                          expressions={"x": {"nope": 1.0}}, texture_size=64, **QUIET)  # fmt: skip
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------- atomicity
def test_failure_midway_leaves_nothing(demo_model, tmp_path, monkeypatch):
    import stages.simulate.capture as run

    kw = dict(seed=5, identity_index=1, expressions={}, texture_size=64, **QUIET)
    simulate_identity(demo_model, "id001", tmp_path, **kw)
    before = _tree(tmp_path / "id001")
    calls = {"n": 0}
    real = run.write_mesh

    def failing(path, mesh):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full (simulated)")
        real(path, mesh)

    monkeypatch.setattr(run, "write_mesh", failing)
    exprs = {"blink": DEFAULT_POSED_EXPRESSIONS["blink"]}
    with pytest.raises(OSError, match="simulated"):
        simulate_identity(demo_model, "id002", tmp_path, **{**kw, "expressions": exprs})
    assert not (tmp_path / "id002").exists()
    calls["n"] = 0
    with pytest.raises(OSError, match="simulated"):  # a rerun over a complete folder
        simulate_identity(demo_model, "id001", tmp_path, **{**kw, "expressions": exprs})
    assert _tree(tmp_path / "id001") == before
    assert sorted(os.listdir(tmp_path)) == ["id001"]  # no partial folders left


# ------------------------------------------------------------- scan atlas: a known answer
def _true_registration_bake(model, root, scan, size):
    """Bake one simulated scan onto the model with its true pose and true vertices."""
    from stages.facemodel.surface import skin_triangles
    from stages.mesh.normals import vertex_normals
    from stages.register.bake import BakeMesh, BakeScan, bake_tile
    from stages.register.geometry import SurfaceQuery
    from stages.register.rigid import Similarity
    from stages.register.scan import load_scan

    truth, s = load_truth(root, scan), load_scan(os.path.join(root, scan))
    tr = truth["transform"]
    pose = Similarity(tr["scale"], tr["R"], tr["t"])
    surface = SurfaceQuery(pose.inverse_apply(s.vertices), s.tris)
    vt, ut = skin_triangles(model)
    v = truth["vertices"]
    out = bake_tile(
        BakeMesh(v, vertex_normals(v, vt), vt, model.uvs, ut),
        BakeScan(surface, s.uvs, s.uv_tris, s.albedo, s.displacement), 1001, size, 0.05,
    )  # fmt: skip
    return out["displacement"][..., 0].astype(np.float64), out["coverage"]


@pytest.mark.slow
@pytest.mark.parametrize("which", ["demo", "ict"])
def test_scan_atlas_bakes_back_to_truth(which, demo_model, request, tmp_path):
    """With the true registration, baking a scan gives back its true wrinkles.

    This fails when the scan's own atlas maps two surfaces to one place (a projection that
    folds at the eyelids, nostrils and lips, or a camera chart holding occluded faces): the
    bake then reads the other surface's texels there.
    """
    model = demo_model if which == "demo" else request.getfixturevalue("ict_model")
    expr = {"surprise": DEFAULT_POSED_EXPRESSIONS["surprise"]}
    size = 512  # at 256 px the simulated pores and grain are below a texel: resampling noise
    simulate_identity(
        model, "id000", tmp_path, seed=3, identity_index=0, expressions=expr,
        texture_size=size, **QUIET,
    )  # fmt: skip
    root = str(tmp_path / "id000")
    bn, cn = _true_registration_bake(model, root, "neutral", size)
    be, ce = _true_registration_bake(model, root, "surprise", size)
    wrinkle = read_image(os.path.join(root, "truth", "surprise", "wrinkle_displacement.1001.exr"))
    raw = read_image(os.path.join(root, "truth", "neutral", "raw_displacement.1001.exr"))
    both = cn & ce
    assert both.mean() > 0.2
    x, w = (be - bn)[both], wrinkle[..., 0][both].astype(np.float64)
    corr = np.corrcoef(x, w)[0, 1]
    assert corr >= 0.9, f"{which}: true-registration bake corr {corr:.3f}"
    # the neutral's measured surface comes back to a small share of the relief's spread
    err = (bn - raw[..., 0])[cn]
    assert err.std() <= 0.25 * raw[..., 0][cn].std(), (err.std(), raw[..., 0][cn].std())


def test_expression_truth_is_the_scans_truth_and_new_mixes_have_their_own(demo_lib, demo_model):
    """For a scanned expression the in-memory truth equals the scan's ``truth/`` files; a mix no
    scan holds gets furrows where its own mesh compresses."""
    from stages.facemodel.expressions import NOVEL_EXPRESSIONS
    from stages.simulate.expression_truth import IdentityTruth, expression_truth

    root, manifest = demo_lib
    kw = {"seed": 7, "identity_index": 0, "texture_size": SIZE}
    truth = expression_truth(demo_model, manifest["expressions"]["frown"], **kw)
    person = IdentityTruth(demo_model, **kw)
    np.testing.assert_array_equal(
        truth.vertices, np.load(root / "truth" / "frown" / "vertices.npy")
    )
    for tile in demo_model.skin_tiles:
        for kind, ours in (("albedo", truth.albedo), ("displacement", truth.displacement)):
            stored = read_image(root / "truth" / "frown" / f"{kind}.{tile}.exr")
            ours = np.asarray(ours[tile], np.float32).reshape(stored.shape)
            half = ours.astype(np.float16).astype(np.float32)
            assert np.array_equal(stored, half) or np.array_equal(stored, ours), (kind, tile)
    # a novel mix: the furrows' depth follows its compression, and it differs from the frown
    novel = person.expression(NOVEL_EXPRESSIONS["brow_raise_smile"])
    tile = demo_model.skin_tiles[0]
    change = novel.displacement[tile] - novel.neutral_displacement[tile]
    # furrows are valleys (cm); stretched skin only gets shallower pores
    assert change.min() < -0.01 and change.max() < 0.1 * -change.min()
    assert not np.allclose(change, truth.displacement[tile] - truth.neutral_displacement[tile])
    assert (novel.tension > 0.05).any()
