"""Hand-computed checks of stages.evaluate.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from stages.evaluate import (
    auc,
    bbox_diagonal,
    eye_aperture,
    eye_opening_error,
    eyelid_error,
    failure_rate,
    inter_ocular,
    nme,
    point_to_polyline,
)


def _face(n=2, seed=0):
    """(n, 68, 2) landmarks in [0, 30] x [0, 40] with outer eye corners 20 apart."""
    rng = np.random.default_rng(seed)
    g = rng.uniform([0, 0], [30, 40], size=(n, 68, 2))
    g[:, 36] = (5.0, 10.0)
    g[:, 45] = (25.0, 10.0)  # inter-ocular = 20
    return g


# --- point_to_polyline ---------------------------------------------------------------------


def test_point_on_polyline_is_zero():
    line = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.5], [2.0, 2.0]])
    np.testing.assert_allclose(point_to_polyline(pts, line), 0.0, atol=1e-12)


def test_point_to_segment_middle_and_ends():
    line = np.array([[0.0, 0.0], [2.0, 0.0]])
    pts = np.array([[1.0, 3.0], [5.0, 4.0], [-3.0, -4.0], [0.5, -0.25]])
    # middle: perpendicular 3; past end (2,0): |(3,4)| = 5; before start: 5; middle: 0.25
    np.testing.assert_allclose(point_to_polyline(pts, line), [3.0, 5.0, 5.0, 0.25])


def test_point_to_polyline_takes_nearest_segment():
    line = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    pts = np.array([[3.0, 1.0], [1.0, 1.0], [2.0, -2.0]])
    # (3,1) -> vertical segment 1; (1,1) -> 1 from both; (2,-2) -> corner (2,0), 2
    np.testing.assert_allclose(point_to_polyline(pts, line), [1.0, 1.0, 2.0])


def test_point_to_polyline_batched_and_degenerate():
    lines = np.array([[[0.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])  # 2nd: a point
    pts = np.array([[[1.0, 3.0]], [[3.0, 4.0]]])
    out = point_to_polyline(pts, lines)
    assert out.shape == (2, 1)
    np.testing.assert_allclose(out, [[3.0], [5.0]])
    np.testing.assert_allclose(point_to_polyline([[3.0, 4.0]], [[0.0, 0.0]]), [5.0])


def test_point_to_polyline_rejects_bad_input():
    with pytest.raises(ValueError):
        point_to_polyline(np.zeros((3, 3)), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        point_to_polyline([[np.nan, 0.0]], np.zeros((2, 2)))


# --- NME -----------------------------------------------------------------------------------


def test_inter_ocular_and_bbox_diagonal():
    g = _face()
    np.testing.assert_allclose(inter_ocular(g), [20.0, 20.0])
    box = np.zeros((1, 68, 2))
    box[0, 0] = (1.0, 2.0)
    box[0, 1] = (4.0, 6.0)
    box[0, 2:] = (2.0, 3.0)
    np.testing.assert_allclose(bbox_diagonal(box), [5.0])  # 3-4-5 box


def test_nme_uniform_shift():
    g = _face()
    pred = g + np.array([3.0, 4.0])
    np.testing.assert_allclose(nme(pred, g), [5.0 / 20.0, 5.0 / 20.0])
    np.testing.assert_allclose(nme(g, g), [0.0, 0.0])


def test_nme_explicit_norm_for_other_k():
    g = np.zeros((2, 5, 2))
    pred = g.copy()
    pred[:, 0] = (6.0, 8.0)  # one point off by 10 of 5 -> mean 2
    np.testing.assert_allclose(nme(pred, g, norm=[2.0, 4.0]), [1.0, 0.5])
    with pytest.raises(ValueError):
        nme(pred, g)  # K != 68 needs norm


@pytest.mark.parametrize(
    "pred_shape, gt_shape",
    [((2, 68, 2), (2, 67, 2)), ((3, 68, 2), (2, 68, 2)), ((2, 68, 3), (2, 68, 3)), ((68, 2),) * 2],
)
def test_nme_bad_shapes(pred_shape, gt_shape):
    with pytest.raises(ValueError):
        nme(np.ones(pred_shape), np.ones(gt_shape))


def test_nme_non_finite_and_bad_norm():
    g = _face()
    bad = g.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError):
        nme(bad, g)
    with pytest.raises(ValueError):
        nme(g, bad)
    with pytest.raises(ValueError):
        nme(g, g, norm=[1.0, np.inf])
    with pytest.raises(ValueError):
        nme(g, g, norm=[1.0, 0.0])
    with pytest.raises(ValueError):
        nme(g, g, norm=[1.0])


# --- FR and AUC ----------------------------------------------------------------------------


def test_failure_rate():
    assert failure_rate([0.0, 0.05, 0.2]) == pytest.approx(1 / 3)
    assert failure_rate([0.1, 0.1000001]) == pytest.approx(0.5)  # threshold itself passes
    assert failure_rate([0.3, np.inf], threshold=0.5) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        failure_rate([0.1, np.nan])


def test_auc_trapezoid_by_hand():
    # CED F(t) = mean(e <= t) for e = [0, 0.05, 0.2]: F = 1/3 on [0, .05), 2/3 on [.05, .1].
    # steps=2, t = [0, .05, .1], F = [1/3, 2/3, 2/3]:
    #   area = .05 * (1/3 + 2/3) / 2 + .05 * (2/3 + 2/3) / 2 = .025 + .1/3 ; / .1 -> 7/12
    e = [0.0, 0.05, 0.2]
    assert auc(e, steps=2) == pytest.approx(7 / 12)
    # exact area is 0.5; the trapezoid over the jump at .05 adds h/6, h = .1/steps -> 1/(6 steps)
    assert auc(e, steps=1000) == pytest.approx(0.5 + 1 / 6000)
    assert auc([0.0, 0.0]) == pytest.approx(1.0)
    assert auc([0.2, 0.3]) == pytest.approx(0.0)
    with pytest.raises(ValueError):
        auc([0.1, np.nan])
    with pytest.raises(ValueError):
        auc([[0.1]])


# --- eyelids -------------------------------------------------------------------------------


def _lids():
    # gt: upper lid along y=0, lower lid along y=2 (x from 0 to 10), one image, diag 4
    x = np.linspace(0, 10, 5)
    upper = np.stack([x, np.zeros_like(x)], -1)
    lower = np.stack([x, np.full_like(x, 2.0)], -1)
    return np.stack([upper, lower])[None]  # (1, 2, 5, 2)


def test_eyelid_error_zero_and_offset():
    gt = _lids()
    np.testing.assert_allclose(eyelid_error(gt, gt, [4.0]), [0.0])
    pred = gt[:, :, :3].copy()  # 3 points per lid, on gt -> 0
    pred[..., 0] = [[[1.0, 4.0, 7.0]] * 2]
    np.testing.assert_allclose(eyelid_error(pred, gt, [4.0]), [0.0], atol=1e-12)
    pred[..., 1] += 0.5  # every predicted point 0.5 off its own lid
    np.testing.assert_allclose(eyelid_error(pred, gt, [4.0]), [0.5 / 4.0])


def test_eyelid_error_uses_same_lid():
    gt = _lids()
    pred = gt.copy()
    pred[:, 0, :, 1] = 2.0  # predicted upper lid lies on the gt LOWER lid -> 2 per point
    # mean over lids and points: (5 * 2 + 5 * 0) / 10 = 1; / diag 4
    np.testing.assert_allclose(eyelid_error(pred, gt, [4.0]), [0.25])


def test_eyelid_error_dict_with_different_counts():
    gt = _lids()
    gt_d = {"upper": gt[:, 0], "lower": gt[:, 1]}
    pred_d = {"lower": np.array([[[5.0, 3.0]]]), "upper": np.array([[[0.0, 1.0], [20.0, 0.0]]])}
    # lower: 1 point 1 off; upper: (0,1) 1 off, (20,0) 10 past the end -> (1 + 1 + 10) / 3
    np.testing.assert_allclose(eyelid_error(pred_d, gt_d, [2.0]), [4.0 / 2.0])


def test_eyelid_error_bad_input():
    gt = _lids()
    with pytest.raises(ValueError):
        eyelid_error(gt[:, :1], gt, [4.0])  # lid count mismatch
    with pytest.raises(ValueError):
        eyelid_error(gt, gt, [4.0, 4.0])  # N mismatch
    bad = gt.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError):
        eyelid_error(bad, gt, [4.0])
    with pytest.raises(ValueError):
        eyelid_error({"upper": gt[:, 0]}, {"lower": gt[:, 1]}, [4.0])


# --- eye opening ---------------------------------------------------------------------------


def test_eye_aperture():
    up = np.array([[0.0, 0.0], [1.0, 0.0]])
    lo = np.array([[0.0, 3.0], [1.0, 1.0]])
    assert eye_aperture(up, lo) == pytest.approx(2.0)  # (3 + 1) / 2
    with pytest.raises(ValueError):
        eye_aperture(up, lo[:1])


def test_closed_eye_predicted_open():
    x = np.linspace(0, 10, 4)
    closed = np.stack([x, np.zeros_like(x)], -1)[None]  # (1, 4, 2), gt aperture 0
    pu = closed + [0.0, -3.0]
    pl = closed + [0.0, 3.0]  # predicted aperture 6
    np.testing.assert_allclose(eye_opening_error(pu, pl, closed, closed, [12.0]), [0.5])
    np.testing.assert_allclose(eye_opening_error(closed, closed, closed, closed, [12.0]), [0.0])
    # gt opening 2 vs predicted 6 -> 4 / 8
    gl = closed + [0.0, 2.0]
    np.testing.assert_allclose(eye_opening_error(pu, pl, closed, gl, [8.0]), [0.5])


def test_eye_opening_two_eyes_one_closed():
    x = np.linspace(0, 10, 3)
    lid = np.stack([x, np.zeros_like(x)], -1)
    gt_u = np.stack([lid, lid])[None]  # (1, 2, 3, 2)
    gt_l = gt_u + [0.0, 0.0]
    gt_l[0, 1, :, 1] = 4.0  # wink: eye 0 closed, eye 1 open by 4
    pred_u, pred_l = gt_u, gt_u + [0.0, 4.0]  # both predicted open by 4
    # per eye |4 - 0|, |4 - 4| -> mean 2; / diag 2
    np.testing.assert_allclose(eye_opening_error(pred_u, pred_l, gt_u, gt_l, [2.0]), [1.0])
    with pytest.raises(ValueError):
        eye_opening_error(pred_u, pred_l, gt_u[:, :1], gt_l[:, :1], [2.0])
    with pytest.raises(ValueError):
        eye_opening_error(pred_u, pred_l, gt_u, gt_l, [np.nan])
