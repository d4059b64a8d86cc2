"""The Cycles scene of a face model: kept faces, materials and segmentation classes.

Everything here but :func:`build_scene` is numpy only; :func:`build_scene` loads bpy (through
:mod:`stages.render.blender`), so it runs inside render jobs only.
"""

from __future__ import annotations

import numpy as np

from stages.facemodel.regions import LEFT_EYE, RIGHT_EYE
from stages.render.blender_styles import is_clear, other_material_style
from stages.render.config import SEGMENTATION_IDS, SIDED_CLASSES
from stages.render.eyes import eye_shading


def subject_left(model) -> np.ndarray:
    """(F,) bool: the face lies on the subject's left of the face's midplane.

    The midplane bisects the two eye centres (iBUG landmarks 42-47: the subject's left eye,
    36-41: the right) of the neutral template; a face's side is that of its centroid there, so
    it does not change with an expression.
    """
    v = model.template
    lm = v[model.landmarks]
    left, right = lm[LEFT_EYE].mean(0), lm[RIGHT_EYE].mean(0)
    f = model.faces
    corner_face = np.repeat(np.arange(len(f)), f.sizes)
    sums = [np.bincount(corner_face, weights=c, minlength=len(f)) for c in v[f.indices].T]
    centroid = np.stack(sums, axis=-1) / f.sizes[:, None]
    return (centroid - 0.5 * (left + right)) @ (left - right) > 0


def part_classes(part: str, left: np.ndarray) -> np.ndarray:
    """Class ids of faces of a segmentation part (a class name or a sided part such as ``eye``).

    Parameters
    ----------
    part : str
        A name of :data:`~stages.render.config.SEGMENTATION_CLASSES` or a key of
        :data:`~stages.render.config.SIDED_CLASSES`.
    left : (n,) bool
        The faces lie on the subject's left (:func:`subject_left`).

    Returns
    -------
    (n,) int64
    """
    left = np.asarray(left, bool)
    if part in SIDED_CLASSES:
        on_left, on_right = (SEGMENTATION_IDS[c] for c in SIDED_CLASSES[part])
        return np.where(left, on_left, on_right).astype(np.int64)
    return np.full(left.shape, SEGMENTATION_IDS[part], np.int64)


def face_classes(model, faces_keep: np.ndarray) -> np.ndarray:
    """(F_kept,) segmentation class of every kept face.

    Skin faces take their class from the model's vertex regions (face, neck, brows, lips; the
    rest of the head is ``hair/other``), other faces from their material's name
    (:func:`~stages.render.blender_styles.other_material_style`); eyes and brows are split by
    the subject's side (:func:`subject_left`). Ids are those of
    :data:`~stages.render.config.SEGMENTATION_CLASSES`.
    """
    f = model.faces
    corner_face = np.repeat(np.arange(len(f)), f.sizes)
    left = subject_left(model)

    def share(region):
        m = model.regions[region][f.indices].astype(np.float64)
        return np.bincount(corner_face, weights=m, minlength=len(f)) / f.sizes

    ids = SEGMENTATION_IDS
    classes = np.full(len(f), ids["hair/other"], np.int64)
    face_like = np.maximum(share("face"), share("hockey")) >= 0.5
    classes[face_like] = ids["skin"]
    classes[share("neck") >= 0.5] = ids["neck"]
    brows = share("brows") >= 0.5
    classes[brows] = part_classes("brow", left[brows])
    classes[share("lips") >= 0.5] = ids["lips"]
    skin = np.isin(np.asarray(model.materials), model.skin_materials)
    for k, name in enumerate(model.materials):
        if not skin[k]:
            sel = model.face_materials == k
            classes[sel] = part_classes(other_material_style(name)[2], left[sel])
    return classes[faces_keep]


def kept_topology(model, hidden):
    """Faces without hidden materials: (keep (F,) bool, indices, offsets, corner uvs)."""
    hidden_idx = [k for k, n in enumerate(model.materials) if n in set(hidden)]
    keep = ~np.isin(model.face_materials, hidden_idx)
    sizes = model.faces.sizes
    corner_keep = np.repeat(keep, sizes)
    indices = model.faces.indices[corner_keep]
    offsets = np.concatenate([[0], np.cumsum(sizes[keep])])
    uvs = model.uvs[model.uv_faces.indices[corner_keep]]
    return keep, indices, offsets, uvs


def scene_materials(model, eyes=None) -> list:
    """``(name, kind, style)`` of every model material for :class:`stages.render.blender.Scene`.

    Parameters
    ----------
    model : FaceModel
    eyes : EyeShading, optional
        :func:`stages.render.eyes.eye_shading` of the model (computed when not given).

    Returns
    -------
    list of (str, str, tuple)
        ``kind`` is ``"skin"`` for the model's skin materials, ``"cornea"`` for a sclera that
        covers an iris, ``"iris_pupil"`` for an iris that carries the pupil, ``"clear"`` for a
        tear film (:func:`~stages.render.blender_styles.is_clear`), else ``"other"``;
        ``style`` is :func:`~stages.render.blender_styles.other_material_style` (its
        segmentation part is not used by the scene: every face carries its class,
        :func:`face_classes`).
    """
    eyes = eye_shading(model) if eyes is None else eyes
    out = []
    for name in model.materials:
        if name in model.skin_materials:
            kind = "skin"
        elif name in eyes.cornea:
            kind = "cornea"
        elif name in eyes.pupil:
            kind = "iris_pupil"
        elif is_clear(name):
            kind = "clear"
        else:
            kind = "other"
        out.append((name, kind, other_material_style(name)))
    return out


def build_scene(model, cfg: dict, log=print):
    """The Cycles scene of a face model (bpy loads here).

    The model's faces without the config's ``hidden_materials``, its UVs, materials
    (:func:`scene_materials`), segmentation classes (:func:`face_classes`) and the
    ``eye_angle`` vertex attribute of the eye shaders.

    Parameters
    ----------
    model : FaceModel
    cfg : dict
        Resolved render config (:func:`stages.render.config.resolve_config`).
    log : callable
        Receives the scene's messages (the GPU it renders on, or the warning that it falls
        back to the CPU).

    Returns
    -------
    stages.render.blender.Scene
        Call ``close()`` when done.
    """
    from stages.render import blender  # bpy: only inside render jobs

    keep, indices, offsets, corner_uvs = kept_topology(model, cfg["hidden_materials"])
    eyes = eye_shading(model)
    geometry = blender.SceneGeometry(
        (indices, offsets),
        corner_uvs,
        model.n_vertices,
        model.face_materials[keep],
        face_classes(model, keep),
        vertex_attributes={"eye_angle": eyes.angle},
    )
    return blender.Scene(geometry, scene_materials(model, eyes), cfg, log=log)
