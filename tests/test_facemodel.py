"""Face model container and the ICT-FaceKit loader."""

from __future__ import annotations

import numpy as np
import pytest

from stages.errors import InputError
from stages.facemodel import eye_aperture, load, subset_expressions
from stages.facemodel.regions import distance_to_polyline, points_in_polygon
from stages.tension import tension


def test_points_in_polygon_and_polyline_distance():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [-0.1, 0.2], [0.9, 0.99]])
    np.testing.assert_array_equal(points_in_polygon(pts, square), [True, False, False, True])
    line = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]])
    d = distance_to_polyline(np.array([[0.5, 0.3, 0], [2, 0.5, 0], [1, 2, 0.0]]), line)
    np.testing.assert_allclose(d, [0.3, 1.0, 1.0])


@pytest.mark.ict
def test_ict_loads_with_53_expressions_and_68_landmarks(ict_model):
    m = ict_model
    assert m.n_vertices == 26719
    assert len(m.expression_names) == 53
    assert m.landmarks.shape == (68,)
    assert "eyeBlink_L" in m.expression_names and "jawOpen" in m.expression_names
    assert len(m.identity_names) >= 10
    assert m.skin_tiles == [1001, 1002]
    assert m.faces.sizes.sum() == len(m.uv_faces.indices)


@pytest.mark.ict
def test_ict_conventions_and_eyelids(ict_model):
    m = ict_model
    lm = m.template[m.landmarks]
    assert (lm[36:42, 0] < 0).all() and (lm[42:48, 0] > 0).all()  # _L is +x
    for side, inner in (("L", 42), ("R", 39)):
        up, lo = m.eyelids[f"upper_{side}"], m.eyelids[f"lower_{side}"]
        assert len(up) >= 5 and len(lo) >= 5
        # chains start at the inner corner and the upper lid lies above the lower one
        assert np.linalg.norm(m.template[up[0]] - lm[inner]) < 0.5
        assert m.template[up, 1].mean() > m.template[lo, 1].mean()


@pytest.mark.ict
def test_ict_blink_closes_only_its_eye(ict_model):
    m = ict_model
    open_l = eye_aperture(m.template, m, "L")
    open_r = eye_aperture(m.template, m, "R")
    closed = m.vertices(expression={"eyeBlink_L": 1.0})
    # ICT's own eyeBlink_L leaves the lid margins about 1 mm apart (12% of the open aperture)
    assert eye_aperture(closed, m, "L") < 0.15 * open_l
    assert eye_aperture(closed, m, "R") > 0.95 * open_r


@pytest.mark.ict
def test_ict_regions_are_plausible(ict_model):
    m = ict_model
    r = m.regions
    for name in ("hockey", "neck", "eyes", "lips", "brows"):
        assert 50 < r[name].sum() < r["skin"].sum(), name
    assert not (r["hockey"] & ~r["face"]).any()
    lm = m.template[m.landmarks]
    assert r["hockey"][m.landmarks[30]] and r["lips"][m.landmarks[51]]
    assert m.template[r["neck"], 1].max() < lm[8, 1]


@pytest.mark.ict
def test_ict_brows_up_compress_the_forehead(ict_model):
    m = ict_model
    t = tension(
        m.template, m.vertices(expression={"browInnerUp_L": 1, "browInnerUp_R": 1}), m.edges
    )
    lm = m.template[m.landmarks]
    forehead = m.regions["hockey"] & (m.template[:, 1] > lm[19, 1] + 0.5)
    assert t[forehead].mean() > 0


def test_round_trip_and_bad_files(demo_model, tmp_path):
    path = tmp_path / "model.npz"
    demo_model.save(path)
    back = load(path)
    np.testing.assert_array_equal(back.template, demo_model.template)
    np.testing.assert_array_equal(back.expression_basis, demo_model.expression_basis)
    assert back.expression_names == demo_model.expression_names
    assert back.faces == demo_model.faces
    for k in demo_model.regions:
        np.testing.assert_array_equal(back.regions[k], demo_model.regions[k])
    with pytest.raises(InputError, match="does not exist"):
        load(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        load(tmp_path / "bad.npz")


def test_vertices_accepts_dicts_arrays_and_batches(demo_model):
    m = demo_model
    i = m.expression_index("jawOpen")
    w = np.zeros(len(m.expression_names))
    w[i] = 0.5
    np.testing.assert_allclose(m.vertices(expression={"jawOpen": 0.5}), m.vertices(expression=w))
    batch = m.vertices(expression=np.stack([w, 2 * w]))
    assert batch.shape == (2, m.n_vertices, 3)
    np.testing.assert_allclose(batch[1] - m.template, 2 * (batch[0] - m.template), atol=1e-5)
    with pytest.raises(InputError, match="unknown expression shape 'smile'"):
        m.vertices(expression={"smile": 1})
    with pytest.raises(ValueError, match="length"):
        m.vertices(expression=np.zeros(3))


def test_subset_expressions(demo_model, tmp_path):
    m = load_copy(demo_model, tmp_path)
    sub = subset_expressions(m, ["jawOpen", "eyeBlink_L"])
    assert sub.expression_names == ["jawOpen", "eyeBlink_L"]
    assert sub.expression_basis.shape[0] == 2
    with pytest.raises(InputError, match="unknown expression"):
        subset_expressions(load_copy(demo_model, tmp_path), ["nope"])


def load_copy(model, tmp_path):
    path = tmp_path / "copy.npz"
    model.save(path)
    return load(path)


def test_skin_tiles_known_at_dry_run_match_the_models(demo_model, ict_model):
    from stages.config import SKIN_TILES

    assert demo_model.skin_tiles == SKIN_TILES["demo"]
    assert ict_model.skin_tiles == SKIN_TILES["ict"]
