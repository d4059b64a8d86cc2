"""Wrinkle maps: tension maps, softmax aggregation, held-out expressions against the truth.

The simulator's truth stands in for the upstream stages: truth vertices are the registered
meshes, truth textures the cleaned expression textures, ``neutral/clean_*`` the clean neutral.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import OpenImageIO as oiio
import pytest

from stages.errors import InputError
from stages.imageio import read_image, write_image
from stages.simulate import DEFAULT_POSED_EXPRESSIONS, load_truth, simulate_identity
from stages.tension import TensionParams
from stages.wrinkles import (
    MAP_NAMES,
    TENSION_LISTING,
    AggregateFiles,
    AggregateSettings,
    TensionMapSettings,
    aggregate,
    mapped_expressions,
    run_aggregate,
    run_tension_maps,
    softmax_weights,
    tension_map_paths,
    tension_maps,
    wrinkle_map_paths,
)

SIZE = 256
SCANS = ("surprise", "smile", "frown", "squint")  # the identity's posed expression scans
UNSEEN = ("disgust", "wink_L")  # simulated for truth only, never aggregated
PARAMS = TensionParams(strength=8.0)  # full weight near the simulator's full furrow depth
TEMPERATURE = 0.05
QUIET = {"progress": lambda *_: None}


@pytest.fixture(scope="module")
def ident(demo_model, tmp_path_factory):
    root = tmp_path_factory.mktemp("scans")
    exprs = {k: DEFAULT_POSED_EXPRESSIONS[k] for k in SCANS + UNSEEN}
    simulate_identity(
        demo_model, "id000", root, seed=7, identity_index=0, expressions=exprs,
        texture_size=SIZE, **QUIET,
    )  # fmt: skip
    d = root / "id000"
    truth = {s: load_truth(d, s) for s in ("neutral",) + SCANS + UNSEEN}
    tile = demo_model.skin_tiles[0]
    tex = {
        s: (read_image(truth[s]["paths"]["albedo"][tile]),
            read_image(truth[s]["paths"]["displacement"][tile]))
        for s in SCANS + UNSEEN
    }  # fmt: skip
    neutral = (
        read_image(d / "truth" / "neutral" / f"albedo.{tile}.exr"),
        read_image(d / "truth" / "neutral" / f"displacement.{tile}.exr"),
    )
    verts = {s: truth[s]["vertices"] for s in truth}
    maps = tension_maps(demo_model, verts["neutral"], {s: verts[s] for s in SCANS + UNSEEN},
                        PARAMS, SIZE)  # fmt: skip
    return {"dir": d, "tile": tile, "tex": tex, "neutral": neutral, "verts": verts, "maps": maps}


# ------------------------------------------------------------------ metrics
def psnr(a, b, mask, peak):
    return float(10 * np.log10(peak**2 / np.mean(np.square(a - b)[mask])))


def ssim(a, b, mask, peak):
    """Mean SSIM (Gaussian window, sigma 1.5) over ``mask``, averaged over channels."""
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2

    def g(z):
        return cv2.GaussianBlur(z, (11, 11), 1.5)

    x, y = a.astype(np.float64), b.astype(np.float64)  # (H, W, C): GaussianBlur per channel
    if x.shape[2] == 1:
        x, y = x[..., 0], y[..., 0]
    mx, my = g(x), g(y)
    sxx, syy, sxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s[mask].mean())


def _stack(ident, names, m):
    return np.stack([ident["maps"][n][ident["tile"]][..., m] for n in names])


# ------------------------------------------------------------------ held-out expressions
def test_held_out_expressions_beat_neutral(ident):
    """Blend with the held-out mesh's tension approximates its true texture better than neutral.

    Leave-one-out over the scans (aggregate 3, hold out the 4th) plus two expressions that are
    not among the scans (aggregate all 4). ``surprise`` is reported, not asserted: no other scan
    compresses the forehead, so its blend there is the neutral (a tie by construction).
    """
    cases = [(h, [s for s in SCANS if s != h]) for h in SCANS] + [(u, list(SCANS)) for u in UNSEEN]
    na, nd = ident["neutral"]
    rows, failures = [], []
    for held, train in cases:  # a handful of aggregations at 256 px
        comp, expa = _stack(ident, train, 0), _stack(ident, train, 1)
        ca, ea = aggregate(comp, expa, np.stack([ident["tex"][t][0] for t in train]), na,
                           TEMPERATURE)  # fmt: skip
        cd, ed = aggregate(comp, expa, np.stack([ident["tex"][t][1] for t in train]), nd,
                           TEMPERATURE)  # fmt: skip
        hm = ident["maps"][held][ident["tile"]]
        c, x = hm[..., :1], hm[..., 1:]
        mask = c[..., 0] > 0.4  # significant compression (0.05 raw tension at strength 8)
        ta, td = ident["tex"][held]
        blend_a = na + c * (ca - na) + x * (ea - na)
        blend_d = nd + c * (cd - nd) + x * (ed - nd)
        peak_d = float(td[mask].max() - td[mask].min())
        r = {
            "held": held,
            "texels": int(mask.sum()),
            "alb_psnr_n": psnr(na, ta, mask, 1.0),
            "alb_psnr_b": psnr(blend_a, ta, mask, 1.0),
            "alb_ssim_n": ssim(na, ta, mask, 1.0),
            "alb_ssim_b": ssim(blend_a, ta, mask, 1.0),
            "disp_psnr_n": psnr(nd, td, mask, peak_d),
            "disp_psnr_b": psnr(blend_d, td, mask, peak_d),
            "disp_ssim_n": ssim(nd, td, mask, peak_d),
            "disp_ssim_b": ssim(blend_d, td, mask, peak_d),
        }
        rows.append(r)
        if held != "surprise":
            for key in ("alb_psnr", "alb_ssim", "disp_psnr", "disp_ssim"):
                if not r[f"{key}_b"] > r[f"{key}_n"]:
                    failures.append(f"{held} {key}: blend {r[f'{key}_b']:.4f} <= neutral "
                                    f"{r[f'{key}_n']:.4f}")  # fmt: skip
    print("\nheld-out   texels | albedo PSNR neutral/blend  SSIM neutral/blend | "
          "displacement PSNR neutral/blend  SSIM neutral/blend")  # fmt: skip
    for r in rows:
        print(
            f"{r['held']:9s} {r['texels']:7d} | {r['alb_psnr_n']:6.2f} {r['alb_psnr_b']:6.2f}  "
            f"{r['alb_ssim_n']:.4f} {r['alb_ssim_b']:.4f} | {r['disp_psnr_n']:6.2f} "
            f"{r['disp_psnr_b']:6.2f}  {r['disp_ssim_n']:.4f} {r['disp_ssim_b']:.4f}"
        )
    assert not failures, failures
    assert all(r["texels"] > 100 for r in rows)


# ------------------------------------------------------------------ known answers
def test_single_expression_sharp_limit_is_hard_max(ident):
    """Small temperature: the expression's texture where it compresses, neutral where not."""
    na, nd = ident["neutral"]
    hm = ident["maps"]["frown"][ident["tile"]]
    for tex, neutral in ((ident["tex"]["frown"][0], na), (ident["tex"]["frown"][1], nd)):
        comp, expa = aggregate(hm[None, ..., 0], hm[None, ..., 1], tex[None], neutral, 1e-4)
        c, x = hm[..., 0], hm[..., 1]
        assert (c > 0.01).sum() > 500 and (c == 0).sum() > 500
        np.testing.assert_allclose(comp[c > 0.01], tex[c > 0.01], atol=1e-6)
        np.testing.assert_array_equal(comp[c == 0], neutral[c == 0])
        np.testing.assert_allclose(expa[x > 0.01], tex[x > 0.01], atol=1e-6)
        np.testing.assert_array_equal(expa[x == 0], neutral[x == 0])


