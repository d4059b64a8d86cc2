"""Eyeballs and the mouth interior: closed non-skin shells behind the demo head's openings."""

from __future__ import annotations

import numpy as np

from stages.facemodel.demo.profiles import (
    MIRROR,
    RHO,
    V_MOUTH,
    X_MOUTH,
    _smoothstep,
    _soft,
    _surface,
)
from stages.facemodel.demo.shapes import _jaw_weight
from stages.mesh import Polygons, edges

#: materials, in ``face_materials`` order: the skin, the eyeball parts, the mouth interior
MATERIALS = ("M_Skin", "M_EyeSclera", "M_EyeIris", "M_EyePupil", "M_MouthInterior")
SKIN, SCLERA, IRIS, PUPIL, MOUTH = range(len(MATERIALS))
EYE_TILE, MOUTH_TILE = 1002, 1003  #: UDIM tiles of the eyeballs and of the mouth interior
PUPIL_RADIUS, IRIS_RADIUS = 0.2, 0.56  #: cm, seen from the front
EYE_CLEARANCE = 0.15  #: cm between the eyeball's front and the closed lids
#: cm between the mouth interior's front wall and the head surface without the lips (whose
#: rolled-in margins reach 0.25 cm into it)
MOUTH_CLEARANCE = 0.45


def _front_z(prof, x, y, soft=True, iterations=12):
    """Where the closed head surface lies in front of points of the front view.

    The closed surface is the head at its base parameters (slits closed, lids and lips shut).
    Solves ``x = r(theta, y) sin(theta)`` by Newton steps on the head wall below the cranial cap
    (where ``y = v``).

    Parameters
    ----------
    prof : _Profiles
    x, y : (...,) float
        Front-view coordinates (cm) of points on the face below ``Y_T``.
    soft : bool
        False: the surface without the soft features (lips, cheek fat), which the skin carries
        around when it moves.

    Returns
    -------
    z, theta : (...,) float64
        Depth of the surface and its azimuth there.
    """
    x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
    th = np.arcsin(np.clip(x / 9.5, -0.9, 0.9))
    h = 1e-6

    def at(t):
        return _surface(prof, t, y, t, y, 0.0 if soft else -_soft(RHO * t, y))

    for _ in range(iterations):  # a fixed number of vectorised Newton steps
        f = at(th)[..., 0] - x
        th = th - f * h / (at(th + h)[..., 0] - x - f)
    return at(th)[..., 2], th


def _polygons(*blocks):
    """One :class:`Polygons` from (F_i, k_i) int arrays of equal-size faces, in order."""
    sizes = np.concatenate([np.full(len(b), b.shape[1]) for b in blocks])
    indices = np.concatenate([b.ravel() for b in blocks])
    return Polygons(indices, np.concatenate([[0], np.cumsum(sizes)]))


def _shell_topology(n_rings, n_lon):
    """Faces and latitude-longitude UVs of a closed shell of rings around two poles.

    Vertex 0 is the front pole, ring ``k = 1..n_rings`` holds vertices
    ``1 + (k - 1) * n_lon + j`` (``j`` counter-clockwise seen from the front), the last vertex
    is the back pole. UV row ``k`` (0: front pole, ``n_rings + 1``: back pole) and column ``j``
    give UV index ``k * (n_lon + 1) + j``.

    Returns
    -------
    faces, uv_faces : tuple of (F_i, k_i) int64 arrays
        The front fan (triangles), the ring quads and the back fan (triangles), outward
        oriented for a shell whose rings run counter-clockwise seen from the front.
    uvs : ((n_rings + 2) * (n_lon + 1), 2) float64
        In the unit square; counter-clockwise faces.
    level : (F,) int64
        The outer ring of every face (the back pole counts as ring ``n_rings + 1``).
    """
    j = np.arange(n_lon)
    k = np.arange(1, n_rings)[:, None]

    def ring(k_, j_):
        return 1 + (k_ - 1) * n_lon + j_ % n_lon

    back = 1 + n_rings * n_lon
    faces = (
        np.stack([np.zeros(n_lon, np.int64), ring(1, j), ring(1, j + 1)], 1),
        np.stack([ring(k, j), ring(k + 1, j), ring(k + 1, j + 1), ring(k, j + 1)], -1).reshape(
            -1, 4
        ),
        np.stack([ring(n_rings, j), np.full(n_lon, back), ring(n_rings, j + 1)], 1),
    )

    def uv(k_, j_):
        return k_ * (n_lon + 1) + j_

    uv_faces = (
        np.stack([uv(0, j), uv(1, j), uv(1, j + 1)], 1),
        np.stack([uv(k, j), uv(k + 1, j), uv(k + 1, j + 1), uv(k, j + 1)], -1).reshape(-1, 4),
        np.stack([uv(n_rings, j), uv(n_rings + 1, j), uv(n_rings, j + 1)], 1),
    )
    rows, cols = np.meshgrid(np.arange(n_rings + 2), np.arange(n_lon + 1), indexing="ij")
    u = cols / n_lon
    u[[0, -1]] += 0.5 / n_lon  # a pole's UV sits between the two ring vertices of its triangle
    u[[0, -1], -1] = u[[0, -1], -2]  # (the pole rows' last column is unused)
    uvs = np.stack([u.ravel(), 1.0 - rows.ravel() / (n_rings + 1)], axis=-1)
    level = np.concatenate([np.ones(n_lon), np.repeat(np.arange(2, n_rings + 1), n_lon)])
    level = np.concatenate([level, np.full(n_lon, n_rings + 1)]).astype(np.int64)
    return faces, uv_faces, uvs, level


