"""Tests of the procedural demo face model (:mod:`stages.facemodel.demo`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from stages.facemodel.demo import EXPRESSION_NAMES, build_demo_model
from stages.facemodel.model import EYELID_NAMES, REGION_NAMES, eye_aperture, load
from stages.mesh import boundary_loops
from stages.tension import tension

REQUIRED_SHAPES = [
    f"{name}_{side}"
    for name in (
        "eyeBlink",
        "eyeSquint",
        "eyeWide",
        "browInnerUp",
        "browOuterUp",
        "browDown",
        "noseSneer",
        "cheekSquint",
        "mouthSmile",
        "mouthFrown",
    )
    for side in ("L", "R")
] + ["mouthPucker", "jawOpen"]


@pytest.fixture(scope="module")
def model(demo_model):
    return demo_model


def t_of(model, expression, identity=None):
    """Tension (V,) of an expression against the neutral face of the same identity."""
    rest = model.vertices(identity=identity)
    return tension(rest, model.vertices(identity=identity, expression=expression), model.edges)


def mirror_map(model):
    """Vertex index of the mirror image of every vertex, from the template alone, (V,)."""
    T = model.template
    dist, idx = cKDTree(T).query(T * [-1.0, 1.0, 1.0])
    assert dist.max() < 1e-6, "the template is not left/right symmetric"
    return idx


def forehead(model):
    """Face vertices between the brows and the hairline, (V,) bool."""
    T, lm = model.template, model.landmarks
    top_of_brows = T[lm[17:27], 1].max()
    return model.regions["face"] & (T[:, 1] > top_of_brows + 0.3) & (np.abs(T[:, 0]) < 5.5)


# ----------------------------------------------------------------------------- mesh and layout
def test_size_topology_and_edges(model):
    V = model.n_vertices
    assert 5000 <= V <= 10000
    sizes = model.faces.sizes
    assert (sizes == 4).mean() > 0.9
    assert model.faces.indices.max() == V - 1  # every vertex is used
    e = model.edges
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(V, V))
    n_components, _ = connected_components(graph, directed=False)
    assert n_components == 1
    lengths = np.linalg.norm(model.template[e[:, 0]] - model.template[e[:, 1]], axis=1)
    assert lengths.min() > 0.01  # cm
    T = model.template
    width = T[:, 0].max() - T[:, 0].min()
    face_height = T[:, 1][model.regions["face"]].max() - T[model.landmarks[8], 1]
    assert 14.0 < width < 16.0
    assert 17.5 < face_height < 20.5


def test_uvs_single_tile_without_folds(model):
    assert model.uvs.min() >= 0.0 and model.uvs.max() <= 1.0
    assert set(model.face_tiles.tolist()) == {1001}
    assert model.skin_tiles == [1001]
    assert model.materials == ["M_Skin"] and model.skin_materials == ["M_Skin"]
    assert (model.face_materials == 0).all()
    # every UV quad keeps the orientation of the others: the layout neither folds nor overlaps
    uv = model.uvs[model.uv_faces.to_array()]
    x, y = uv[..., 0], uv[..., 1]
    area = 0.5 * (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1)
    assert (area > 0).all()


def test_outward_orientation(model):
    """Face normals point away from the head's vertical axis on the front of the face."""
    T = model.template
    q = model.faces.to_array()
    n = np.cross(T[q[:, 1]] - T[q[:, 0]], T[q[:, 3]] - T[q[:, 0]])
    c = T[q].mean(axis=1)
    front = model.regions["hockey"][q].all(axis=1)
    radial = c * [1.0, 0.0, 1.0]
    assert ((n * radial).sum(axis=1)[front] > 0).mean() > 0.97


