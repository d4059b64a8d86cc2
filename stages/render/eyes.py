"""Eyeball geometry for the eye shaders (numpy only, no bpy).

Face models build an eyeball from up to three parts, recognised by material name: the sclera
(``sclera``), the iris (``iris``) and the pupil (``pupil``). Two layouts occur:

* **side by side** (the demo model): the parts are patches of one eyeball surface, each with
  its own flat colour; nothing to do.
* **layered** (ICT-FaceKit, after Unreal Engine's digital humans): the sclera mesh is the
  whole outer eyeball, cornea included, and the iris mesh a second, smaller ball inside it
  whose front is the iris with the pupil as a shallow dip; the real meshes expect an eye
  shader with textures. Rendered opaque, the sclera hides the iris: the open eye is a white
  ball.

:func:`eye_shading` finds the eyeballs, the optical axis of each and every eyeball vertex's
angle from its axis. The render gives a layered sclera a clear cornea (transparent with a
glossy reflection) inside :data:`~stages.render.blender_styles.LIMBUS_DEG`, and an iris without
a pupil material a near-black pupil inside
:data:`~stages.render.blender_styles.PUPIL_DEG`. The angle is a per-vertex attribute, so it
follows the eyeball when an expression turns it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.render.blender_styles import LIMBUS_DEG

#: Eyeball part of a material, by name fragment (first match wins).
EYEBALL_PARTS = ("pupil", "iris", "sclera")

#: ``eye_angle`` of vertices that belong to no eyeball (degrees).
OFF_EYE_ANGLE = 180.0


@dataclass(frozen=True)
class EyeShading:
    """What the eye shaders need.

    Attributes
    ----------
    angle : (V,) float32
        Angle (degrees) of every eyeball vertex from its eyeball's optical axis, seen from the
        eyeball's centre; :data:`OFF_EYE_ANGLE` elsewhere.
    cornea : frozenset of str
        Sclera materials that cover an iris (layered eyes): clear inside the limbus.
    pupil : frozenset of str
        Iris materials that carry the pupil (the model has no pupil material).
    axes : dict
        ``side -> (centre (3,), axis (3,), radius)`` of each eyeball found (``"L"``: +x).
    """

    angle: np.ndarray
    cornea: frozenset
    pupil: frozenset
    axes: dict


def eyeball_part(name: str) -> str | None:
    """``"pupil"``, ``"iris"``, ``"sclera"`` or None from a material name."""
    low = name.lower()
    return next((p for p in EYEBALL_PARTS if p in low), None)


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere through ``points`` (N, 3): ``(centre (3,), radius)``."""
    p = np.asarray(points, np.float64)
    a = np.c_[2.0 * p, np.ones(len(p))]
    sol = np.linalg.lstsq(a, np.einsum("ij,ij->i", p, p), rcond=None)[0]
    centre = sol[:3]
    return centre, float(np.sqrt(max(sol[3] + centre @ centre, 0.0)))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def optical_axis(
    centre: np.ndarray, outer: np.ndarray, front_parts: np.ndarray, forward=(0.0, 0.0, 1.0)
) -> np.ndarray:
    """(3,) unit optical axis of one eyeball.

    Parameters
    ----------
    centre : (3,) eyeball centre
    outer : (N, 3) vertices of the outer shell (the sclera)
    front_parts : (M, 3) vertices of the iris and pupil materials
    forward : (3,) the model's face direction (fallback and hemisphere test)

    Returns
    -------
    (3,) the mean direction of the iris/pupil patch when those parts form a cap (side-by-side
    eyes); else the direction of the cornea bulge of the outer shell (layered eyes); else
    ``forward``.
    """
    forward = _unit(np.asarray(forward, np.float64))
    if len(front_parts):
        mean = _unit(front_parts - centre).mean(axis=0)
        if np.linalg.norm(mean) > 0.5:  # a cap, not a whole ball
            return _unit(mean)
    if len(outer):
        d = outer - centre
        r = np.linalg.norm(d, axis=1)
        front = (d / r[:, None]) @ forward > 0.5
        if front.sum() >= 8:
            w = np.where(front, np.clip(r - np.percentile(r[front], 75), 0.0, None), 0.0)
            if w.max() > 0.005 * np.median(r):  # the cornea bulges out of the ball
                return _unit((w[:, None] * _unit(d)).sum(axis=0))
    return forward


def eye_shading(model, vertices=None) -> EyeShading:
    """Eyeball angles and layered materials of a face model (see the module docstring).

    Parameters
    ----------
    model : FaceModel
    vertices : (V, 3) float, optional
        The mesh to measure (model frame, face toward +z); the template by default.

    Returns
    -------
    EyeShading
    """
    v = model.vertices() if vertices is None else np.asarray(vertices, np.float64)
    f = model.faces
    corner_mat = np.repeat(np.asarray(model.face_materials), f.sizes)
    skin = set(model.skin_materials)
    parts = {k: eyeball_part(n) for k, n in enumerate(model.materials) if n not in skin}
    parts = {k: p for k, p in parts.items() if p is not None}
    angle = np.full(len(v), OFF_EYE_ANGLE, np.float32)
    if not parts:
        return EyeShading(angle, frozenset(), frozenset(), {})
    verts_of = {k: np.unique(f.indices[corner_mat == k]) for k in parts}
    lids = [np.asarray(ix) for ix in getattr(model, "eyelids", {}).values()]
    midline = float(np.mean(v[np.concatenate(lids), 0])) if lids else float(np.median(v[:, 0]))
    cornea, axes = set(), {}
    for side, on_side in (("L", v[:, 0] > midline), ("R", v[:, 0] <= midline)):
        by_part = {k: ix[on_side[ix]] for k, ix in verts_of.items()}
        every = np.unique(np.concatenate(list(by_part.values())))
        if len(every) < 10:
            continue
        centre, radius = fit_sphere(v[every])
        sclera = [k for k in by_part if parts[k] == "sclera" and len(by_part[k])]
        inner = [k for k in by_part if parts[k] != "sclera" and len(by_part[k])]
        outer_ix = np.concatenate([by_part[k] for k in sclera]) if sclera else every
        inner_ix = np.concatenate([by_part[k] for k in inner]) if inner else every[:0]
        axis = optical_axis(centre, v[outer_ix], v[inner_ix])
        d = v[every] - centre
        r = np.linalg.norm(d, axis=1)
        cos = np.clip(d @ axis / np.maximum(r, 1e-12), -1.0, 1.0)
        angle[every] = np.degrees(np.arccos(cos)).astype(np.float32)
        axes[side] = (centre, axis, radius)
        if not (sclera and inner):
            continue
        # layered: the sclera reaches well inside the limbus, in front of the iris there (a
        # side-by-side sclera stops at the limbus)
        central = angle <= LIMBUS_DEG / 2
        r_all = np.linalg.norm(v - centre, axis=1)
        r_inner = r_all[inner_ix][central[inner_ix]]
        for k in sclera:
            s = by_part[k][central[by_part[k]]]
            if len(s) and len(r_inner) and np.median(r_inner) < 0.97 * np.median(r_all[s]):
                cornea.add(model.materials[k])
    has_pupil = any(p == "pupil" for p in parts.values())
    pupil = set() if has_pupil else {model.materials[k] for k, p in parts.items() if p == "iris"}
    return EyeShading(angle, frozenset(cornea), frozenset(pupil), axes)