def _shell(prof, centre, radii, n_lon, clearance, rim_drop, back_rings, back_depth, soft=True):
    """Vertices of a closed sphere-like shell just behind the closed head surface.

    Seen from the front the shell's rings are ellipses around ``centre``; its front follows the
    closed surface ``clearance`` behind it (receding by up to ``rim_drop`` toward the rim, so
    it rounds off), and its back closes in a half-ellipsoid ``back_depth`` deep.

    Parameters
    ----------
    prof : _Profiles
    centre : (2,) float
        Front-view position (x, y) of the front pole.
    radii : (n, 2) float
        Half axes (x, y) of the front rings, growing outward; the last ring is the rim.
    n_lon : int
        Vertices per ring (a multiple of 4: the rings are symmetric about both axes).
    back_rings : int
        Rings of the back half, the rim excluded (``back_rings - 1`` rings, then the back pole).
    soft : bool
        Whether the front follows the surface with its soft features (see :func:`_front_z`).

    Returns
    -------
    (2 + (n + back_rings - 1) * n_lon, 3) float64
        In the vertex order of :func:`_shell_topology`.
    """
    centre = np.asarray(centre, np.float64)
    psi = 2.0 * np.pi * np.arange(n_lon) / n_lon
    offset = radii[:, None, :] * np.stack([np.cos(psi), np.sin(psi)], axis=-1)  # (n, n_lon, 2)
    t = np.hypot(radii[:, 0] / radii[-1, 0], radii[:, 1] / radii[-1, 1]) / np.sqrt(2.0)
    beta = 0.5 * np.pi * np.arange(1, back_rings) / back_rings
    xy = centre + np.concatenate([offset, np.cos(beta)[:, None, None] * offset[-1]])
    z_front, _ = _front_z(prof, xy[: len(radii), :, 0], xy[: len(radii), :, 1], soft)
    z_front = z_front - clearance - rim_drop * t[:, None] ** 3
    z_back = z_front[-1] - back_depth * np.sin(beta)[:, None]
    z = np.concatenate([z_front, z_back])
    z_pole = _front_z(prof, centre[0], centre[1], soft)[0] - clearance
    rings = np.concatenate([xy, z[..., None]], axis=-1).reshape(-1, 3)
    front = np.array([[centre[0], centre[1], z_pole]])
    back = np.array([[centre[0], centre[1], z_front[-1].mean() - back_depth]])
    return np.concatenate([front, rings, back])


def _smooth(values, edge_list, iterations):
    """Average every vertex value with its neighbours' values, ``iterations`` times.

    Parameters
    ----------
    values : (n,) float
    edge_list : (E, 2) int
    iterations : int

    Returns
    -------
    (n,) float64
    """
    n = len(values)
    a, b = edge_list[:, 0], edge_list[:, 1]
    degree = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    for _ in range(iterations):  # a handful of sweeps, each vectorised over the edges
        total = np.bincount(a, values[b], n) + np.bincount(b, values[a], n)
        values = (values + total) / (1.0 + degree)
    return values


