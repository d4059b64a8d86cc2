"""Render-space fidelity: the change metrics, the landmark regions and the novel expressions.

Known answers first: a rendered change that is the true one scaled has that gain and a
correlation near 1, a render without the change scores 0 (not a pass), an inverted one -1; the
regions lie where the landmarks put them; the novel expressions are mixes no posed expression
holds, seeded per identity.
"""

from __future__ import annotations

import numpy as np
import pytest

from stages.evaluate.fidelity import REGIONS, change_metrics, face_mask, face_regions
from stages.facemodel.expressions import (
    DEFAULT_POSED_EXPRESSIONS,
    NOVEL_EXPRESSIONS,
    novel_expressions,
)
from stages.render.config import SEGMENTATION_IDS


def _fields(seed=0, shape=(64, 80, 3)):
    g = np.random.default_rng(seed)
    base = g.normal(size=shape)
    change = g.normal(size=shape) * 0.05
    return g, base, change


def test_a_scaled_change_has_its_gain_and_a_high_correlation():
    g, base, change = _fields()
    mask = np.ones(base.shape[:2], bool)
    full = base + 0.8 * change + g.normal(size=base.shape) * 0.005
    m = change_metrics(base, full, base + change, mask)
    assert m["gain"] == pytest.approx(0.8, abs=0.02)
    assert m["correlation"] > 0.98
    assert m["pixels"] == mask.size
    assert m["rms_full"] == pytest.approx(0.8 * m["rms_truth"], rel=0.05)


def test_a_render_without_the_change_fails_and_an_inverted_one_is_minus_one():
    _, base, change = _fields(1)
    mask = np.ones(base.shape[:2], bool)
    missing = change_metrics(base, base, base + change, mask)
    assert missing["correlation"] == 0.0 and missing["gain"] == 0.0
    inverted = change_metrics(base, base - change, base + change, mask)
    assert inverted["correlation"] == pytest.approx(-1.0)
    assert inverted["gain"] == pytest.approx(-1.0)
    # no true change: nothing to reproduce, no figure
    none = change_metrics(base, base + change, base, mask)
    assert np.isnan(none["correlation"]) and np.isnan(none["gain"])


def test_only_the_masked_pixels_count():
    _, base, change = _fields(2)
    mask = np.zeros(base.shape[:2], bool)
    mask[:, :40] = True
    full = base + change
    full[:, 40:] = base[:, 40:] - 5 * change[:, 40:]  # wrong outside the mask
    m = change_metrics(base, full, base + change, mask)
    assert m["correlation"] == pytest.approx(1.0) and m["gain"] == pytest.approx(1.0)
    assert m["pixels"] == int(mask.sum())
    with pytest.raises(ValueError, match="differ in shape"):
        change_metrics(base, full[:10], base, mask)


def test_face_pixels_are_skin_brows_and_lips():
    seg = np.array([[SEGMENTATION_IDS[n] for n in ("skin", "left_eye", "lips", "background")]])
    assert face_mask(seg).tolist() == [[True, False, True, False]]


def _frontal_landmarks(model, size=256):
    """The model's landmark vertices seen from the front, in pixels of a ``size`` image."""
    xy = model.template[model.landmarks][:, :2]
    lo, hi = xy.min(0), xy.max(0)
    s = 0.6 * size / float((hi - lo).max())
    x = (xy[:, 0] - lo[0]) * s + 0.2 * size
    y = (hi[1] - xy[:, 1]) * s + 0.3 * size  # image y runs down
    return np.stack([x, y], axis=1)


def test_regions_lie_where_the_landmarks_put_them(demo_model):
    p = _frontal_landmarks(demo_model)
    face = np.ones((256, 256), bool)
    face[:, :3] = False  # not face: never in a region
    regions = face_regions(p, face)
    assert list(regions) == list(REGIONS)
    yy, xx = np.mgrid[:256, :256]
    total = np.zeros((256, 256), int)
    for name, mask in regions.items():
        assert mask.any(), name
        assert not (mask & ~face).any(), name
        total += mask
    assert total.max() == 1  # each pixel in one region at most
    brow_y, eye_y, lip_y = p[17:27, 1].mean(), p[36:48, 1].mean(), p[48:60, 1].mean()
    assert yy[regions["forehead"]].mean() < brow_y
    glabella_x = xx[regions["glabella"]]
    assert p[21, 0] - 1 <= glabella_x.min() and glabella_x.max() <= p[22, 0] + 1
    assert abs(yy[regions["periorbital"]].mean() - eye_y) < 0.5 * (lip_y - eye_y)
    assert eye_y < yy[regions["cheeks"]].mean() < lip_y + 0.2 * (lip_y - eye_y)
    mouth = regions["mouth"]
    assert mouth[int(round(lip_y)), int(round(p[48:60, 0].mean()))]
    nose_x = p[27:31, 0].mean()
    cheeks_x = xx[regions["cheeks"]]
    assert (cheeks_x < nose_x).any() and (cheeks_x > nose_x).any()  # both sides
    with pytest.raises(ValueError, match="68, 2"):
        face_regions(p[:60], face)


