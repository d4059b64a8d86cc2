"""Per-image parameter sampling and the camera geometry (numpy only, no bpy).

Coordinates
-----------
* **model**: the face model's frame (y up, face toward +z, +x subject's left, cm).
* **world** (Blender): z up. ``world = B @ R_head @ (model - centre)`` with ``B`` mapping
  model y-up to Blender z-up (model +z, the face direction, becomes Blender -y).
* **camera** (OpenCV convention, used by every output): x right, y down, z forward (depth).
  Pixel ``(u, v)`` = ``K @ (X/Z, Y/Z, 1)``; ``(0, 0)`` is the top-left corner of the top-left
  pixel, so pixel ``(col, row)`` covers ``[col, col + 1) x [row, row + 1)``.
"""

from __future__ import annotations

import zlib

import numpy as np

from stages.mesh.normals import vertex_normals  # noqa: F401 - re-exported for callers

#: Stage id in the random seeds: ``default_rng([seed, STAGE_ID, index, purpose])``.
STAGE_ID = zlib.crc32(b"render")

#: Model frame (y up, face +z) to Blender world (z up, face -y).
MODEL_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_EYE_SHAPES = {
    "blink": ("eyeBlink_L", "eyeBlink_R"),
    "squint": ("eyeSquint_L", "eyeSquint_R"),
}


def _rng(seed: int, index: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), STAGE_ID, int(index), int(purpose)])


def _uniform(rng, bounds) -> float:
    return float(rng.uniform(bounds[0], bounds[1])) if bounds[1] > bounds[0] else float(bounds[0])


