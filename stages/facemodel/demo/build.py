"""Assembly of the procedural demo face model (:func:`build_demo_model`)."""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.grid import _Layout, _rest_v
from stages.facemodel.demo.identity import _identity_modes, _rigid_follow
from stages.facemodel.demo.landmarks import _landmarks, _regions, _uvs
from stages.facemodel.demo.profiles import JAW_ANGLE, MIRROR, RHO, _Profiles, _surface
from stages.facemodel.demo.shapes import (
    CENTRAL_SHAPES,
    EXPRESSION_NAMES,
    SIDED_SHAPES,
    _Expr,
    _jaw_rotation,
)
from stages.facemodel.demo.shells import MATERIALS, SKIN, _sub_meshes
from stages.facemodel.model import EYELID_NAMES, FaceModel
from stages.mesh import Polygons


def _symmetrize(delta, mirror):
    """Average a (..., V, 3) field with its mirror image."""
    return 0.5 * (delta + delta[..., mirror, :] * MIRROR)


def _identity_basis(lay, prof, parts, mirror):
    """Identity modes of the whole model: skin, eyeballs and mouth interior.

    The mouth interior moves as the face in front of it; an eyeball moves rigidly, as the
    closed lids in front of it move on average.

    Parameters
    ----------
    lay : _Layout
    prof : _Profiles
    parts : dict
        The non-skin meshes (see :func:`_sub_meshes`).
    mirror : (V,) int
        Mirror map of every vertex, skin and parts.

    Returns
    -------
    names : list of str
    basis : (I, V, 3) float64
    """
    th = lay.theta0
    base = _surface(prof, th, lay.v0, th, lay.v0)
    mouth = parts["vertices"][parts["mouth"]]
    eye_l = parts["vertices"][parts["eyes"]["L"]]
    front = eye_l[parts["eye_front"]]
    th_p = np.concatenate([parts["mouth_theta"], parts["eye_theta"]])
    p = np.concatenate([mouth, front])
    id_names, id_skin, id_points = _identity_modes(
        lay, base, points=(RHO * th_p, p[:, 1], th_p, p[:, 0])
    )
    id_skin = _symmetrize(id_skin, lay.mirror)
    id_mouth, id_front = id_points[:, : len(mouth)], id_points[:, len(mouth) :]
    follow_l = _rigid_follow(front, id_front, eye_l)
    id_basis = np.concatenate([id_skin, follow_l, follow_l * MIRROR, id_mouth], axis=1)
    return id_names, _symmetrize(id_basis, mirror)


def _expression_basis(ex, parts, mirror):
    """Expression shapes of the whole model, in :data:`EXPRESSION_NAMES` order.

    The eyeballs never move with an expression; the lower part of the mouth interior follows
    the jaw in ``jawOpen`` and ``jawForward``.

    Parameters
    ----------
    ex : _Expr
        The skin's shape evaluator.
    parts : dict
        The non-skin meshes (see :func:`_sub_meshes`).
    mirror : (V,) int
        Mirror map of every vertex, skin and parts.

    Returns
    -------
    (E, V, 3) float64
    """
    n_parts = len(parts["vertices"])

    def padded(delta, parts_delta=None):
        tail = np.zeros((n_parts, 3)) if parts_delta is None else parts_delta
        return np.concatenate([delta, tail])

    jaw = parts["jaw"]
    moves = jaw > 0  # the mouth interior's lower part; the eyeballs stay exactly
    part_shapes = {"jawOpen": np.zeros((n_parts, 3)), "jawForward": np.zeros((n_parts, 3))}
    part_shapes["jawOpen"][moves] = _jaw_rotation(parts["vertices"][moves], JAW_ANGLE * jaw[moves])
    part_shapes["jawForward"][moves] = 0.5 * jaw[moves, None] * np.array([0.0, 0.0, 1.0])
    shapes = {}
    for name in SIDED_SHAPES:
        left_shape = padded(getattr(ex, name)())
        shapes[f"{name}_L"], shapes[f"{name}_R"] = left_shape, left_shape[mirror] * MIRROR
    for name in CENTRAL_SHAPES:
        shapes[name] = _symmetrize(padded(getattr(ex, name)(), part_shapes.get(name)), mirror)
    return np.stack([shapes[n] for n in EXPRESSION_NAMES])