def _shapes(weights):
    return frozenset(weights)


def test_novel_expressions_are_mixes_no_posed_expression_holds(demo_model):
    assert len(NOVEL_EXPRESSIONS) >= 8
    names = set(demo_model.expression_names)
    posed = [_shapes(w) for w in DEFAULT_POSED_EXPRESSIONS.values()]
    for name, weights in NOVEL_EXPRESSIONS.items():
        assert set(weights) <= names, (name, set(weights) - names)
        assert not any(_shapes(weights) <= p for p in posed), name  # a new mix
        assert name not in DEFAULT_POSED_EXPRESSIONS


def test_novel_expressions_are_seeded_per_identity():
    a, b, c = novel_expressions(3, 0), novel_expressions(3, 0), novel_expressions(3, 1)
    assert a == b and a != c
    assert list(a) == list(NOVEL_EXPRESSIONS)
    for name, weights in a.items():
        for shape, w in weights.items():
            full = NOVEL_EXPRESSIONS[name][shape]
            assert 0.75 * full - 1e-4 <= w <= full + 1e-4


# ------------------------------------------------------------------ renders against the truth
@pytest.fixture(scope="module")
def fidelity_identity(demo_model, tmp_path_factory):
    """A simulated demo identity with a frown scan (64 px maps)."""
    from stages.simulate import simulate_identity

    out = tmp_path_factory.mktemp("scans")
    frown = {"frown": DEFAULT_POSED_EXPRESSIONS["frown"]}
    simulate_identity(demo_model, "id000", out, seed=7, identity_index=0, expressions=frown,
                      texture_size=64, progress=lambda *_: None)  # fmt: skip
    return out / "id000"


def _maps(root, tiles, neutral: str, wrinkled: str) -> dict:
    """Render textures from truth maps: neutral kinds from ``neutral``, the others ``wrinkled``."""
    out = {}
    for kind in ("albedo", "displacement"):
        for prefix, scan in (
            ("neutral", neutral),
            ("compressed", wrinkled),
            ("expanded", wrinkled),
        ):
            out[f"{prefix}_{kind}"] = {
                t: str(root / "truth" / scan / f"{kind}.{t}.exr") for t in tiles
            }
    return out


def _render(model, root, textures, out, novel):
    from stages.render.config import resolve_config
    from stages.render.fidelity import FidelityPlan, render_fidelity_views

    cfg = resolve_config({"resolution": 96, "samples": 4, "denoise": False, "max_bounces": 2,
                          "tension": {"strength": 8.0}})  # fmt: skip
    plan = FidelityPlan("id000", root, novel=novel, seed=1)
    render_fidelity_views(model, textures, plan, out, config=cfg, progress=lambda *_: None)
    from stages.evaluate.fidelity import score_folder

    return {(r["expression"], r["region"]): r for r in score_folder(out, "id000")}


def test_rendered_wrinkles_are_measured_against_the_truth(demo_model, fidelity_identity, tmp_path):
    """The true frown maps as the wrinkle maps reproduce the true change in the pixels; maps
    without wrinkles score 0; the novel mix gets its own truth and its renders."""
    tiles = list(demo_model.skin_tiles)
    novel = {"squint_sneer": NOVEL_EXPRESSIONS["squint_sneer"]}
    good = _render(demo_model, fidelity_identity,
                   _maps(fidelity_identity, tiles, "neutral", "frown"), tmp_path / "good", novel)  # fmt: skip
    frown = good[("frown", "all")]
    assert frown["kind"] == "scanned" and frown["pixels"] > 500
    assert frown["truth_normal_change_deg"] > 0.5  # the true furrows turn the normals
    assert frown["normal_correlation"] > 0.5 and 0.2 < frown["normal_gain"] < 1.5, frown
    assert 0.05 < frown["compression_at_wrinkles"] <= 1.0 and frown["mm_per_pixel"] > 0
    assert frown["compression_at_wrinkles"] > frown["compression_mean"]  # wrinkles compress
    assert good[("squint_sneer", "all")]["kind"] == "novel"
    for view in ("base", "full", "truth"):
        for suffix in (".png", "_normal.exr", "_seg.png"):
            assert (tmp_path / "good" / "frown" / f"{view}{suffix}").is_file()
    assert (tmp_path / "good" / "frown" / "weights.npz").is_file()
    # no wrinkles in the maps: the render shows no change, and the metric says so
    flat = _render(demo_model, fidelity_identity,
                   _maps(fidelity_identity, tiles, "neutral", "neutral"), tmp_path / "flat", {})  # fmt: skip
    assert flat[("frown", "all")]["normal_gain"] == pytest.approx(0.0, abs=1e-6)
    assert flat[("frown", "all")]["normal_correlation"] == pytest.approx(0.0, abs=1e-6)