def test_large_temperature_is_linear_tension_weighting():
    rng = np.random.default_rng(1)
    c = rng.random((3, 5, 7)).astype(np.float32)
    w0, w = softmax_weights(c, 1e6)
    np.testing.assert_allclose(w, c / (1 + c.sum(0)), rtol=1e-4)
    np.testing.assert_allclose(w0, 1 / (1 + c.sum(0)), rtol=1e-4)


def test_weights_sum_to_one_and_zero_tension_is_neutral():
    rng = np.random.default_rng(2)
    c = rng.random((6, 32, 32)).astype(np.float32) * (rng.random((6, 32, 32)) < 0.5)
    for temperature in (1e-4, 0.05, 1.0, 1e3):
        w0, w = softmax_weights(c, temperature)
        assert np.all(w >= 0) and np.all(w0 >= 0)
        np.testing.assert_allclose(w0 + w.sum(0), 1.0, atol=1e-6)
        assert np.all(w[c == 0] == 0)
    # zero tension everywhere: exactly the neutral
    tex = rng.random((6, 32, 32, 3)).astype(np.float32)
    neutral = rng.random((32, 32, 3)).astype(np.float32)
    zero = np.zeros((6, 32, 32), np.float32)
    comp, expa = aggregate(zero, zero, tex, neutral, 0.05)
    np.testing.assert_array_equal(comp, neutral)
    np.testing.assert_array_equal(expa, neutral)
    with pytest.raises(ValueError, match="temperature"):
        softmax_weights(c, 0.0)