def build_demo_model(resolution: int = 1, seed: int = 0) -> FaceModel:
    """Build the procedural demo face model.

    Parameters
    ----------
    resolution : int
        Grid density factor: 1 gives about 10k vertices, 2 about four times as many.
    seed : int
        0 gives the canonical mean face; any other seed moves the mean face by a random
        identity (coefficients ``N(0, 0.5^2)`` from ``numpy.random.default_rng(seed)``).
        Every output is a deterministic function of ``(resolution, seed)``.

    Returns
    -------
    FaceModel
        ``name="demo"``; the skin (material ``M_Skin``, UV tile 1001) is the head grid and
        comes first, vertex for vertex; after it two eyeballs (``M_EyeSclera``, ``M_EyeIris``,
        ``M_EyePupil``, tile 1002; left then right) and the mouth interior
        (``M_MouthInterior``, tile 1003), closed meshes in no region. 12 identity modes (the
        eyeballs and the mouth interior follow their sockets rigidly); the expression shapes
        of :data:`SIDED_SHAPES` (``_L`` and ``_R``) and :data:`CENTRAL_SHAPES` (the eyeballs
        never move with an expression, the lower part of the mouth interior follows the jaw);
        iBUG-68 landmarks on the lids and lips; eyelid chains from the inner to the outer
        corner.
    """
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}")
    resolution = int(resolution)
    lay = _Layout(resolution)
    prof = _Profiles()
    v_rest = _rest_v(lay)
    th = lay.theta0
    skin = _symmetrize(_surface(prof, th, v_rest, th, v_rest), lay.mirror)
    regions = _regions(lay, v_rest)
    parts = _sub_meshes(lay, prof, skin, resolution)
    n_skin = lay.n_vertices
    mirror = np.concatenate([lay.mirror, n_skin + parts["mirror"]])
    template = _symmetrize(np.concatenate([skin, parts["vertices"]]), mirror)

    id_names, id_basis = _identity_basis(lay, prof, parts, mirror)
    expr_basis = _expression_basis(_Expr(lay, prof, v_rest, skin), parts, mirror)
    n_parts = len(parts["vertices"])

    if seed:
        coeffs = np.random.default_rng(seed).normal(0.0, 0.5, len(id_names))
        template = template + np.tensordot(coeffs, id_basis, axes=1)

    faces = Polygons.from_array(lay.quads)
    none = np.zeros(n_parts, dtype=bool)
    return FaceModel(
        name="demo",
        template=template,
        faces=_concat_polygons(faces, parts["faces"], n_skin),
        uvs=np.concatenate([_uvs(lay, v_rest), parts["uvs"]]),
        uv_faces=_concat_polygons(faces, parts["uv_faces"], n_skin),
        identity_basis=id_basis.astype(np.float32),
        identity_names=id_names,
        expression_basis=expr_basis.astype(np.float32),
        expression_names=list(EXPRESSION_NAMES),
        landmarks=_landmarks(lay, v_rest, template[:n_skin]),
        eyelids={k: lay.eyelids[k] for k in EYELID_NAMES},
        regions={k: np.concatenate([m, none]) for k, m in regions.items()},
        face_materials=np.concatenate([np.full(len(lay.quads), SKIN), parts["materials"]]),
        materials=list(MATERIALS),
        skin_materials=[MATERIALS[SKIN]],
        meta={"units": "cm", "source": "procedural", "resolution": resolution, "seed": int(seed)},
    )


def _concat_polygons(first, second, offset):
    """``first`` followed by ``second`` with its indices shifted by ``offset``."""
    return Polygons(
        np.concatenate([first.indices, second.indices + offset]),
        np.concatenate([first.offsets, second.offsets[1:] + first.offsets[-1]]),
    )
