"""Texture cleanup: coarse mask, MOG2 fine mask, masked blend, file entry points."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from stages.clean import (
    CleanFiles,
    CleanMasks,
    CleanParams,
    FineMaskFiles,
    clean_textures,
    coarse_mask,
    fine_mask,
    keep_weight,
    run_clean_textures,
    run_coarse_mask,
    run_fine_mask,
)
from stages.errors import InputError
from stages.facemodel.surface import rasterize_vertex_values
from stages.imageio import read_image, write_image
from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

SIZE = 256
QUIET = {"progress": lambda *_: None}


def _read(path):
    return read_image(path)


def _load_identity(root, tiles, expressions):
    """Per tile: clean neutral, raw neutral, truth and raw of every expression, masks."""
    out = {}
    for t in tiles:
        d = {
            "clean_a": _read(root / "truth" / "neutral" / f"albedo.{t}.exr"),
            "clean_d": _read(root / "truth" / "neutral" / f"displacement.{t}.exr")[..., 0],
        }
        for scan in ("neutral", *expressions):
            tr = root / "truth" / scan
            d[scan] = {
                "true_a": _read(tr / f"albedo.{t}.exr"),
                "raw_a": _read(tr / f"raw_albedo.{t}.exr"),
                "raw_d": _read(tr / f"raw_displacement.{t}.exr")[..., 0],
                "artefacts": _read(tr / f"artefacts.{t}.png")[..., 0] > 0.5,
            }
            if scan != "neutral":
                d[scan]["wrinkle"] = _read(tr / f"wrinkle_displacement.{t}.exr")[..., 0]
        out[t] = d
    return out


def _library(model, tmp, identity, index, expressions, seed):
    simulate_identity(
        model, identity, tmp, seed=seed, identity_index=index, texture_size=SIZE,
        expressions={k: DEFAULT_POSED_EXPRESSIONS[k] for k in expressions}, **QUIET,
    )  # fmt: skip
    root = tmp / identity
    return root, _load_identity(root, list(model.skin_tiles), expressions)


@pytest.fixture(scope="module")
def demo_data(demo_model, tmp_path_factory):
    """Two demo identities: index 0 without stubble, index 1 with (seed 7)."""
    tmp = tmp_path_factory.mktemp("clean_demo")
    ids = {}
    for index in (0, 1):
        ids[index] = _library(demo_model, tmp, f"id{index:03d}", index, ["surprise", "smile"], 7)
    return demo_model, coarse_mask(demo_model, SIZE), ids


@pytest.fixture(scope="module")
def ict_data(ict_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clean_ict")
    root, data = _library(ict_model, tmp, "id000", 0, ["surprise"], 3)
    return ict_model, coarse_mask(ict_model, SIZE), root, data


def _iou(a, b, region):
    return (a & b & region).sum() / max(((a | b) & region).sum(), 1)


def _psnr(a, b, region):
    return 10 * np.log10(1.0 / np.mean((a - b)[region] ** 2))


# ------------------------------------------------------------------ params
def test_params_defaults_and_errors():
    p = CleanParams.from_dict(None)
    assert p.history == 1 and p.detect_shadows is False
    assert CleanParams.from_dict({"close_kernel": 5}).close_kernel == 5
    with pytest.raises(InputError, match="unknown clean parameter.*varThreshold"):
        CleanParams.from_dict({"varThreshold": 10})
    with pytest.raises(InputError, match="open_kernel must be an odd"):
        CleanParams.from_dict({"open_kernel": 4})
    with pytest.raises(InputError, match="var_threshold"):
        CleanParams.from_dict({"var_threshold": 0})


# ------------------------------------------------------------------ coarse mask
def _far_texels(model, size, frac=0.25):
    """Per tile: texels fully inside skin far (> frac of the head diagonal) from hockey/neck."""
    keep = model.regions["hockey"] | model.regions["neck"]
    v = model.template
    diag = np.linalg.norm(v.max(0) - v.min(0))
    dist, _ = cKDTree(v[keep]).query(v)
    far = (dist > frac * diag).astype(np.float32)
    return {t: (img[..., 0] > 0.999) & cov for t, (img, cov) in
            rasterize_vertex_values(model, far, size).items()}  # fmt: skip


def _check_coarse(model, masks):
    inside = rasterize_vertex_values(
        model, (model.regions["hockey"] | model.regions["neck"]).astype(np.float32), SIZE
    )
    far = _far_texels(model, SIZE)
    assert set(masks) == set(model.skin_tiles)
    n_far = 0
    for t, m in masks.items():
        assert m.shape == (SIZE, SIZE) and m.dtype == np.float32
        assert m.min() >= 0 and m.max() <= 1
        region = (inside[t][0][..., 0] > 0.999) & inside[t][1]
        if region.any():
            assert (m[region] >= 0.5).mean() > 0.97
            assert m[region].mean() > 0.85
        assert np.all(m[far[t]] == 0)
        n_far += int(far[t].sum())
    assert n_far > 100  # the check above looked at something
    soft = sum(int(((m > 0.02) & (m < 0.98)).sum()) for m in masks.values())
    assert soft > 100


def test_coarse_mask_demo(demo_model):
    masks = coarse_mask(demo_model, SIZE, feather_px=8)
    _check_coarse(demo_model, masks)
    hard = coarse_mask(demo_model, SIZE, feather_px=0)[1001]
    assert set(np.unique(hard)) <= {0.0, 1.0}
    # the top of the demo head (far from face and neck) is zero
    top = demo_model.template[:, 1] > np.percentile(demo_model.template[:, 1], 97)
    img, cov = rasterize_vertex_values(demo_model, top.astype(np.float32), SIZE)[1001]
    assert np.all(masks[1001][(img[..., 0] > 0.999) & cov] == 0)


@pytest.mark.ict
def test_coarse_mask_ict(ict_model):
    masks = coarse_mask(ict_model, SIZE, feather_px=8)
    assert sorted(masks) == [1001, 1002]
    _check_coarse(ict_model, masks)
    assert masks[1002].max() == 1.0  # the neck lies in the back-of-head tile


def test_coarse_mask_unknown_region(demo_model):
    with pytest.raises(ValueError, match="unknown coarse-mask region"):
        coarse_mask(demo_model, 64, regions=("hockey", "scalp"))


# ------------------------------------------------------------------ fine mask + cleaning
def _evaluate(coarse, data, expressions, params=None):
    """Figures per tile; asserts the acceptance thresholds."""
    rows = []
    for t, d in data.items():
        c = coarse[t]
        region, core = c > 0, c >= 0.5
        n = d["neutral"]
        fine = fine_mask(d["clean_a"], d["clean_d"], n["raw_a"], n["raw_d"], c, params)
        iou_n = _iou(fine, n["artefacts"], region)
        assert iou_n >= 0.8, (t, iou_n)
        for e in expressions:
            x = d[e]
            sig = np.abs(x["wrinkle"]) > 0.1 * np.abs(x["wrinkle"]).max()
            kept = 1 - (sig & fine).sum() / max(sig.sum(), 1)
            assert kept >= 0.95, (t, e, kept)
            cl_a, _ = clean_textures(
                x["raw_a"], x["raw_d"], d["clean_a"], d["clean_d"], CleanMasks(c, fine)
            )
            raw_psnr = _psnr(x["raw_a"], x["true_a"], core)
            cl_psnr = _psnr(cl_a, x["true_a"], core)
            # artefacts are identity-specific (same texels in every scan of the identity), so
            # the neutral's fine mask cleans the expression scans: the acceptance criterion
            assert cl_psnr >= 35 and cl_psnr > raw_psnr, (t, e, raw_psnr, cl_psnr)
            assert _iou(fine, x["artefacts"], region) >= 0.8, (t, e)
            # identity-stable artefacts (the neutral's, composed onto the true expression):
            # the case the method is for
            stable = np.where(n["artefacts"][..., None], n["raw_a"], x["true_a"])
            st_a, _ = clean_textures(
                stable, x["raw_d"], d["clean_a"], d["clean_d"], CleanMasks(c, fine)
            )
            st_raw, st_cl = _psnr(stable, x["true_a"], core), _psnr(st_a, x["true_a"], core)
            assert st_cl >= 35 and st_cl > st_raw, (t, e, st_raw, st_cl)
            rows.append((t, e, iou_n, _iou(fine, x["artefacts"], region), kept,
                         raw_psnr, cl_psnr, st_raw, st_cl))  # fmt: skip
    for r in rows:
        print(
            "tile {} {}: IoU neutral {:.3f} expr {:.3f}, wrinkles kept {:.3f}, PSNR raw {:.2f} "
            "cleaned {:.2f}, stable raw {:.2f} cleaned {:.2f}".format(*r)
        )
    return rows


@pytest.mark.parametrize("index", [0, 1], ids=["no_stubble", "stubble"])
def test_fine_mask_and_cleaning_demo(demo_data, index):
    _, coarse, ids = demo_data
    _evaluate(coarse, ids[index][1], ["surprise", "smile"])


@pytest.mark.ict
def test_fine_mask_and_cleaning_ict(ict_data):
    _, coarse, _, data = ict_data
    rows = _evaluate(coarse, data, ["surprise"])
    assert sorted({r[0] for r in rows}) == [1001, 1002]


def test_identical_raw_gives_empty_mask(demo_data):
    _, coarse, ids = demo_data
    d = ids[1][1][1001]
    assert not fine_mask(d["clean_a"], d["clean_d"], d["clean_a"], d["clean_d"], coarse[1001]).any()
    # and the artefacts are found at all (the test above is not vacuous)
    n = d["neutral"]
    assert fine_mask(d["clean_a"], d["clean_d"], n["raw_a"], n["raw_d"], coarse[1001]).sum() > 100


def test_dilation_margin_trades_iou(demo_data):
    _, coarse, ids = demo_data
    d = ids[0][1][1001]
    n = d["neutral"]
    base = fine_mask(d["clean_a"], d["clean_d"], n["raw_a"], n["raw_d"], coarse[1001])
    wide = fine_mask(d["clean_a"], d["clean_d"], n["raw_a"], n["raw_d"], coarse[1001],
                     {"dilation_px": 2})  # fmt: skip
    assert wide.sum() > 2 * base.sum() and (base <= wide).all()


def test_blend_weights_and_coverage_hole(demo_data):
    _, coarse, ids = demo_data
    d = ids[0][1][1001]
    x, n = d["surprise"], d["neutral"]
    c = coarse[1001]
    fine = fine_mask(d["clean_a"], d["clean_d"], n["raw_a"], n["raw_d"], c)
    cov = np.ones((SIZE, SIZE), bool)
    cov[100:130, 100:140] = False  # a hole the scan did not cover
    a, disp = clean_textures(
        x["raw_a"],
        x["raw_d"],
        d["clean_a"],
        d["clean_d"],
        CleanMasks(c, fine, cov),
        2,
        fill="neutral",
    )
    assert a.shape == (SIZE, SIZE, 3) and disp.shape == (SIZE, SIZE)
    replaced = fine | ~cov | (c == 0)
    np.testing.assert_allclose(a[replaced], d["clean_a"][replaced], atol=1e-6)
    np.testing.assert_allclose(disp[replaced], d["clean_d"][replaced], atol=1e-6)
    w = keep_weight(c, fine, cov, 2)
    keep = w == 1
    assert keep.sum() > 1000
    np.testing.assert_array_equal(a[keep], x["raw_a"][keep])
    soft = (w > 0) & (w < 1)
    assert soft[95:135, 95:145].any()  # feathered border around the hole
    # no seam: the hard-mask result differs from the soft one only in a thin band
    hard = keep_weight(c, fine, cov, 0)
    assert ((hard > 0) & (hard < 1)).sum() < ((w > 0) & (w < 1)).sum()


def test_transfer_fill_keeps_a_fold_under_an_artefact():
    """A fold that crosses an identity-stable artefact stays whole under the transfer fill.

    Known answer: the expression is the neutral plus a sinusoidal fold field; an artefact (a
    raised dark strand) sits at the same texels of both scans. Under the fine mask the
    transfer fill must give back the clean neutral plus the fold (inpainted from around), the
    neutral fill the clean neutral alone; outside the mask both equal the expression.
    """
    S = 128
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    clean_d = 0.01 * np.sin(xx / 9.0) * np.cos(yy / 13.0)
    clean_a = np.stack([0.5 + 0.1 * np.sin(xx / 7.0)] * 3, -1).astype(np.float32)
    fold = (-0.02 * np.exp(-(((yy - 64) / 6.0) ** 2))).astype(np.float32)  # a horizontal fold
    strand = (np.abs(xx - 64) <= 2) & (yy > 20) & (yy < 108)  # a vertical strand across it
    raw_d = np.where(strand, clean_d + 0.05, clean_d).astype(np.float32)
    raw_a = np.where(strand[..., None], 0.05, clean_a).astype(np.float32)
    expr_d = np.where(strand, raw_d, clean_d + fold).astype(np.float32)
    expr_a = np.where(strand[..., None], raw_a, clean_a * (1.0 + 2.0 * fold[..., None]))
    coarse = np.ones((S, S), np.float32)
    args = (expr_a, expr_d, clean_a, clean_d, CleanMasks(coarse, strand))
    a_t, d_t = clean_textures(*args, fill="transfer")
    a_n, d_n = clean_textures(*args, fill="neutral")
    inside = strand
    err_t = np.abs(d_t - (clean_d + fold))[inside]
    err_n = np.abs(d_n - (clean_d + fold))[inside]
    # inside the mask the fold comes back (within a fifth of its depth at worst, at the
    # fold's centre line where the membrane fill flattens the peak), where the neutral fill
    # cuts it
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    print(f"fold error under the mask: transfer rms {rms(err_t):.4f} max {err_t.max():.4f}, "
          f"neutral rms {rms(err_n):.4f} max {err_n.max():.4f}")  # fmt: skip
    assert err_t.max() < 0.2 * 0.02 and rms(err_t) < 0.2 * rms(err_n)
    err_a = np.abs(a_t - clean_a * (1.0 + 2.0 * fold[..., None]))[inside]
    assert err_a.max() < 0.2 * np.abs(2.0 * fold[..., None] * clean_a).max()
    assert (d_t[inside] < raw_d[inside] - 0.04).all()  # no artefact texel survives
    away = ~(cv_dilate(strand, 6))
    np.testing.assert_array_equal(d_t[away], expr_d[away])
    np.testing.assert_array_equal(a_t[away], expr_a[away])
    with pytest.raises(ValueError, match="fill"):
        clean_textures(*args, fill="median")


def test_inpaint_region_is_the_harmonic_fill():
    """Known answers: a linear ramp is filled exactly; a fill stays within its boundary."""
    from stages.clean.core import inpaint_region

    S = 64
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    ramp = (0.3 * xx - 0.2 * yy + 1.0).astype(np.float32)
    region = np.zeros((S, S), bool)
    region[10:30, 20:25] = True  # a strand
    region[40:60, 0:12] = True  # a blob on the tile edge (a free border there)
    got = np.where(region, 99.0, ramp).astype(np.float32)
    inpaint_region([got], region)
    np.testing.assert_allclose(got[10:30, 20:25], ramp[10:30, 20:25], atol=1e-4)
    np.testing.assert_array_equal(got[~region], ramp[~region])  # bit for bit outside
    # a bump's fill lies between the boundary's extremes (maximum principle)
    bump = np.cos(xx / 5.0).astype(np.float32)
    got = bump.copy()
    inpaint_region([got], region, base=[np.zeros_like(bump)])
    ring = cv_dilate(region, 1) & ~region
    assert got[region].min() >= bump[ring].min() - 1e-6
    assert got[region].max() <= bump[ring].max() + 1e-6
    full = np.ones((8, 8), bool)
    untouched = np.arange(64, dtype=np.float32).reshape(8, 8)
    inpaint_region([untouched], full)  # nothing around to fill from: left as it is
    assert untouched[7, 7] == 63


def cv_dilate(mask, r):
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0


# ------------------------------------------------------------------ files
def _write_inputs(tmp, data, tiles, expr):
    """Raw textures as perfectly baked inputs, in the pipeline layout."""
    paths = {}
    for t in tiles:
        d = data[t]
        for scan in ("neutral", expr):
            base = tmp / "textures" / scan
            write_image(base / f"albedo.{t}.exr", d[scan]["raw_a"])
            write_image(base / f"displacement.{t}.exr", d[scan]["raw_d"])
            write_image(base / f"coverage.{t}.png", np.ones((SIZE, SIZE), np.float32))
    paths["tex"] = str(tmp / "textures" / "{scan}" / "{kind}.{{tile}}.exr")
    return paths


def _run_all(model_path, clean_root, tmp, tiles, expr):
    coarse = run_coarse_mask(model_path, str(tmp / "masks" / "coarse.{tile}.png"), SIZE, 8,
                             **QUIET)  # fmt: skip
    tex = tmp / "textures"
    fine = {t: str(tmp / "masks" / "id" / f"fine.{t}.png") for t in tiles}
    stats = run_fine_mask(
        FineMaskFiles(
            [clean_root / "truth" / "neutral" / f"albedo.{t}.exr" for t in tiles],
            [clean_root / "truth" / "neutral" / f"displacement.{t}.exr" for t in tiles],
            {t: tex / "neutral" / f"albedo.{t}.exr" for t in tiles},
            str(tex / "neutral" / "displacement.{tile}.exr"),
            coarse, fine, preview_png=tmp / "masks" / "id" / "fine_preview.png",
        ),
        {"close_kernel": 3}, **QUIET,
    )  # fmt: skip
    out = tmp / "textures_clean" / "id" / expr
    run_clean_textures(
        CleanFiles(
            [tex / expr / f"albedo.{t}.exr" for t in tiles],
            [tex / expr / f"displacement.{t}.exr" for t in tiles],
            [tex / expr / f"coverage.{t}.png" for t in tiles],
            [clean_root / "truth" / "neutral" / f"albedo.{t}.exr" for t in tiles],
            [clean_root / "truth" / "neutral" / f"displacement.{t}.exr" for t in tiles],
            coarse, list(fine.values()),
            str(out / "albedo.{tile}.exr"), [out / f"displacement.{t}.exr" for t in tiles],
            preview_png=out / "preview.png",
        ),
        preview_size=64, **QUIET,
    )  # fmt: skip
    return coarse, fine, stats, out


def test_run_pipeline_demo(demo_data, tmp_path):
    model, coarse_arr, ids = demo_data
    root, data = ids[1]
    model_path = tmp_path / "face_model.npz"
    model.save(model_path)
    _write_inputs(tmp_path, data, [1001], "surprise")
    coarse, fine, stats, out = _run_all(model_path, root, tmp_path, [1001], "surprise")
    c = read_image(coarse[1001])[..., 0]
    np.testing.assert_allclose(c, coarse_arr[1001], atol=0.5 / 255 + 1e-6)
    f = read_image(fine[1001])[..., 0]
    assert set(np.unique(f)) <= {0.0, 1.0} and stats["tiles"][1001]["texels"] == int(f.sum())
    a = read_image(out / "albedo.1001.exr", channels=3, size=SIZE)
    disp = read_image(out / "displacement.1001.exr", channels=1, size=SIZE)
    assert np.isfinite(a).all() and np.isfinite(disp).all()
    far = c == 0
    np.testing.assert_allclose(a[far], data[1001]["clean_a"][far], atol=2e-3)  # half floats
    prev = read_image(out / "preview.png")
    assert prev.shape == (64, 3 * 64, 3)
    assert (tmp_path / "masks" / "id" / "fine_preview.png").exists()
    assert not list(tmp_path.rglob("*.partial*"))


@pytest.mark.ict
def test_run_pipeline_ict(ict_data, tmp_path):
    model, _, root, data = ict_data
    model_path = tmp_path / "face_model.npz"
    model.save(model_path)
    _write_inputs(tmp_path, data, [1001, 1002], "surprise")
    coarse, fine, _, out = _run_all(model_path, root, tmp_path, [1001, 1002], "surprise")
    assert sorted(coarse) == [1001, 1002]
    for t in (1001, 1002):
        assert (out / f"albedo.{t}.exr").exists() and (out / f"displacement.{t}.exr").exists()
    assert read_image(out / "preview.png").shape == (2 * 64, 3 * 64, 3)


def test_user_coarse_mask(demo_data, tmp_path):
    model = demo_data[0]
    model.save(tmp_path / "m.npz")
    user = np.zeros((SIZE, SIZE, 3), np.float32)
    user[50:100, 60:120] = 1.0
    write_image(tmp_path / "user.1001.png", user)
    out = run_coarse_mask(tmp_path / "m.npz", [tmp_path / "coarse.1001.png"], SIZE,
                          user_mask=str(tmp_path / "user.{tile}.png"), **QUIET)  # fmt: skip
    m = read_image(out[1001])[..., 0]
    assert m[50:100, 60:120].min() == 1.0 and m.sum() == 50 * 60
    write_image(tmp_path / "small.1001.png", user[:128, :128])
    with pytest.raises(InputError, match=r"small\.1001\.png.*expected size 256x256"):
        run_coarse_mask(tmp_path / "m.npz", {1001: tmp_path / "c.png"}, SIZE,
                        user_mask={1001: tmp_path / "small.1001.png"}, **QUIET)  # fmt: skip


def test_bad_inputs_name_the_file(demo_data, tmp_path):
    model, coarse_arr, ids = demo_data
    root, data = ids[0]
    d = data[1001]
    write_image(tmp_path / "coarse.1001.png", coarse_arr[1001])
    clean_a = root / "truth" / "neutral" / "albedo.1001.exr"
    clean_d = root / "truth" / "neutral" / "displacement.1001.exr"
    raw_a = root / "truth" / "neutral" / "raw_albedo.1001.exr"
    raw_d = root / "truth" / "neutral" / "raw_displacement.1001.exr"
    write_image(tmp_path / "small.1001.png", coarse_arr[1001][:128, :128])
    write_image(tmp_path / "grey.1001.exr", d["clean_a"][..., 0])
    write_image(tmp_path / "small_d.1001.exr", d["clean_d"][:128, :128])
    (tmp_path / "junk.1001.exr").write_bytes(b"not an image at all")

    def fine(**kw):
        args = dict(clean_albedo=[clean_a], clean_displacement=[clean_d], raw_albedo=[raw_a],
                    raw_displacement=[raw_d], coarse=[tmp_path / "coarse.1001.png"],
                    outputs=[tmp_path / "fine.1001.png"])  # fmt: skip
        args.update(kw)
        params = args.pop("params", None)
        run_fine_mask(FineMaskFiles(**args), params, **QUIET)

    with pytest.raises(InputError, match=r"small\.1001\.png: expected size 256x256"):
        fine(coarse=[tmp_path / "small.1001.png"])
    with pytest.raises(InputError, match=r"grey\.1001\.exr: expected 3 channels, found 1"):
        fine(raw_albedo=[tmp_path / "grey.1001.exr"])
    with pytest.raises(InputError, match=r"small_d\.1001\.exr: expected size"):
        fine(raw_displacement=[tmp_path / "small_d.1001.exr"])
    with pytest.raises(InputError, match=r"junk\.1001\.exr: cannot open"):
        fine(clean_displacement=[tmp_path / "junk.1001.exr"])
    with pytest.raises(InputError, match=r"missing\.1001\.exr: file does not exist"):
        fine(raw_albedo=[tmp_path / "missing.1001.exr"])
    with pytest.raises(InputError, match="tiles"):
        fine(coarse=[tmp_path / "coarse.1002.png"])
    with pytest.raises(InputError, match="unknown clean parameter"):
        fine(params={"close": 3})
    assert not (tmp_path / "fine.1001.png").exists()
    fine()
    assert (tmp_path / "fine.1001.png").exists()
    # the cleaning step checks its inputs the same way
    with pytest.raises(InputError, match=r"grey\.1001\.exr: expected 3 channels"):
        run_clean_textures(CleanFiles(
            [tmp_path / "grey.1001.exr"], [raw_d], None, [clean_a], [clean_d],
            [tmp_path / "coarse.1001.png"], [tmp_path / "fine.1001.png"],
            [tmp_path / "o_a.1001.exr"], [tmp_path / "o_d.1001.exr"],
        ), **QUIET)  # fmt: skip
    with pytest.raises(InputError, match=r"small\.1001\.png: expected size"):
        run_clean_textures(CleanFiles(
            [raw_a], [raw_d], [tmp_path / "small.1001.png"], [clean_a], [clean_d],
            [tmp_path / "coarse.1001.png"], [tmp_path / "fine.1001.png"],
            [tmp_path / "o_a.1001.exr"], [tmp_path / "o_d.1001.exr"],
        ), **QUIET)  # fmt: skip
    assert not (tmp_path / "o_a.1001.exr").exists()


# ---------------------------------------------------------------- clean neutral (repair)
def test_repair_tile_fills_only_the_marked_texels():
    from stages.clean import repair_tile

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:64].astype(np.float32)
    albedo = np.stack([0.3 + 0.002 * xx, 0.25 + 0.001 * yy, np.full_like(xx, 0.2)], -1)
    disp = 0.001 * np.sin(xx / 9.0)
    region = np.zeros((64, 64), bool)
    region[20:24, 30:33] = True  # an artefact: a bright blob, raised
    raw_a, raw_d = albedo.copy(), disp.copy()
    raw_a[region] = 0.95
    raw_d[region] += 0.02
    raw_a[5, 5] = rng.random(3)  # not marked: must stay
    out_a, out_d = repair_tile(raw_a, raw_d, region)
    np.testing.assert_array_equal(out_a[~region], raw_a[~region])
    np.testing.assert_array_equal(out_d[~region], raw_d[~region])
    assert np.abs(out_a[region] - albedo[region]).max() < 0.02  # the smooth skin around it
    assert np.abs(out_d[region] - disp[region]).max() < 0.002
    with pytest.raises(ValueError, match="repair_tile"):
        repair_tile(raw_a, raw_d, region[:32])


def test_run_repair_neutral_edit_layer_and_override(tmp_path):
    import json

    from stages.clean import NeutralRepairFiles, run_repair_neutral

    rng = np.random.default_rng(1)
    d = tmp_path / "baked"
    a = rng.random((32, 32, 3), dtype=np.float32)
    write_image(d / "albedo.1001.exr", a)
    write_image(d / "displacement.1001.exr", np.zeros((32, 32, 1), np.float32), dtype="float")
    edit = np.zeros((32, 32), np.float32)
    edit[10:12, 10:12] = 1.0
    write_image(d / "edit.1001.png", edit)
    write_image(d / "coverage.1001.png", np.ones((32, 32), np.float32))
    out = tmp_path / "clean"
    args = ([d / "albedo.1001.exr"], [d / "displacement.1001.exr"], [d / "edit.1001.png"],
            [d / "coverage.1001.png"], [out / "albedo.1001.exr"], [out / "displacement.1001.exr"],
            out / "repair.json")  # fmt: skip
    report = run_repair_neutral(NeutralRepairFiles(*args, preview_png=out / "preview.png"), **QUIET)
    assert report["source"] == "edit layer" and report["tiles"]["1001"]["repaired_texels"] == 4
    clean = read_image(out / "albedo.1001.exr")
    same = edit < 0.5
    np.testing.assert_allclose(clean[same], a[same], atol=1e-3)  # half EXR
    assert json.loads((out / "repair.json").read_text())["source"] == "edit layer"
    # an artist's clean neutral supplied with the library wins
    o = tmp_path / "override"
    write_image(o / "clean_albedo.1001.exr", np.full((32, 32, 3), 0.5, np.float32))
    write_image(o / "clean_displacement.1001.exr", np.zeros((32, 32, 1), np.float32))
    report = run_repair_neutral(NeutralRepairFiles(
        *args, override_albedo=[o / "clean_albedo.1001.exr"],
        override_displacement=[o / "clean_displacement.1001.exr"],
    ), **QUIET)  # fmt: skip
    assert report["source"] == "override"
    np.testing.assert_allclose(read_image(out / "albedo.1001.exr"), 0.5, atol=1e-3)
    # an override of another size names the file
    write_image(o / "clean_albedo.1001.exr", np.full((16, 16, 3), 0.5, np.float32))
    with pytest.raises(InputError, match=r"clean_albedo\.1001\.exr.*16x16"):
        run_repair_neutral(NeutralRepairFiles(
            *args, override_albedo=[o / "clean_albedo.1001.exr"],
            override_displacement=[o / "clean_displacement.1001.exr"],
        ), **QUIET)  # fmt: skip


# ---------------------------------------------------------------- automatic artefact mask
def test_auto_mask_finds_the_simulated_artefacts(demo_data):
    """Without an artist's layer the local-median outlier test finds hair, stubble, speckle and
    highlights on the raw neutral, and flags almost nothing on the true (clean) one."""
    from stages.clean.auto import AutoMaskParams, auto_artefact_region, keep_mask

    model, coarse, ids = demo_data
    p = AutoMaskParams()
    for index, (_, data) in ids.items():
        for t, d in data.items():
            n = d["neutral"]
            covered = np.ones(n["artefacts"].shape, bool)
            keep = keep_mask(model, SIZE, p)[t]
            found = auto_artefact_region(n["raw_a"], n["raw_d"], covered, p, keep)
            region = coarse[t] > 0
            iou_face = _iou(found, n["artefacts"], region)
            iou_tile = _iou(found, n["artefacts"], covered)
            assert iou_tile >= 0.8 and iou_face >= 0.6, (index, t, iou_tile, iou_face)
            assert not (found & keep).any()
            clean = auto_artefact_region(d["clean_a"], d["clean_d"], covered, p, keep)
            assert clean.mean() < 0.002, (index, t, clean.mean())


def test_run_repair_neutral_automatic_when_nothing_is_marked(demo_data, tmp_path):
    import json

    from stages.clean import NeutralRepairFiles, run_repair_neutral

    model, _, ids = demo_data
    root, data = ids[1]
    t = model.skin_tiles[0]
    tr = root / "truth" / "neutral"
    out = tmp_path / "clean"
    blank = tmp_path / "edit.png"
    write_image(blank, np.zeros((SIZE, SIZE), np.float32))
    cov = tmp_path / "coverage.png"
    write_image(cov, np.ones((SIZE, SIZE), np.float32))
    args = ([tr / f"raw_albedo.{t}.exr"], [tr / f"raw_displacement.{t}.exr"], [blank], [cov],
            [out / f"albedo.{t}.exr"], [out / f"displacement.{t}.exr"], out / "repair.json")  # fmt: skip
    report = run_repair_neutral(NeutralRepairFiles(*args), auto_mask={}, model=model, **QUIET)
    assert report["source"] == "automatic"
    art = data[t]["neutral"]["artefacts"]
    repaired = read_image(out / f"albedo.{t}.exr")
    raw, true = data[t]["neutral"]["raw_a"], data[t]["clean_a"]
    # the repair brings the artefact texels most of the way to the true skin
    err_raw = np.abs(raw - true)[art].mean()
    err_rep = np.abs(repaired - true)[art].mean()
    assert err_rep < 0.35 * err_raw, (err_raw, err_rep)
    assert json.loads((out / "repair.json").read_text())["source"] == "automatic"
    # switched off: used unrepaired
    report = run_repair_neutral(NeutralRepairFiles(*args), auto_mask=None, **QUIET)
    assert report["source"] == "none" and report["tiles"][str(t)]["repaired_texels"] == 0