def test_blocked_equals_unblocked_1024():
    """10 expressions at 1024 px: row blocks (and threads) give the unblocked result."""
    rng = np.random.default_rng(3)
    X, S = 10, 1024
    comp = rng.random((X, S, S), dtype=np.float32) * (rng.random((X, S, S)) < 0.3)
    expa = rng.random((X, S, S), dtype=np.float32) * (rng.random((X, S, S)) < 0.3)
    tex = rng.random((X, S, S, 3), dtype=np.float32)
    neutral = rng.random((S, S, 3), dtype=np.float32)
    ref = aggregate(comp, expa, tex, neutral, 0.05, block_rows=S)
    for rows, threads in ((16, 1), (100, 2)):
        out = aggregate(comp, expa, tex, neutral, 0.05, block_rows=rows, threads=threads)
        np.testing.assert_array_equal(out[0], ref[0])
        np.testing.assert_array_equal(out[1], ref[1])


def test_tension_maps_shapes_and_ranges(ident, demo_model):
    m = ident["maps"]["smile"][ident["tile"]]
    assert m.shape == (SIZE, SIZE, 2) and m.dtype == np.float32
    assert m.min() >= 0 and m.max() <= 1 and m[..., 0].max() > 0.5 and m[..., 1].max() > 0.1
    # the neutral against itself has no tension
    v = ident["verts"]["neutral"]
    zero = tension_maps(demo_model, v, {"n": v}, PARAMS, 64)
    assert zero["n"][ident["tile"]].max() < 1e-6  # rounding of 1 - mean(|e| / |ebar|) only


# ------------------------------------------------------------------ files
@pytest.fixture(scope="module")
def files(ident, demo_model, tmp_path_factory):
    """Upstream-like files: registered meshes, cleaned textures, then both run_* stages."""
    out = tmp_path_factory.mktemp("results")
    tiles = demo_model.skin_tiles
    reg = out / "registered"
    reg.mkdir()
    for s in ("neutral",) + SCANS:
        np.savez(reg / f"{s}.npz", vertices=ident["verts"][s])
    tmaps = tension_map_paths(out / "tension_maps", SCANS, tiles)
    run_tension_maps(
        demo_model, reg / "neutral.npz", {s: reg / f"{s}.npz" for s in SCANS}, tmaps,
        TensionMapSettings(tension_params=PARAMS.as_dict(), reference_texture=ident["dir"] /
                           "truth" / "neutral" / f"albedo.{tiles[0]}.exr"), **QUIET,
    )  # fmt: skip
    truth = {s: load_truth(ident["dir"], s)["paths"] for s in SCANS}
    kw = {
        "tension_maps": tmaps,
        "expr_albedo": {s: truth[s]["albedo"] for s in SCANS},
        "expr_displacement": {s: truth[s]["displacement"] for s in SCANS},
        "neutral_albedo": {
            t: ident["dir"] / "truth" / "neutral" / f"albedo.{t}.exr" for t in tiles
        },
        "neutral_displacement": {
            t: ident["dir"] / "truth" / "neutral" / f"displacement.{t}.exr" for t in tiles
        },
        "temperature": TEMPERATURE,
        "tension_params": PARAMS.as_dict(),
        "identity": "id000",
        "block_rows": 48,
        "threads": 2,
    }
    wdir = out / "wrinkles" / "id000"
    outputs = wrinkle_map_paths(wdir, tiles)
    doc = _run_aggregate(kw, outputs, wdir / "manifest.json", wdir / "preview.png")
    return {"out": out, "tmaps": tmaps, "kw": kw, "outputs": outputs, "wdir": wdir, "doc": doc}