def _tile_origin(tile):
    """(2,) UV of the lower left corner of a UDIM tile."""
    return np.array([(tile - 1001) % 10, (tile - 1001) // 10], dtype=np.float64)


def _mirror_faces(blocks, offset):
    """Faces of a mirrored copy: every face reversed (so it stays outward) and offset."""
    return tuple(b[:, ::-1] + offset for b in blocks)


def _left_eyeball(lay, prof, template, resolution, n_lon):
    """The left eyeball: a shell behind the left lid opening (the right one is its mirror).

    Returns
    -------
    dict with
        ``vertices`` (P_e, 3); ``faces``, ``uv_faces`` (tuples of face blocks, local
        indices); ``uvs`` (U_e, 2) in the unit square; ``materials`` (F_e,);
        ``front`` (local indices of the pole and the front rings) and ``theta`` (the azimuth
        of the skin in front of them).
    """
    lids = np.concatenate([lay.eyelids["upper_L"], lay.eyelids["lower_L"]])
    lo, hi = template[lids, :2].min(axis=0), template[lids, :2].max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    rim = half + np.array([0.35, 0.55])  # past the corners; room for a wide-open upper lid
    r_pupil = np.linspace(0.0, PUPIL_RADIUS, 2 * resolution + 1)[1:]
    r_iris = np.linspace(PUPIL_RADIUS, IRIS_RADIUS, 3 * resolution + 1)[1:]
    s = np.linspace(0.0, 1.0, 5 * resolution + 1)[1:, None]
    radii = np.concatenate(
        [
            np.repeat(np.r_[r_pupil, r_iris][:, None], 2, axis=1),
            IRIS_RADIUS + s * (rim - IRIS_RADIUS),
        ]
    )
    back_rings = 3 * resolution
    eye = _shell(prof, centre, radii, n_lon, EYE_CLEARANCE, 0.3, back_rings, 1.3)
    n_rings = len(radii) + back_rings - 1
    eye_front = np.arange(1 + len(radii) * n_lon)  # the pole and the front rings
    _, eye_theta = _front_z(prof, eye[eye_front, 0], eye[eye_front, 1])
    faces, uv_faces, uvs, level = _shell_topology(n_rings, n_lon)
    ring_r = np.r_[radii[:, 0], np.full(back_rings, np.inf)]
    outer = ring_r[level - 1]
    eye_mat = np.where(
        outer <= PUPIL_RADIUS + 1e-9, PUPIL, np.where(outer <= IRIS_RADIUS + 1e-9, IRIS, SCLERA)
    )
    return {
        "vertices": eye,
        "faces": faces,
        "uv_faces": uv_faces,
        "uvs": uvs,
        "materials": eye_mat,
        "front": eye_front,
        "theta": eye_theta,
    }


def _mouth_interior(prof, resolution, n_lon):
    """The mouth interior: a closed cavity behind the lips, symmetric about ``x = 0``.

    Returns
    -------
    dict with
        ``vertices`` (P_m, 3); ``faces``, ``uv_faces`` (tuples of face blocks, local
        indices); ``uvs`` (U_m, 2) in tile :data:`MOUTH_TILE`; ``mirror`` (P_m,) local mirror
        map; ``jaw`` (P_m,) share of the jaw rotation; ``theta`` azimuth of the skin in front
        of every vertex.
    """
    m_rings = 7 * resolution
    m_back = 4 * resolution
    m_radii = np.linspace(0.0, 1.0, m_rings + 1)[1:, None] * np.array([X_MOUTH + 0.8, 1.55])
    mouth = _shell(
        prof, [0.0, V_MOUTH - 0.3], m_radii, n_lon, MOUTH_CLEARANCE, 0.5, m_back, 2.6, soft=False
    )
    m_faces, m_uv_faces, m_uvs, _ = _shell_topology(m_rings + m_back - 1, n_lon)
    m_uvs = _tile_origin(MOUTH_TILE) + 0.02 + m_uvs * 0.96
    # the lower part follows the jaw; the weight ramps across the slit behind the lips
    _, th = _front_z(prof, mouth[:, 0], mouth[:, 1])
    lower = _smoothstep(V_MOUTH + 0.05, V_MOUTH - 0.35, mouth[:, 1])
    jaw = _jaw_weight(RHO * th, th, mouth[:, 1], lower)
    # smoothed over the cavity: the skin's weight has a kink at the mouth corners
    jaw = _smooth(jaw, edges(_polygons(*m_faces)), 2 * resolution**2)
    # mirror map of a shell: ring vertex at angle psi <-> the one at pi - psi; poles stay
    j = np.arange(n_lon)
    m_ring_mirror = (n_lon // 2 - j) % n_lon
    n_m = len(mouth)
    k = np.arange(m_rings + m_back - 1)[:, None]
    m_mirror = np.concatenate([[0], (1 + k * n_lon + m_ring_mirror).ravel(), [n_m - 1]])
    return {
        "vertices": mouth,
        "faces": m_faces,
        "uv_faces": m_uv_faces,
        "uvs": m_uvs,
        "mirror": m_mirror,
        "jaw": jaw,
        "theta": th,
    }


def _sub_meshes(lay, prof, template, resolution):
    """Eyeballs and the mouth interior: closed non-skin meshes behind the openings.

    Each eyeball is a sphere-like shell behind its lid opening: seen from the front its front
    pole is the pupil centre, at the centre of the opening, and the iris a disc around it (the
    eye looks along +z); its front follows the closed lids :data:`EYE_CLEARANCE` behind them,
    so the open eye shows it everywhere in the opening and a closed lid covers it. The mouth
    interior is a closed cavity behind the lips whose front wall reaches past the mouth corners
    (:data:`MOUTH_CLEARANCE`); the part below the mouth follows the jaw.

    Parameters
    ----------
    lay : _Layout
    prof : _Profiles
    template : (V_skin, 3) float
        The skin template (mean face).
    resolution : int

    Returns
    -------
    dict with
        ``vertices`` (P, 3); ``faces``, ``uv_faces`` (Polygons, local indices); ``uvs`` (U, 2);
        ``materials`` (F_p,) indices into :data:`MATERIALS`; ``mirror`` (P,) local mirror map;
        ``eyes`` (``"L"``/``"R"`` -> local vertex indices); ``mouth`` (local vertex indices);
        ``jaw`` (P,) share of the jaw rotation (0 on the eyeballs); ``mouth_theta`` azimuth
        of the skin in front of every mouth interior vertex; ``eye_front`` (local indices of
        the left eyeball's front) and ``eye_theta`` (the azimuth of the skin in front of them).
    """
    n_lon = 24 * resolution
    left = _left_eyeball(lay, prof, template, resolution, n_lon)
    eye, faces, uv_faces, uvs = left["vertices"], left["faces"], left["uv_faces"], left["uvs"]
    n_eye, n_uv = len(eye), len(uvs)
    # UV islands: the left eye in the left half of its tile, the right eye mirrored in the right
    island = np.array([0.46, 0.96])
    uv_left = _tile_origin(EYE_TILE) + [0.02, 0.02] + uvs * island
    uv_right = _tile_origin(EYE_TILE) + [0.98, 0.02] + uvs * island * [-1.0, 1.0]
    inside = _mouth_interior(prof, resolution, n_lon)
    mouth, m_faces, m_uv_faces = inside["vertices"], inside["faces"], inside["uv_faces"]
    # --- everything together: left eye, right eye, mouth
    vertices = np.concatenate([eye, eye * MIRROR, mouth])
    blocks = faces + _mirror_faces(faces, n_eye) + tuple(b + 2 * n_eye for b in m_faces)
    uv_blocks = uv_faces + _mirror_faces(uv_faces, n_uv) + tuple(b + 2 * n_uv for b in m_uv_faces)
    n_m = len(mouth)
    eye_idx = np.arange(n_eye)
    eye_mat = left["materials"]
    return {
        "vertices": vertices,
        "faces": _polygons(*blocks),
        "uv_faces": _polygons(*uv_blocks),
        "uvs": np.concatenate([uv_left, uv_right, inside["uvs"]]),
        "materials": np.concatenate([eye_mat, eye_mat, np.full(sum(map(len, m_faces)), MOUTH)]),
        "mirror": np.concatenate([eye_idx + n_eye, eye_idx, 2 * n_eye + inside["mirror"]]),
        "eyes": {"L": eye_idx, "R": eye_idx + n_eye},
        "mouth": 2 * n_eye + np.arange(n_m),
        "jaw": np.concatenate([np.zeros(2 * n_eye), inside["jaw"]]),
        "mouth_theta": inside["theta"],
        "eye_front": left["front"],
        "eye_theta": left["theta"],
    }
