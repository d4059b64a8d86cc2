"""Render one shard: validation, the per-image loop, ground truth and the shard's outputs.

Output layout (one folder per variant and shard, written atomically)::

    <out_dir>/<variant>/<shard>/
        000123.png               RGB render, 8-bit sRGB
        000123_depth.exr         (H, W) float, channel Z: camera-space depth z (cm, model
                                 units); 0 = background
        000123_normal.exr        (H, W, 3) half, channels N.X, N.Y, N.Z: unit normals in
                                 OpenCV camera space (x right, y down, z forward; facing the
                                 camera = negative z); 0 = background
        000123_seg.png           (H, W) uint8 classes (manifest.json "classes", from
                                 stages.render.config.SEGMENTATION_CLASSES; left/right are
                                 the subject's own)
        000123_landmarks.json    68 landmarks and eyelid polylines: pixel (x, y), depth,
                                 visibility; camera intrinsics K and world_to_camera
        000123_weights.npz       per-vertex compression / expansion (V,) and their image
                                 (H, W, 2) as rendered (an AOV of the interpolated weights)
        metadata.csv             one row per image: every sampled parameter
        contact_sheet.png        thumbnails of the shard's renders
        manifest.json            classes, conventions, variant, config, model

The depth and normal EXRs are data, not colour: their channel names carry no colour space
(:data:`DEPTH_EXR`, :data:`NORMAL_EXR`) and their headers hold string attributes
``tw:units`` and ``tw:convention``. Readers take the channels by index, in the order above.

Image indices of shard ``k`` are ``k * images_per_shard + (0 .. images_per_shard - 1)``; every
draw depends on ``(seed, index)`` only, so outputs do not depend on how many shards run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import time

import numpy as np

from stages.errors import InputError
from stages.render.config import (
    SEGMENTATION_CLASSES,
    SEGMENTATION_IDS,
    SIDED_CLASSES,
    TEXTURE_KINDS,
    VARIANTS,
    available_hdris,
    check_variants,
    resolve_config,
)
from stages.render.sampling import image_geometry, project, sample_params

EYELIDS = ("upper_L", "lower_L", "upper_R", "lower_R")

#: Camera convention of every geometric output (manifest, EXR headers).
CAMERA_CONVENTION = "OpenCV camera space: x right, y down, z forward"
#: :func:`stages.imageio.write_image` header of ``_depth.exr``.
DEPTH_EXR = {
    "channels": ("Z",),
    "attributes": {
        "tw:units": "cm (model units)",
        "tw:convention": f"camera-space depth z; {CAMERA_CONVENTION}; 0 = background",
    },
}
#: :func:`stages.imageio.write_image` header of ``_normal.exr``.
NORMAL_EXR = {
    "channels": ("N.X", "N.Y", "N.Z"),
    "attributes": {
        "tw:units": "unit vector",
        "tw:convention": f"{CAMERA_CONVENTION}; facing the camera = negative z; 0 = background",
    },
}


# ---------------------------------------------------------------------------- validation
def _expand_textures(identity: str, maps, tiles) -> dict:
    """``kind -> {tile: path}`` from a mapping by tile or a ``<UDIM>`` path pattern."""
    out = {}
    for kind in TEXTURE_KINDS:
        if kind not in maps:
            raise InputError(
                f"textures of identity {identity!r} lack {kind!r}; need: {', '.join(TEXTURE_KINDS)}"
            )
        value = maps[kind]
        if isinstance(value, (str, os.PathLike)):
            value = {t: os.fspath(value).replace("<UDIM>", str(t)) for t in tiles}
        by_tile = {int(t): os.fspath(p) for t, p in dict(value).items()}
        missing = [t for t in tiles if t not in by_tile]
        if missing:
            raise InputError(
                f"textures of identity {identity!r}: {kind} has no file for UDIM tile(s) {missing}"
            )
        out[kind] = {t: by_tile[t] for t in tiles}
    return out


def _header(path: str):
    import OpenImageIO as oiio

    if not os.path.isfile(path):
        raise InputError("texture file does not exist", path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise InputError(f"cannot open texture: {oiio.geterror()}", path)
    spec = inp.spec()
    inp.close()
    return spec.width, spec.height, spec.nchannels


def check_textures(identity_textures: dict, tiles) -> dict:
    """Validate every texture file (exists, readable, channels, same size per tile).

    Returns
    -------
    dict identity -> kind -> tile -> path
    """
    if not identity_textures:
        raise InputError("no textured identities given (identity_textures is empty)")
    out = {}
    for identity, maps in identity_textures.items():
        maps = _expand_textures(str(identity), maps, tiles)
        for t in tiles:
            sizes = {}
            for kind in TEXTURE_KINDS:
                path = maps[kind][t]
                w, h, c = _header(path)
                want = (1,) if kind.endswith("displacement") else (3, 4)
                if c not in want:
                    raise InputError(
                        f"{kind} texture must have {' or '.join(map(str, want))} channel(s), "
                        f"found {c}",
                        path,
                    )
                sizes[path] = (w, h)
            if len(set(sizes.values())) > 1:
                first = next(iter(sizes.values()))
                bad = next(p for p, s in sizes.items() if s != first)
                raise InputError(
                    f"texture size {sizes[bad]} differs from {first} of the other maps of "
                    f"identity {identity!r} in tile {t}",
                    bad,
                )
        out[str(identity)] = maps
    return out


# ---------------------------------------------------------------------------- geometry
def subject_left(model) -> np.ndarray:
    """(F,) bool: the face lies on the subject's left of the face's midplane.

    The midplane bisects the two eye centres (iBUG landmarks 42-47: the subject's left eye,
    36-41: the right) of the neutral template; a face's side is that of its centroid there, so
    it does not change with an expression.
    """
    from stages.facemodel.regions import LEFT_EYE, RIGHT_EYE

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
    from stages.render.blender_styles import other_material_style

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
    from stages.render.blender_styles import is_clear, other_material_style
    from stages.render.eyes import eye_shading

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
    from stages.render import blender
    from stages.render.eyes import eye_shading

    keep, indices, offsets, corner_uvs = kept_topology(model, cfg["hidden_materials"])
    eyes = eye_shading(model)
    return blender.Scene(
        (indices, offsets),
        corner_uvs,
        model.n_vertices,
        model.face_materials[keep],
        scene_materials(model, eyes),
        face_classes(model, keep),
        cfg,
        vertex_attributes={"eye_angle": eyes.angle},
        log=log,
    )


def image_truth(model, world_vertices, w2c, K, visible_fn, camera_position):
    """Projected landmarks and eyelids with depth and visibility (for one image)."""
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


def camera_normals(normal_world: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """(H, W, 3) world normals -> unit OpenCV camera-space normals (0 where no surface)."""
    n = normal_world @ w2c[:3, :3].T
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(norm > 1e-6, n / np.maximum(norm, 1e-6), 0.0).astype(np.float32)


def srgb8(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear render -> uint8 sRGB (clipped to [0, 1], rounded)."""
    from stages.imageio import linear_to_srgb

    return (linear_to_srgb(np.clip(rgb, 0.0, 1.0)) * 255 + 0.5).astype(np.uint8)