def _run_aggregate(kw, outputs, manifest, preview):
    """:func:`run_aggregate` on the files and settings of ``kw`` (the fixture's keywords)."""
    files = {k: kw[k] for k in _FILE_KEYS}
    settings = {k: v for k, v in kw.items() if k not in _FILE_KEYS}
    files = AggregateFiles(**files, outputs=outputs, manifest=manifest, preview=preview)
    return run_aggregate(files, AggregateSettings(**settings), **QUIET)


_FILE_KEYS = (
    "tension_maps", "expr_albedo", "expr_displacement", "neutral_albedo", "neutral_displacement"
)  # fmt: skip


def test_run_tension_maps_matches_in_memory(files, ident):
    t = ident["tile"]
    for s in SCANS:
        img = read_image(files["tmaps"][s][t], channels=2, size=SIZE)
        np.testing.assert_allclose(img, ident["maps"][s][t], atol=1e-3)  # half-float files


def test_run_aggregate_outputs_and_manifest(files, ident):
    t = ident["tile"]
    tm = np.stack([read_image(files["tmaps"][s][t]) for s in SCANS])
    tex = np.stack([ident["tex"][s][0] for s in SCANS])
    ref_c, ref_e = aggregate(tm[..., 0], tm[..., 1], tex, ident["neutral"][0], TEMPERATURE)
    got_c = read_image(files["outputs"]["compressed_albedo"][t], channels=3)
    got_e = read_image(files["outputs"]["expanded_albedo"][t], channels=3)
    np.testing.assert_allclose(got_c, ref_c, atol=2e-3)  # half-float output
    np.testing.assert_allclose(got_e, ref_e, atol=2e-3)
    for m in MAP_NAMES:
        assert os.path.isfile(files["outputs"][m][t])
    doc = json.loads((files["wdir"] / "manifest.json").read_text())
    assert doc["source"] == "scans" and doc["expressions"] == list(SCANS)
    assert doc["temperature"] == TEMPERATURE and doc["tension_params"]["strength"] == 8.0
    assert len(doc["inputs"]) == 2 + 3 * len(SCANS)
    assert all(len(v) == 64 for v in doc["inputs"].values())
    assert (files["wdir"] / "preview.png").stat().st_size > 1000
    left = [p for p in os.listdir(files["wdir"]) if "partial" in p]
    assert not left


def _write_nan_exr(path, shape):
    a = np.zeros(shape, np.float32)
    a[3, 5, 0] = np.nan
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(shape[1], shape[0], shape[2], oiio.HALF))
    out.write_image(a)
    out.close()


