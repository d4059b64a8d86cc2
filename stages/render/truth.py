"""Per-image ground truth of a render: projected landmarks and eyelids (numpy only)."""

from __future__ import annotations

import numpy as np

from stages.render.sampling import project

EYELIDS = ("upper_L", "lower_L", "upper_R", "lower_R")


def image_truth(model, world_vertices, w2c, K, visible_fn, camera_position):
    """Projected landmarks and eyelids with depth and visibility (for one image).

    Parameters
    ----------
    model : FaceModel
    world_vertices : (V, 3) float
        The image's world-space mesh.
    w2c : (4, 4) float
        OpenCV world-to-camera matrix.
    K : (3, 3) float
        Camera intrinsics (pixels).
    visible_fn : callable
        ``visible_fn(points_world, camera_position) -> (N,) bool``
        (:meth:`stages.render.blender.Scene.visible`).
    camera_position : (3,) float

    Returns
    -------
    dict
        As written to ``_landmarks.json``.
    """
    lm = world_vertices[model.landmarks]
    uv, z, _ = project(lm, w2c, K)
    vis = visible_fn(lm, camera_position)
    truth = {
        "landmarks": uv.round(4).tolist(),
        "landmarks_depth": z.round(5).tolist(),
        "landmarks_visible": vis.astype(bool).tolist(),
        "eyelids": {},
    }
    for name in EYELIDS:
        pts = world_vertices[model.eyelids[name]]
        e_uv, e_z, _ = project(pts, w2c, K)
        truth["eyelids"][name] = {
            "points": e_uv.round(4).tolist(),
            "depth": e_z.round(5).tolist(),
            "visible": visible_fn(pts, camera_position).astype(bool).tolist(),
        }
    truth["K"] = K.tolist()
    truth["world_to_camera"] = w2c.tolist()
    return truth


def face_box_share(truth: dict) -> float:
    """Share of the frame width the image's 68 projected landmarks span (of :func:`image_truth`)."""
    x = np.asarray(truth["landmarks"], float)[:, 0]
    width = 2.0 * truth["K"][0][2]
    return round(float(x.max() - x.min()) / width, 4)