def rotation_xyz(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """(3, 3) head rotation in the model frame from degrees: ``R = Ry(yaw) Rx(pitch) Rz(roll)``.

    Positive yaw turns the face toward the subject's left (+x), positive pitch tilts it
    down, positive roll tilts the head toward its right shoulder.
    """
    p, y, r = np.radians([pitch, yaw, roll])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz


def sample_expression(model, rng: np.random.Generator, cfg: dict) -> tuple[np.ndarray, str]:
    """A random sparse combination of the model's expression shapes.

    With probability ``blink_share`` both eyes blink, ``wink_share`` one eye, ``squint_share``
    both eyes squint (when the model has those shapes), ``neutral_share`` gives the neutral;
    the other shapes get ``1..max_shapes`` random shapes with weights in ``weight``.

    Returns
    -------
    weights : (X,) float64
    kind : ``"blink"``, ``"wink"``, ``"squint"``, ``"neutral"`` or ``"random"``
    """
    names = list(model.expression_names)
    X = len(names)
    w = np.zeros(X)
    shares = np.array(
        [cfg["blink_share"], cfg["wink_share"], cfg["squint_share"], cfg["neutral_share"]]
    )
    u = rng.random()
    kinds = ("blink", "wink", "squint", "neutral")
    kind = "random"
    for k, edge in zip(kinds, np.cumsum(shares), strict=True):
        if u < edge:
            kind = k
            break
    # eye images combine the eye shapes with other shapes only (no eyeWide/eyeLook on a blink)
    eye_names = {n for n in names if n.lower().startswith("eye")}
    if kind in ("blink", "wink", "squint"):
        pair = _EYE_SHAPES["squint" if kind == "squint" else "blink"]
        if not all(n in names for n in pair):
            kind = "random"
    n_extra = int(rng.integers(1, int(cfg["max_shapes"]) + 1)) if X else 0
    lo, hi = cfg["weight"]
    pool = np.array([i for i, n in enumerate(names) if n not in eye_names] or range(X), int)
    if kind == "neutral":
        return w, kind
    if kind != "random":
        n_extra = max(0, n_extra - 1)  # the eye shapes count as one of the shapes
        pair = _EYE_SHAPES["squint" if kind == "squint" else "blink"]
        side = int(rng.integers(2))
        if kind == "wink":
            pair = (pair[side],)
        strength = rng.uniform(0.9, 1.0) if kind != "squint" else rng.uniform(lo, hi)
        for n in pair:
            w[names.index(n)] = 1.0 if kind == "blink" else strength
    else:
        pool = np.arange(X)
    if n_extra and pool.size:
        chosen = rng.choice(pool, size=min(n_extra, pool.size), replace=False)
        w[chosen] = rng.uniform(lo, hi, size=chosen.size)
    return w, kind


def sample_params(model, identity_pool, index: int, seed: int, config: dict) -> dict:
    """Every random parameter of image ``index``, deterministic in ``(seed, index)``.

    Draws come from ``numpy.random.default_rng([seed, STAGE_ID, index, purpose])`` with one
    ``purpose`` per group (identity, expression, pose, camera, lighting), so a value never
    depends on the shard layout nor on the config of another group.

    Parameters
    ----------
    model : FaceModel
    identity_pool : sequence of str or int
        Names of the textured identities (an int ``n`` means ``"0" .. str(n - 1)``).
    index : int
        Global image index.
    seed : int
    config : dict
        Resolved render config (:func:`stages.render.config.resolve_config`).

    Returns
    -------
    dict
        ``index``, ``identity`` (str), ``identity_coeffs`` (I,), ``expression`` (X,),
        ``expression_kind``, ``head_yaw/pitch/roll`` (deg), ``camera_distance`` (cm),
        ``focal_length`` (mm), ``camera_yaw/pitch`` (deg), ``hdri``, ``hdri_rotation`` (deg),
        ``hdri_strength``, ``render_seed`` (Cycles seed); with face framing also
        ``face_share`` (:func:`image_camera`).
    """
    pool = (
        [str(i) for i in range(identity_pool)]
        if isinstance(identity_pool, int)
        else list(identity_pool)
    )
    if not pool:
        raise ValueError("the textured identity pool is empty")
    out = {"index": int(index)}
    rng = _rng(seed, index, 0)
    out["identity"] = str(pool[int(rng.integers(len(pool)))])
    ic = config["identity_shape"]
    coeffs = rng.normal(0.0, float(ic["std"]), len(model.identity_names))
    clip = float(ic["clip"]) * max(float(ic["std"]), 1e-12)
    out["identity_coeffs"] = np.clip(coeffs, -clip, clip)
    out["expression"], out["expression_kind"] = sample_expression(
        model, _rng(seed, index, 1), config["expression"]
    )
    rng = _rng(seed, index, 2)
    for key in ("yaw", "pitch", "roll"):
        out[f"head_{key}"] = _uniform(rng, config["head_pose"][key])
    rng = _rng(seed, index, 3)
    cam = config["camera"]
    out["camera_distance"] = _uniform(rng, cam["distance"])
    out["focal_length"] = _uniform(rng, cam["focal_length"])
    out["camera_yaw"] = _uniform(rng, cam["yaw"])
    out["camera_pitch"] = _uniform(rng, cam["pitch"])
    if config["framing"]["mode"] == "face":  # its own stream: head framing draws as before
        out["face_share"] = _uniform(_rng(seed, index, 6), config["framing"]["face_share"])
    rng = _rng(seed, index, 4)
    light = config["lighting"]
    out["hdri"] = str(light["hdris"][int(rng.integers(len(light["hdris"])))])
    out["hdri_rotation"] = _uniform(rng, light["rotation"])
    out["hdri_strength"] = _uniform(rng, light["strength"])
    out["render_seed"] = int(_rng(seed, index, 5).integers(0, 2**31 - 1))
    return out


# ---------------------------------------------------------------------------------- camera
def look_at_camera(distance: float, yaw: float, pitch: float) -> np.ndarray:
    """(4, 4) Blender camera ``matrix_world`` looking at the world origin.

    The camera sits at ``distance`` on a sphere around the face centre, ``yaw`` degrees
    toward the subject's left and ``pitch`` degrees up (model frame), with the model's up
    axis up in the image. Blender cameras look along their local -z with +y up.
    """
    y, p = np.radians([yaw, pitch])
    d_model = np.array([np.sin(y) * np.cos(p), np.sin(p), np.cos(y) * np.cos(p)])
    pos = MODEL_TO_WORLD @ (distance * d_model)
    up = MODEL_TO_WORLD @ np.array([0.0, 1.0, 0.0])
    back = pos / np.linalg.norm(pos)  # camera local +z points away from the target
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, pos
    return m


def face_box_width(model, rest: np.ndarray, distance: float | None = None) -> float:
    """Width (model units) of the 68 landmarks of a neutral mesh seen from the front.

    With ``distance`` (from the face centre, model units) the width in perspective: the
    landmarks' x extent on the plane of the face centre as a camera at that distance projects
    it (landmarks behind the centre, such as the jaw's, look narrower); without, their x extent.
    """
    p = rest[model.landmarks] - head_centre(model, rest)
    if distance is None:
        return float(np.ptp(p[:, 0]))
    x = p[:, 0] * distance / (distance - p[:, 2])
    return float(np.ptp(x))


def framed_distance(model, rest: np.ndarray, share: float, lens: float) -> float:
    """Camera distance at which the neutral's landmarks span ``share`` of the frame width.

    ``lens`` is the focal length over the sensor width. The distance ``d`` solves
    ``lens * face_box_width(d) / d = share`` for a frontal camera aimed at the face centre
    (fixed-point iterations from the orthographic width; a few suffice, the perspective
    correction being a few percent).
    """
    d = lens * face_box_width(model, rest) / share
    for _ in range(8):
        d = lens * face_box_width(model, rest, d) / share
    return float(d)


def image_camera(model, rest: np.ndarray, params: dict, config: dict) -> dict:
    """Camera of one image, framed as ``config["framing"]`` says.

    ``head`` framing places the camera at the drawn ``camera_distance``; ``face`` framing at
    the distance where the landmarks of ``rest`` (the identity's neutral) span the drawn
    ``face_share`` of the frame width in a frontal view (:func:`framed_distance`). The pixel footprint on the skin at the face
    centre is ``distance / f_px`` (``f_px`` the focal length in pixels).

    Returns
    -------
    dict
        ``camera_distance`` (model units, cm), ``mm_per_pixel``, ``camera_matrix`` (4, 4)
        Blender camera, ``world_to_camera`` (4, 4) OpenCV, ``K`` (3, 3).
    """
    focal, sensor = params["focal_length"], config["camera"]["sensor_width"]
    distance = params["camera_distance"]
    if config["framing"]["mode"] == "face":
        distance = framed_distance(model, rest, params["face_share"], focal / sensor)
    cam = look_at_camera(distance, params["camera_yaw"], params["camera_pitch"])
    K = intrinsics(focal, sensor, config["resolution"])
    return {
        "camera_distance": float(distance),
        "mm_per_pixel": float(10.0 * distance / K[0, 0]),
        "camera_matrix": cam,
        "world_to_camera": world_to_camera(cam),
        "K": K,
    }


def framing_info(camera: dict) -> dict:
    """The framing of an :func:`image_camera` for an image's metadata: distance, footprint."""
    return {
        "camera_distance": camera["camera_distance"],
        "mm_per_pixel": round(camera["mm_per_pixel"], 4),
    }


def world_to_camera(camera_matrix: np.ndarray) -> np.ndarray:
    """(4, 4) world -> OpenCV camera (x right, y down, z forward) from a Blender matrix."""
    flip = np.diag([1.0, -1.0, -1.0])
    r = flip @ camera_matrix[:3, :3].T
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = -r @ camera_matrix[:3, 3]
    return out


def intrinsics(focal_length: float, sensor_width: float, resolution) -> np.ndarray:
    """(3, 3) pixel intrinsics of a Blender camera with horizontal sensor fit, square pixels."""
    w, h = resolution
    f = focal_length / sensor_width * w
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def project(points_world: np.ndarray, w2c: np.ndarray, K: np.ndarray):
    """Project world points to pixels.

    Parameters
    ----------
    points_world : (..., 3)
    w2c : (4, 4) world -> camera
    K : (3, 3)

    Returns
    -------
    uv : (..., 2) pixel coordinates (x right, y down)
    depth : (...,) camera-space z (distance along the view axis)
    cam : (..., 3) camera-space points
    """
    cam = points_world @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[..., 2]
    uv = cam[..., :2] / z[..., None] * K[[0, 1], [0, 1]] + K[:2, 2]
    return uv, z, cam


def head_centre(model, neutral: np.ndarray) -> np.ndarray:
    """(3,) model-space face centre of a neutral mesh: the mean of its face region."""
    face = model.regions["face"]
    return neutral[face].mean(axis=0) if face.any() else neutral.mean(axis=0)


def head_transform(model, neutral: np.ndarray, params: dict):
    """Rotation and centre that place a model-space mesh in the world.

    Parameters
    ----------
    model : FaceModel
    neutral : (V, 3) the identity's neutral vertices (model space)
    params : dict from :func:`sample_params`

    Returns
    -------
    rotation : (3, 3) model -> world rotation (``MODEL_TO_WORLD @ R_head``)
    centre : (3,) model-space face centre (mean of the face region of ``neutral``)
    """
    centre = head_centre(model, neutral)
    r = MODEL_TO_WORLD @ rotation_xyz(params["head_pitch"], params["head_yaw"], params["head_roll"])
    return r, centre


def image_meshes(model, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) model-space neutral and expression mesh of one image's sampled identity."""
    rest = model.vertices(identity=params["identity_coeffs"])
    deformed = model.vertices(identity=params["identity_coeffs"], expression=params["expression"])
    return rest, deformed


def image_geometry(model, params: dict, config: dict) -> dict:
    """Meshes and camera of one image from its sampled parameters.

    Returns
    -------
    dict
        ``rest`` (V, 3) the identity's neutral and ``deformed`` (V, 3) its expression (model
        space); ``world`` (V, 3) the deformed mesh in the world; and the camera of
        :func:`image_camera` (``camera_matrix``, ``world_to_camera``, ``K``,
        ``camera_distance``, ``mm_per_pixel``).
    """
    rest, deformed = image_meshes(model, params)
    rot, centre = head_transform(model, rest, params)
    return {
        "rest": rest,
        "deformed": deformed,
        "world": (deformed - centre) @ rot.T,
        **image_camera(model, rest, params, config),
    }