@pytest.mark.parametrize("problem", ["size", "missing", "nan", "channels"])
def test_bad_inputs_name_the_file(files, tmp_path, problem):
    kw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in files["kw"].items()}
    t = 1001
    bad = tmp_path / f"bad_{problem}.{t}.exr"
    if problem == "size":
        write_image(bad, np.zeros((SIZE // 2, SIZE // 2, 3), np.float32))
    elif problem == "nan":
        _write_nan_exr(bad, (SIZE, SIZE, 3))
    elif problem == "channels":
        write_image(bad, np.zeros((SIZE, SIZE, 1), np.float32))
    kw["expr_albedo"]["frown"] = {t: bad}
    outputs = wrinkle_map_paths(tmp_path / "w", [t])
    with pytest.raises(InputError) as err:
        _run_aggregate(
            kw, outputs, tmp_path / "w" / "manifest.json", tmp_path / "w" / "preview.png"
        )
    assert str(bad) in str(err.value)
    assert not (tmp_path / "w").exists() or not os.listdir(tmp_path / "w")


def test_bad_registered_mesh(demo_model, tmp_path, ident):
    np.savez(tmp_path / "neutral.npz", vertices=ident["verts"]["neutral"])
    np.savez(tmp_path / "bad.npz", vertices=ident["verts"]["neutral"][:-1])
    with pytest.raises(InputError, match="bad.npz"):
        run_tension_maps(demo_model, tmp_path / "neutral.npz", {"x": tmp_path / "bad.npz"},
                         tension_map_paths(tmp_path, ["x"], [1001]), TensionMapSettings(size=32),
                         **QUIET)  # fmt: skip


def test_gate_flagged_expression_gets_no_map(ident, demo_model, tmp_path):
    """Under registration.on_fail: warn a flagged expression scan is left out of the maps and
    of the aggregation (by the listing); the others give the maps of an identity without it."""
    tiles = demo_model.skin_tiles
    reg = tmp_path / "registered"
    reg.mkdir()
    np.savez(reg / "neutral.npz", vertices=ident["verts"]["neutral"])
    for s in SCANS:
        flagged = s == "smile"
        np.savez(reg / f"{s}.npz", vertices=ident["verts"][s], gate_passed=np.bool_(not flagged),
                 gate_failed=np.asarray(["scale_ratio"] if flagged else [], dtype=str))  # fmt: skip
    lines = []
    listing = tmp_path / "tension_maps" / TENSION_LISTING
    summary = run_tension_maps(
        demo_model, reg / "neutral.npz", {s: reg / f"{s}.npz" for s in SCANS},
        tension_map_paths(tmp_path / "tension_maps", SCANS, tiles),
        TensionMapSettings(size=SIZE, tension_params=PARAMS.as_dict()), listing=listing,
        progress=lines.append,
    )  # fmt: skip
    kept = [s for s in SCANS if s != "smile"]
    assert summary["expressions"] == kept and summary["excluded"] == {"smile": ["scale_ratio"]}
    assert json.loads(listing.read_text()) == {"expressions": kept,
                                               "excluded": {"smile": ["scale_ratio"]}}  # fmt: skip
    assert not any((tmp_path / "tension_maps").glob("smile.*"))
    assert any("smile left out" in ln and "scale_ratio" in ln for ln in lines)
    assert mapped_expressions(listing, SCANS) == kept
    assert mapped_expressions(tmp_path / "none.json", SCANS) == list(SCANS)
    # every expression flagged: all mapped, with a warning (the pools leave the identity out)
    for s in SCANS:
        np.savez(reg / f"{s}.npz", vertices=ident["verts"][s], gate_passed=np.bool_(False),
                 gate_failed=np.asarray(["pose"], dtype=str))  # fmt: skip
    lines.clear()
    summary = run_tension_maps(
        demo_model, reg / "neutral.npz", {s: reg / f"{s}.npz" for s in SCANS},
        tension_map_paths(tmp_path / "t2", SCANS, tiles), TensionMapSettings(size=SIZE),
        listing=tmp_path / "t2" / TENSION_LISTING, progress=lines.append,
    )  # fmt: skip
    assert summary["expressions"] == list(SCANS) and summary["excluded"] == {}
    assert any("every expression registration failed" in ln for ln in lines)


def test_uv_sampler_matches_atlas_rasterisation(demo_model):
    """Interpolation equals stages.facemodel.surface on covered texels; padding fills the seam rings."""
    from stages.facemodel.surface import rasterize_vertex_values
    from stages.wrinkles import UVSampler

    rng = np.random.default_rng(4)
    values = rng.random((demo_model.n_vertices, 2)).astype(np.float32)
    tile = demo_model.skin_tiles[0]
    ref, cov = rasterize_vertex_values(demo_model, values, 128, pad=4)[tile]
    sampler = UVSampler(demo_model, 128, tile, pad=4)
    got = sampler(values)
    np.testing.assert_array_equal(sampler.coverage, cov)
    np.testing.assert_allclose(got[cov], ref[cov], atol=1e-5)
    padded = ref.any(-1) & ~cov
    assert padded.any() and np.array_equal(got.any(-1) & ~cov, padded)