def segmentation(onehot: np.ndarray) -> np.ndarray:
    """(H, W, K) class coverage (K >= the number of classes) -> (H, W) uint8 class.

    The class of largest coverage; 0 (background) where the classes cover less than half.
    """
    cls = onehot.argmax(axis=-1)
    return np.where(onehot.sum(axis=-1) >= 0.5, cls, 0).astype(np.uint8)


def contact_sheet(images: list, columns: int, thumb: int = 128) -> np.ndarray:
    """Grid of (H, W, 3) uint8 thumbnails."""
    import cv2

    if not images:
        return np.zeros((thumb, thumb, 3), np.uint8)
    h, w = images[0].shape[:2]
    s = min(1.0, thumb / max(h, w))
    th, tw = max(1, round(h * s)), max(1, round(w * s))
    tiles = [cv2.resize(im, (tw, th), interpolation=cv2.INTER_AREA) for im in images]
    cols = max(1, min(int(columns), len(tiles)))
    rows = -(-len(tiles) // cols)
    sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
    for k, t in enumerate(tiles):  # one paste per image
        r, c = divmod(k, cols)
        sheet[r * th : (r + 1) * th, c * tw : (c + 1) * tw] = t
    return sheet


# ---------------------------------------------------------------------------- staging
def stage_udim(maps: dict, folder: str) -> dict:
    """Symlink (or copy) one identity's maps as ``<kind>.<tile>.exr``; kind -> first tile path."""
    os.makedirs(folder, exist_ok=True)
    out = {}
    for kind, by_tile in maps.items():
        for t, path in by_tile.items():
            dst = os.path.join(folder, f"{kind}.{t}.exr")
            if not os.path.lexists(dst):
                try:
                    os.symlink(os.path.abspath(path), dst)
                except OSError:
                    shutil.copyfile(path, dst)
        out[kind] = os.path.join(folder, f"{kind}.{min(by_tile)}.exr")
    return out


def remove_stale_partials(out_dir, shard_name: str, variants) -> list:
    """Remove what a killed render of this shard left: partial and old shard folders, staging.

    ``<variant>/.<shard>.partial-<pid>``, ``<variant>/<shard>.old-<pid>`` and
    ``.textures-<shard>-<pid>`` of any process id (one job renders a shard at a time). Returns
    the removed paths.
    """
    out_dir = os.fspath(out_dir)
    wanted = [(out_dir, f".textures-{shard_name}-")]
    wanted += [(os.path.join(out_dir, v), f".{shard_name}.partial-") for v in variants]
    wanted += [(os.path.join(out_dir, v), f"{shard_name}.old-") for v in variants]
    removed = []
    for folder, prefix in wanted:
        if not os.path.isdir(folder):
            continue
        for name in os.listdir(folder):
            if name.startswith(prefix) and name[len(prefix) :].isdigit():
                path = os.path.join(folder, name)
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
    return removed


def read_rgb(folder: str, stem: str) -> np.ndarray:
    """(H, W, 3) uint8: an image's render as written (``<stem>.png``)."""
    from stages.imageio import read_image

    rgb = read_image(os.path.join(folder, f"{stem}{IMAGE_SUFFIXES['image']}"), channels=3)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def read_truth(folder: str, stem: str) -> dict:
    """An image's ground truth as written (``<stem>_landmarks.json``)."""
    with open(os.path.join(folder, f"{stem}{IMAGE_SUFFIXES['landmarks']}"), encoding="utf-8") as fh:
        return json.load(fh)


def reuse_intact(reuse: dict, folders: dict, stems) -> dict:
    """Link the intact image files of an earlier render into the new shard folders.

    Parameters
    ----------
    reuse : dict
        variant -> ``(folder, {file name: sha256})``: an earlier render of the shard and what
        was written there (:func:`stages.records.salvaged`).
    folders : dict
        variant -> the new (partial) shard folder.
    stems : sequence of str
        The shard's image stems.

    Returns
    -------
    dict
        variant -> the stems whose every file (:data:`IMAGE_SUFFIXES`) has its written sha256
        and was linked (or copied) into the new folder; an image with any damaged or missing
        file is left out (rendered again).
    """
    from stages.records import sha256

    kept = {}
    for v, (old, written) in reuse.items():
        if v not in folders:
            continue
        kept[v] = set()
        for stem in stems:
            names = [stem + suffix for suffix in IMAGE_SUFFIXES.values()]
            intact = all(
                n in written
                and os.path.isfile(os.path.join(old, n))
                and sha256(os.path.join(old, n)) == written[n]
                for n in names
            )
            if not intact:
                continue
            for n in names:
                try:
                    os.link(os.path.join(old, n), os.path.join(folders[v], n))
                except OSError:
                    shutil.copy2(os.path.join(old, n), os.path.join(folders[v], n))
            kept[v].add(stem)
    return kept


def replace_dir(tmp: str, final: str) -> None:
    old = None
    if os.path.exists(final):
        old = f"{final}.old-{os.getpid()}"
        os.replace(final, old)
    os.replace(tmp, final)
    if old:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------- per-image loop
#: What :func:`render_images` can write of every image and variant (see the module docstring).
IMAGE_OUTPUTS = ("image", "depth", "normal", "segmentation", "landmarks", "weights")
#: The file name suffix of each of :data:`IMAGE_OUTPUTS` (after the image's stem).
IMAGE_SUFFIXES = {
    "image": ".png",
    "depth": "_depth.exr",
    "normal": "_normal.exr",
    "segmentation": "_seg.png",
    "landmarks": "_landmarks.json",
    "weights": "_weights.npz",
}


@dataclasses.dataclass
class ImageSpec:
    """One prepared image for :func:`render_images`: mesh, camera, world and textures.

    Attributes
    ----------
    stem : str
        File name stem of the image's outputs (``"000123"``).
    texture_key : hashable
        Consecutive images with equal keys share their textures (loaded once).
    textures : dict
        kind -> {tile: path} (:func:`check_textures` of one identity).
    stage_dir : str
        Folder that :func:`stage_udim` links the textures into.
    world : (V, 3) float
        World-space vertices.
    compression, expansion : (V,) float
        Per-vertex wrinkle weights of the tension blend.
    camera_matrix : (4, 4) float
        Blender camera-to-world matrix.
    world_to_camera : (4, 4) float
        OpenCV world-to-camera matrix.
    K : (3, 3) float
        Camera intrinsics (pixels).
    focal_length : float
        Lens focal length (mm).
    hdri : str
        World HDRI file.
    hdri_rotation, hdri_strength : float
        World rotation (degrees) and strength.
    render_seed : int
        Cycles seed.
    info : dict
        The caller's own description of the image (its sampled parameters), handed back
        with the image's ground truth.
    """

    stem: str
    texture_key: object
    textures: dict
    stage_dir: str
    world: np.ndarray
    compression: np.ndarray
    expansion: np.ndarray
    camera_matrix: np.ndarray
    world_to_camera: np.ndarray
    K: np.ndarray
    focal_length: float
    hdri: str
    hdri_rotation: float
    hdri_strength: float
    render_seed: int
    info: dict


def render_images(
    scene,
    model,
    specs,
    folders: dict,
    *,
    outputs=IMAGE_OUTPUTS,
    describe,
    progress=print,
    kept=None,
) -> dict:
    """Render prepared images in every variant and write their outputs.

    Per image: the textures (when the spec's ``texture_key`` changes), mesh, camera, world and
    seed are set, the ground truth is projected (:func:`image_truth`), then every variant is
    rendered into its folder and reported by one progress line.

    Parameters
    ----------
    scene : stages.render.blender.Scene
        :func:`build_scene` of ``model``.
    model : FaceModel
    specs : iterable of ImageSpec
        Consumed one at a time (a generator keeps one image's geometry in memory).
    folders : dict
        variant (keys of :data:`~stages.render.config.VARIANTS`) -> output folder, in render
        order.
    outputs : sequence of str
        Which of :data:`IMAGE_OUTPUTS` to write: ``image`` (``<stem>.png``), ``depth``,
        ``normal``, ``segmentation`` (``_seg.png``), ``landmarks`` (``_landmarks.json``) and
        ``weights`` (``_weights.npz``).
    describe : callable
        ``describe(k, spec, variant, seconds) -> str``: the progress line of the ``k``-th
        image (0-based) in ``variant``, rendered and written in ``seconds``.
    progress : callable
    kept : dict, optional
        variant -> stems whose files are already in the variant's folder (reused from an
        earlier render: :func:`reuse_intact`); those are read back, not rendered. An image
        kept in every variant is not set up in the scene at all.

    Returns
    -------
    dict
        ``images``: per image, ``{"stem", "info", "truth"}`` (``truth`` as written to
        ``_landmarks.json``); ``rgb``: variant -> the (H, W, 3) uint8 renders; ``seconds``:
        per image and variant rendered.
    """
    images, rgbs, seconds = [], {v: [] for v in folders}, []
    kept = kept or {}
    current, loaded = None, False
    for k, spec in enumerate(specs):  # per-image loop
        todo = [v for v in folders if spec.stem not in kept.get(v, ())]
        if not todo:  # every variant reused
            truth = read_truth(folders[next(iter(folders))], spec.stem)
            images.append({"stem": spec.stem, "info": spec.info, "truth": truth})
            for v, folder in folders.items():
                rgbs[v].append(read_rgb(folder, spec.stem))
            continue
        if not loaded or spec.texture_key != current:
            scene.release_images()
            scene.set_textures(stage_udim(spec.textures, spec.stage_dir))
            current, loaded = spec.texture_key, True
        scene.set_mesh(spec.world, spec.compression, spec.expansion)
        scene.set_camera(spec.camera_matrix, spec.focal_length)
        scene.set_world(spec.hdri, spec.hdri_rotation, spec.hdri_strength)
        scene.set_seed(spec.render_seed)
        cam_position = spec.camera_matrix[:3, 3]
        truth = image_truth(
            model, spec.world, spec.world_to_camera, spec.K, scene.visible, cam_position
        )
        images.append({"stem": spec.stem, "info": spec.info, "truth": truth})
        for v, folder in folders.items():
            if v not in todo:
                rgbs[v].append(read_rgb(folder, spec.stem))
                continue
            t0 = time.perf_counter()
            scene.set_variant(*VARIANTS[v])
            rgb = _write_render(scene.render(), spec, truth, folder, outputs)
            rgbs[v].append(rgb)
            dt = time.perf_counter() - t0
            seconds.append(dt)
            progress(describe(k, spec, v, dt))
    return {"images": images, "rgb": rgbs, "seconds": seconds}


def _write_render(out: dict, spec: ImageSpec, truth: dict, folder: str, outputs) -> np.ndarray:
    """Write the ``outputs`` of one render (the passes of :meth:`Scene.render`); its uint8 sRGB."""
    from stages.imageio import write_image
    from stages.io import write_text

    path = os.path.join(folder, spec.stem)
    rgb = srgb8(out["rgb"])
    if "image" in outputs:
        write_image(f"{path}.png", rgb / 255.0)
    if "depth" in outputs:
        depth = np.where(out["depth"] < 1e9, out["depth"], 0.0)
        write_image(f"{path}_depth.exr", depth, dtype="float", **DEPTH_EXR)
    if "normal" in outputs:
        normals = camera_normals(out["normal"], spec.world_to_camera)
        write_image(f"{path}_normal.exr", normals, **NORMAL_EXR)
    if "segmentation" in outputs:
        write_image(f"{path}_seg.png", segmentation(out["seg"]) / 255.0)
    if "landmarks" in outputs:
        write_text(f"{path}_landmarks.json", json.dumps(truth))
    if "weights" in outputs:
        with open(f"{path}_weights.npz", "wb") as fh:
            np.savez_compressed(
                fh,
                compression=spec.compression.astype(np.float32),
                expansion=spec.expansion.astype(np.float32),
                image=out["weights"].astype(np.float16),
            )
    return rgb


# ---------------------------------------------------------------------------- entry point
def _check_shard_numbers(shard, n_shards, images_per_shard) -> None:
    """InputError unless ``0 <= shard < n_shards``, ``n_shards >= 1``, ``images_per_shard >= 0``."""
    for name, value in (("n_shards", n_shards), ("images_per_shard", images_per_shard)):
        if int(value) != value or int(value) < (1 if name == "n_shards" else 0):
            raise InputError(f"render {name} must be a positive integer, got {value!r}")
    if not (0 <= int(shard) < int(n_shards)):
        raise InputError(f"render shard {shard!r} is outside 0..{int(n_shards) - 1}")


def _partial_dirs(out_dir: str, shard_name: str, variants) -> dict:
    """Fresh ``<out_dir>/<variant>/.<shard>.partial-<pid>`` folders (stale ones of killed
    runs removed first): the shard is written there and moved into place when complete."""
    remove_stale_partials(out_dir, shard_name, variants)
    tmp_dirs = {}
    for v in variants:
        parent = os.path.join(out_dir, v)
        os.makedirs(parent, exist_ok=True)
        tmp_dirs[v] = os.path.join(parent, f".{shard_name}.partial-{os.getpid()}")
        shutil.rmtree(tmp_dirs[v], ignore_errors=True)
        os.makedirs(tmp_dirs[v])
    return tmp_dirs


def render_shard(
    model_path,
    identity_textures: dict,
    out_dir,
    *,
    shard: int,
    n_shards: int,
    images_per_shard: int,
    variants=("base", "albedo_only", "displacement_only", "full"),
    seed: int = 0,
    config: dict | None = None,
    model=None,
    shard_name: str | None = None,
    reuse: dict | None = None,
    progress=print,
) -> dict:
    """Render shard ``shard`` of ``n_shards`` for every variant.

    Parameters
    ----------
    model_path : path
        ``face_model.npz`` (:func:`stages.facemodel.load`).
    identity_textures : dict
        identity -> kind -> (tile -> path, or a path with ``<UDIM>``), kinds
        :data:`~stages.render.config.TEXTURE_KINDS`.
    out_dir : path
        ``results/renders``; writes ``<out_dir>/<variant>/<shard>/``.
    shard, n_shards, images_per_shard : int
        Shard ``shard`` (0-based) renders image indices ``shard * images_per_shard + i``.
    shard_name : str, optional
        Folder name of the shard (default ``str(shard)``; Snakemake's scatter items are
        named ``1-of-4`` and so on). Every log line names the shard by it, or, when it is not
        given, by the scatter item's form ``<shard + 1>-of-<n_shards>``.
    variants : sequence of str
        Subset of ``base``, ``albedo_only``, ``displacement_only``, ``full``.
    seed : int
    config : dict
        The ``render`` config section (:data:`~stages.render.config.DEFAULTS`).
    model : FaceModel, optional
        Already loaded model (skips reading ``model_path``; tests).
    reuse : dict, optional
        variant -> ``(folder, {file name: sha256})``: an earlier render of this shard with the
        same inputs, moved aside when a file of it was found damaged
        (:func:`stages.records.salvaged`). Its images whose files all have their written sha256
        are kept (:func:`reuse_intact`), the others rendered again; the folders are removed
        once the shard is written.
    progress : callable
        Receives the log lines: the scene's device, then one line per image and variant with
        its seconds, the mean so far and the time left (renders left times that mean).

    Returns
    -------
    dict
        ``dirs`` (variant -> folder), ``seconds`` (per image and variant), ``setup_seconds``,
        ``indices``, ``device`` (what Cycles renders on, :attr:`Scene.device`).

    Raises
    ------
    InputError
        Before anything renders: unknown variant, bad config (resolution <= 0, unknown HDRI,
        unknown key), bad shard numbers, missing or malformed texture, a model without UVs.
    """
    t_start = time.perf_counter()
    variants = check_variants(variants)
    cfg = resolve_config(config)
    _check_shard_numbers(shard, n_shards, images_per_shard)
    model = _shard_model(model_path, model)
    textures = check_textures(identity_textures, model.skin_tiles)
    pool = sorted(textures)
    hdri_paths = available_hdris()
    out_dir = os.fspath(out_dir)
    label = f"{int(shard) + 1}-of-{int(n_shards)}" if shard_name is None else str(shard_name)
    shard_name = str(int(shard)) if shard_name is None else str(shard_name)
    tmp_dirs = _partial_dirs(out_dir, shard_name, variants)
    log = _shard_log(progress, label)
    kept = _keep_intact(reuse, tmp_dirs, int(shard), int(images_per_shard), log)
    stage = os.path.join(out_dir, f".textures-{shard_name}-{os.getpid()}")
    scene = None
    try:
        scene = build_scene(model, cfg, log=log)  # bpy loads here: validation passed
        setup = time.perf_counter() - t_start
        log(
            f"scene built in {setup:.2f} s ({model.name} model, {len(variants)} variant(s) of "
            f"{int(images_per_shard)} images, device {scene.device})"
        )
        result = _render_images(
            model,
            cfg,
            scene,
            textures,
            pool,
            hdri_paths,
            variants,
            tmp_dirs,
            stage,
            int(shard),
            int(images_per_shard),
            int(seed),
            progress,
            label,
            kept,
        )
        for v in variants:
            replace_dir(tmp_dirs[v], os.path.join(out_dir, v, shard_name))
        for old, _ in (reuse or {}).values():
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if scene is not None:
            scene.close()
        shutil.rmtree(stage, ignore_errors=True)
        for d in tmp_dirs.values():
            shutil.rmtree(d, ignore_errors=True)
    result["setup_seconds"] = setup
    result["device"] = scene.device
    result["dirs"] = {v: os.path.join(out_dir, v, shard_name) for v in variants}
    return result


def _shard_model(model_path, model):
    """The face model (``model``, else loaded from ``model_path``); InputError without UVs."""
    if model is None:
        from stages.facemodel import load

        model = load(model_path)
    if len(model.uvs) == 0 or len(model.uv_faces.indices) == 0:
        raise InputError("face model has no UVs; textures cannot be mapped", model_path)
    return model


def _keep_intact(reuse, tmp_dirs, shard: int, n_images: int, log) -> dict:
    """:func:`reuse_intact` of the shard's images (``{}`` without ``reuse``), with a log line."""
    if not reuse:
        return {}
    stems = [f"{shard * n_images + k:06d}" for k in range(n_images)]
    kept = reuse_intact(reuse, tmp_dirs, stems)
    total = len(stems) * len(tmp_dirs)
    log(f"{sum(map(len, kept.values()))} of {total} renders kept from the earlier render")
    return kept


def _shard_log(progress, label: str):
    """``progress`` with ``render shard <label>: `` after a message's ``warning: `` if any."""
    warn = "warning: "

    def log(message: str) -> None:
        if message.startswith(warn):
            progress(f"{warn}render shard {label}: {message[len(warn) :]}")
        else:
            progress(f"render shard {label}: {message}")

    return log


def _shard_specs(model, cfg, textures, pool, hdri_paths, tparams, graph, stage, indices, seed):
    """:class:`ImageSpec` of every image index of a shard, prepared one at a time."""
    from stages.tension import tension_weights

    for index in indices:
        p = sample_params(model, pool, index, seed, cfg)
        g = image_geometry(model, p, cfg)
        _, comp, expa = tension_weights(g["rest"], g["deformed"][None], model.edges, tparams, graph)
        yield ImageSpec(
            stem=f"{index:06d}",
            texture_key=p["identity"],
            textures=textures[p["identity"]],
            stage_dir=os.path.join(stage, p["identity"]),
            world=g["world"],
            compression=np.ascontiguousarray(comp[0]),
            expansion=np.ascontiguousarray(expa[0]),
            camera_matrix=g["camera_matrix"],
            world_to_camera=g["world_to_camera"],
            K=g["K"],
            focal_length=p["focal_length"],
            hdri=hdri_paths[p["hdri"]],
            hdri_rotation=p["hdri_rotation"],
            hdri_strength=p["hdri_strength"],
            render_seed=p["render_seed"],
            info=p,
        )


def _render_images(
    model,
    cfg,
    scene,
    textures,
    pool,
    hdri_paths,
    variants,
    tmp_dirs,
    stage,
    shard,
    n_images,
    seed,
    progress,
    label,
    kept,
):
    """Render a shard's images into ``tmp_dirs`` and write its tables, sheets and manifests.

    ``kept``: variant -> stems already in ``tmp_dirs`` (:func:`reuse_intact`), not rendered.
    """
    from stages.tension import TensionParams, VertexGraph

    tparams = TensionParams.from_dict(cfg["tension"])
    graph = VertexGraph(model.edges, model.n_vertices)
    indices = [shard * n_images + k for k in range(n_images)]
    specs = _shard_specs(
        model, cfg, textures, pool, hdri_paths, tparams, graph, stage, indices, seed
    )
    eta = RenderClock(n_images * len(variants) - sum(map(len, kept.values())))

    def describe(k, spec, variant, seconds):
        p = spec.info
        return (
            f"render shard {label}: image {k + 1}/{n_images} {variant} (index {p['index']}, "
            f"{p['identity']}, {p['expression_kind']}) {eta.tick(seconds)}"
        )

    done = render_images(
        scene, model, specs, tmp_dirs, describe=describe, progress=progress, kept=kept
    )
    n, wall = len(done["seconds"]), time.perf_counter() - eta.start
    progress(
        f"render shard {label}: {n} renders in {wall:.1f} s ({wall / max(n, 1):.2f} s each, "
        f"{sum(done['seconds']):.1f} s of it rendering and writing)"
    )
    rows = [(im["stem"], _metadata_row(model, im["info"], im["truth"])) for im in done["images"]]
    for v in variants:
        table = [{"variant": v, "image": f"{stem}.png", **row} for stem, row in rows]
        _write_shard_tables(
            model, cfg, v, tmp_dirs[v], table, done["rgb"][v], shard, indices, seed, scene.device
        )
    return {"seconds": done["seconds"], "indices": indices}


def clock(seconds: float) -> str:
    """``h:mm:ss`` of a duration (rounded to the second)."""
    s = round(max(float(seconds), 0.0))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class RenderClock:
    """Time per render, the mean so far and the time left of ``total`` renders (log lines).

    The mean is the wall time since ``start`` per render done, so it includes each image's
    preparation (mesh, tension weights, ground truth, textures) as well as its renders; the
    time left is the renders left times that mean.
    """

    def __init__(self, total: int, start: float | None = None):
        self.total = int(total)
        self.done = 0
        self.start = time.perf_counter() if start is None else float(start)

    def tick(self, seconds: float, now: float | None = None) -> str:
        """Count one render of ``seconds``; ``"2.31 s (mean 2.40 s, ETA 0:01:07)"``."""
        now = time.perf_counter() if now is None else float(now)
        self.done += 1
        mean = (now - self.start) / self.done
        left = max(self.total - self.done, 0)
        return f"{seconds:.2f} s (mean {mean:.2f} s, ETA {clock(left * mean)})"


def _write_shard_tables(
    model, cfg, variant, folder, rows, sheet, shard, indices, seed, device
) -> None:
    """``metadata.csv``, ``contact_sheet.png`` and ``manifest.json`` of one variant's folder."""
    import pandas as pd

    from stages.imageio import write_image
    from stages.io import write_text

    table = pd.DataFrame(rows)
    with contextlib.ExitStack():
        table.to_csv(os.path.join(folder, "metadata.csv"), index=False)
    write_image(
        os.path.join(folder, "contact_sheet.png"),
        contact_sheet(sheet, cfg["contact_sheet_columns"]) / 255.0,
    )
    manifest = {
        "variant": variant,
        "shard": shard,
        "indices": indices,
        "seed": seed,
        "model": model.name,
        "classes": {str(k): n for k, n in SEGMENTATION_CLASSES.items()},
        "class_sides": "left_* and right_* are the subject's own left and right (the "
        "subject's left eye is on the image's right in a frontal view)",
        "camera_convention": "OpenCV: x right, y down, z forward; pixel (0,0) is the "
        "top-left corner of the top-left pixel",
        "depth": "channel Z: camera-space z in model units (cm); 0 = background",
        "normal": "channels N.X, N.Y, N.Z: unit normals in camera space (OpenCV axes), "
        "facing the camera = negative z; 0 = background",
        "device": device,
        # the scene settings; not the thread count, which follows --cores and must not
        # change the outputs (same config, same bytes at any core count)
        "config": {k: val for k, val in cfg.items() if k != "threads"},
    }
    write_text(os.path.join(folder, "manifest.json"), json.dumps(manifest, indent=1))


def _metadata_row(model, p: dict, truth: dict) -> dict:
    row = {
        k: v
        for k, v in p.items()
        if k not in ("identity_coeffs", "expression") and not isinstance(v, np.ndarray)
    }
    row["landmarks_visible"] = int(np.sum(truth["landmarks_visible"]))
    for name, a in zip(model.identity_names, p["identity_coeffs"], strict=True):
        row[f"id.{name}"] = float(a)
    for name, w in zip(model.expression_names, p["expression"], strict=True):
        row[f"expr.{name}"] = float(w)
    return row