def test_deterministic_and_resolution():
    a, b = build_demo_model(), build_demo_model()
    for name in ("template", "uvs", "identity_basis", "expression_basis", "landmarks"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.faces == b.faces and a.uv_faces == b.uv_faces
    for k in a.regions:
        np.testing.assert_array_equal(a.regions[k], b.regions[k])
    for k in EYELID_NAMES:
        np.testing.assert_array_equal(a.eyelids[k], b.eyelids[k])
    assert a.meta == {"units": "cm", "source": "procedural", "resolution": 1, "seed": 0}
    dense = build_demo_model(resolution=2)
    assert 3.5 < dense.n_vertices / a.n_vertices < 4.5
    assert dense.expression_names == a.expression_names
    with pytest.raises(ValueError, match="resolution"):
        build_demo_model(resolution=0)


def test_seed_moves_the_mean_face_reproducibly():
    a, b, c = build_demo_model(seed=3), build_demo_model(seed=3), build_demo_model(seed=0)
    np.testing.assert_array_equal(a.template, b.template)
    shift = np.linalg.norm(a.template - c.template, axis=1)
    assert 0.05 < shift.max() < 2.0
    assert a.meta["seed"] == 3


def test_save_load_round_trip(model, tmp_path):
    path = tmp_path / "demo.npz"
    model.save(path)
    back = load(path)
    assert back.name == "demo"
    np.testing.assert_array_equal(back.template, model.template)
    np.testing.assert_array_equal(back.uvs, model.uvs)
    np.testing.assert_array_equal(back.identity_basis, model.identity_basis)
    np.testing.assert_array_equal(back.expression_basis, model.expression_basis)
    np.testing.assert_array_equal(back.landmarks, model.landmarks)
    assert back.faces == model.faces and back.uv_faces == model.uv_faces
    assert back.expression_names == model.expression_names
    assert back.identity_names == model.identity_names
    for k in EYELID_NAMES:
        np.testing.assert_array_equal(back.eyelids[k], model.eyelids[k])
    for k in REGION_NAMES:
        np.testing.assert_array_equal(back.regions[k], model.regions[k])
    assert back.meta == model.meta


def test_names_and_bases(model):
    assert model.expression_names == list(EXPRESSION_NAMES)
    assert set(REQUIRED_SHAPES) <= set(model.expression_names)
    assert model.expression_basis.shape == (len(EXPRESSION_NAMES), model.n_vertices, 3)
    assert len(model.identity_names) >= 8
    assert model.identity_names[0] == "id00"


# ----------------------------------------------------------------------------- openings, eyelids
def test_openings_are_the_lids_and_lips(model):
    loops = [set(loop.tolist()) for loop in boundary_loops(model.faces)]
    lm = model.landmarks
    for side, eye in (("L", lm[42:48]), ("R", lm[36:42])):
        up, lo = model.eyelids[f"upper_{side}"], model.eyelids[f"lower_{side}"]
        assert up[0] == lo[0] and up[-1] == lo[-1]  # shared corners
        assert len(set(up[1:-1]) & set(lo[1:-1])) == 0
        assert set(up) | set(lo) in loops  # the opening is exactly the two lid chains
        assert set(eye.tolist()) <= set(up) | set(lo)
    inner_lips = set(lm[60:68].tolist())
    assert any(inner_lips <= loop and len(loop) < 100 for loop in loops)


@pytest.mark.parametrize("with_identity", [False, True])
@pytest.mark.parametrize("side", ["L", "R"])
def test_blink_closes_only_its_eye(model, side, with_identity):
    other = "R" if side == "L" else "L"
    identity = None
    if with_identity:
        identity = np.random.default_rng(7).normal(size=len(model.identity_names))
    open_ = model.vertices(identity=identity)
    shut = model.vertices(identity=identity, expression={f"eyeBlink_{side}": 1.0})
    assert eye_aperture(open_, model, side) > 0.3  # cm: the eyes are open at rest
    assert eye_aperture(shut, model, side) < 0.05 * eye_aperture(open_, model, side)
    assert eye_aperture(shut, model, other) > 0.95 * eye_aperture(open_, model, other)
    up, lo = model.eyelids[f"upper_{side}"], model.eyelids[f"lower_{side}"]
    assert np.linalg.norm(shut[up] - shut[lo], axis=1).max() < 0.1  # within 1 mm
    # the skin above the closing eye stretches
    above = model.regions["eyes"] & (np.sign(model.template[:, 0]) == (1 if side == "L" else -1))
    above &= model.template[:, 1] > model.template[up, 1].max()
    assert t_of(model, {f"eyeBlink_{side}": 1.0}, identity)[above].mean() < -0.05


def test_eye_wide_and_squint_change_the_aperture(model):
    rest = eye_aperture(model.template, model, "L")
    wide = eye_aperture(model.vertices(expression={"eyeWide_L": 1}), model, "L")
    squint = eye_aperture(model.vertices(expression={"eyeSquint_L": 1}), model, "L")
    assert wide > 1.15 * rest and squint < 0.85 * rest


# ----------------------------------------------------------------------------- tension
def test_rigid_motion_has_no_tension(model):
    a = 0.4
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    moved = model.template @ R.T + [3.0, -2.0, 1.0]
    assert np.abs(tension(model.template, moved, model.edges)).max() < 1e-9


def test_brow_raise_compresses_the_forehead(model):
    mask = forehead(model)
    assert mask.sum() > 200
    t = t_of(model, {"browInnerUp_L": 1, "browInnerUp_R": 1})
    assert t[mask].mean() > 0.03
    t = t_of(model, {"browOuterUp_L": 1, "browOuterUp_R": 1})
    assert t[mask].mean() > 0.015


def test_brow_down_compresses_the_glabella(model):
    T, lm = model.template, model.landmarks
    glabella = (
        model.regions["face"]
        & (np.abs(T[:, 0]) < 0.8)
        & (T[:, 1] > T[lm[27], 1])
        & (T[:, 1] < T[lm[[21, 22]], 1].max() + 0.8)
    )
    assert glabella.sum() >= 10
    assert t_of(model, {"browDown_L": 1, "browDown_R": 1})[glabella].mean() > 0.05


def test_squint_compresses_the_crows_feet(model):
    T, corner = model.template, model.template[model.landmarks[45]]
    crow = (np.linalg.norm(T - corner, axis=1) < 1.5) & (T[:, 0] > corner[0] + 0.15)
    assert crow.sum() >= 10
    assert t_of(model, {"eyeSquint_L": 1})[crow].mean() > 0.04
    under = (np.abs(T[:, 0] - 3.3) < 1.2) & (T[:, 1] < -0.6) & (T[:, 1] > -2.0) & (T[:, 2] > 0)
    assert t_of(model, {"cheekSquint_L": 1})[under].mean() > 0.04


def test_nose_sneer_compresses_the_bridge_sides(model):
    T = model.template
    x = np.abs(T[:, 0])
    sides = (x > 0.3) & (x < 1.3) & (T[:, 1] > -1.5) & (T[:, 1] < 0.8) & (T[:, 2] > 8)
    assert t_of(model, {"noseSneer_L": 1, "noseSneer_R": 1})[sides].mean() > 0.03


def test_smile_raises_the_corner_and_folds_the_cheek(model):
    T, lm = model.template, model.landmarks
    smile = model.vertices(expression={"mouthSmile_L": 1})
    assert smile[lm[54], 1] - T[lm[54], 1] > 0.3
    assert abs(smile[lm[48], 1] - T[lm[48], 1]) < 0.05  # the other corner stays
    assert model.vertices(expression={"mouthFrown_L": 1})[lm[54], 1] < T[lm[54], 1] - 0.2
    # nasolabial fold: from beside the nose wing to below-lateral of the mouth corner
    # (a band 5 mm either side of the line in the front view)
    a, b = T[lm[35], :2] + [0.4, -0.2], T[lm[54], :2] + [0.6, -0.6]
    s = np.clip((T[:, :2] - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    fold = (np.linalg.norm(T[:, :2] - (a + s[:, None] * (b - a)), axis=1) < 0.5) & (T[:, 2] > 5)
    assert fold.sum() >= 20
    t = t_of(model, {"mouthSmile_L": 1})
    assert t[fold].mean() > 0.03
    assert t[model.regions["lips"] & (T[:, 0] > 0)].mean() < -0.03


def test_pucker_compresses_the_lips(model):
    T = model.template
    t = t_of(model, {"mouthPucker": 1})
    assert t[model.regions["lips"]].mean() > 0.05
    moved = model.vertices(expression={"mouthPucker": 1}) - T
    assert moved[model.regions["lips"], 2].mean() > 0.3  # the lips move forward


def test_jaw_open_separates_the_lips(model):
    lm = model.landmarks
    T = model.template
    J = model.vertices(expression={"jawOpen": 1})
    assert np.linalg.norm(T[lm[62]] - T[lm[66]]) < 0.3
    assert np.linalg.norm(J[lm[62]] - J[lm[66]]) > 1.0
    assert J[lm[8], 1] < T[lm[8], 1] - 1.0  # the chin drops
    np.testing.assert_allclose(J[lm[27:31]], T[lm[27:31]], atol=1e-6)  # the nose stays
    chin = model.regions["face"] & (T[:, 1] < T[lm[57], 1] - 0.5) & (np.abs(T[:, 0]) < 2.5)
    assert t_of(model, {"jawOpen": 1})[chin].mean() < -0.03  # the chin skin stretches


# ----------------------------------------------------------------------------- landmarks, symmetry
def test_landmark_semantics(model):
    P = model.template[model.landmarks]
    assert len(set(model.landmarks.tolist())) == 68
    assert (P[36:42, 0] < 0).all() and (P[42:48, 0] > 0).all()
    assert (P[17:22, 0] < 0).all() and (P[22:27, 0] > 0).all()
    assert np.argmax(P[:, 2]) == 30  # the nose tip is the most forward landmark
    assert np.argmin(P[0:17, 1]) == 8  # the chin is the lowest point of the jaw line
    assert (np.diff(P[0:17, 0]) > 0).all()  # the jaw line runs from the right to the left
    assert abs(P[36, 0]) > abs(P[39, 0]) and abs(P[45, 0]) > abs(P[42, 0])
    assert P[37, 1] > P[41, 1] and P[44, 1] > P[46, 1]  # upper lid above lower lid
    assert P[51, 1] > P[62, 1] > P[66, 1] > P[57, 1]  # lips, top to bottom
    assert P[48, 0] < 0 < P[54, 0]
    assert P[27, 1] > P[30, 1] > P[33, 1] > P[51, 1]
    for name, chain in model.eyelids.items():
        x = np.abs(model.template[chain, 0])
        assert x[0] < x[-1], name  # inner corner first


def test_landmarks_lie_in_their_regions(model):
    lm, R = model.landmarks, model.regions
    assert R["eyes"][lm[36:48]].all()
    assert R["lips"][lm[60:68]].all()
    assert R["brows"][lm[17:27]].all()
    assert R["hockey"][lm[27:36]].all()


def test_regions(model):
    R = model.regions
    assert set(REGION_NAMES) <= set(R)
    assert all(R[k].any() for k in REGION_NAMES)
    assert R["skin"].all()
    for part in ("hockey", "eyes", "lips", "brows"):
        assert not (R[part] & ~R["face"]).any(), part
    assert not (R["face"] & R["neck"]).any()
    assert R["face"].sum() > 4 * R["hockey"].sum() / 3 > R["eyes"].sum()


def test_right_shapes_mirror_left_shapes(model):
    mirror = mirror_map(model)
    flip = np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    B = model.expression_basis
    for name in model.expression_names:
        if not name.endswith("_L"):
            continue
        left = B[model.expression_index(name)]
        right = B[model.expression_index(name[:-2] + "_R")]
        np.testing.assert_allclose(right, left[mirror] * flip, atol=1e-6, err_msg=name)
        # an _L shape acts on the subject's left (+x)
        energy = (left.astype(np.float64) ** 2).sum(axis=1)
        assert energy[model.template[:, 0] > 0].sum() > 0.95 * energy.sum(), name
    for name in ("jawOpen", "mouthPucker", "jawForward"):
        D = B[model.expression_index(name)]
        np.testing.assert_allclose(D, D[mirror] * flip, atol=1e-6, err_msg=name)


def test_identity_modes_are_smooth_plausible_and_orthogonal(model):
    mirror = mirror_map(model)
    modes = model.identity_basis.astype(np.float64)
    peak = np.linalg.norm(modes, axis=2).max(axis=1)
    assert (peak > 0.25).all() and (peak < 1.2).all()
    flat = modes.reshape(len(modes), -1)
    gram = flat @ flat.T
    cos = gram / np.sqrt(np.outer(np.diag(gram), np.diag(gram)))
    assert np.abs(cos - np.eye(len(modes))).max() < 0.05
    np.testing.assert_allclose(modes, modes[:, mirror] * [-1.0, 1.0, 1.0], atol=1e-6)  # symmetric
    e = model.edges
    rest = np.linalg.norm(model.template[e[:, 0]] - model.template[e[:, 1]], axis=1)
    rng = np.random.default_rng(11)
    for _ in range(10):
        V = model.vertices(identity=rng.normal(size=len(modes)))
        ratio = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1) / rest
        assert 0.5 < ratio.min() and ratio.max() < 2.0  # smooth: no edge collapses or tears
        assert 12.5 < V[:, 0].max() - V[:, 0].min() < 17.5


def test_no_expression_folds_the_surface(model):
    q = model.faces.to_array()

    def normals(V):
        return np.cross(V[q[:, 2]] - V[q[:, 0]], V[q[:, 3]] - V[q[:, 1]])

    rest = normals(model.template)
    for name in model.expression_names:
        moved = normals(model.vertices(expression={name: 1.0}))
        assert ((rest * moved).sum(axis=1) > 0).all(), name
