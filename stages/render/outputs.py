"""The files a render job writes: per-image passes and the folder's tables (no bpy).

Per image (:func:`write_render`): the 8-bit sRGB render, depth and normal EXRs, the
segmentation, the ground truth and the wrinkle weights, named by :data:`IMAGE_SUFFIXES`. Per
folder (:func:`write_tables`): ``metadata.csv``, ``contact_sheet.png`` and ``manifest.json``.

The depth and normal EXRs are data, not colour: their channel names carry no colour space
(:data:`DEPTH_EXR`, :data:`NORMAL_EXR`) and their headers hold string attributes
``tw:units`` and ``tw:convention``. Readers take the channels by index.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pandas as pd

from stages.imageio import linear_to_srgb, write_image
from stages.io import write_text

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

#: What :func:`stages.render.images.render_images` can write of every image and variant.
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


def camera_normals(normal_world: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """(H, W, 3) world normals -> unit OpenCV camera-space normals (0 where no surface)."""
    n = normal_world @ w2c[:3, :3].T
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(norm > 1e-6, n / np.maximum(norm, 1e-6), 0.0).astype(np.float32)


def srgb8(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear render -> uint8 sRGB (clipped to [0, 1], rounded)."""
    return (linear_to_srgb(np.clip(rgb, 0.0, 1.0)) * 255 + 0.5).astype(np.uint8)


def segmentation(onehot: np.ndarray) -> np.ndarray:
    """(H, W, K) class coverage (K >= the number of classes) -> (H, W) uint8 class.

    The class of largest coverage; 0 (background) where the classes cover less than half.
    """
    cls = onehot.argmax(axis=-1)
    return np.where(onehot.sum(axis=-1) >= 0.5, cls, 0).astype(np.uint8)


def contact_sheet(images: list, columns: int, thumb: int = 128) -> np.ndarray:
    """Grid of (H, W, 3) uint8 thumbnails."""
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


def write_render(out: dict, spec, truth: dict, folder: str, outputs) -> np.ndarray:
    """Write the ``outputs`` of one render; its uint8 sRGB.

    Parameters
    ----------
    out : dict
        The passes of :meth:`stages.render.blender.Scene.render`.
    spec : stages.render.images.ImageSpec
        The image (its stem, camera and per-vertex weights).
    truth : dict
        :func:`stages.render.truth.image_truth` of the image.
    folder : str
    outputs : sequence of str
        Which of :data:`IMAGE_OUTPUTS` to write.
    """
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


def write_tables(folder, rows: list, sheet: list, columns: int, manifest: dict) -> None:
    """``metadata.csv`` (one row per image), ``contact_sheet.png`` and ``manifest.json``.

    Parameters
    ----------
    folder : path
    rows : list of dict
        The table, one dict per image.
    sheet : list of (H, W, 3) uint8
        The renders of the contact sheet (:func:`contact_sheet`), in order.
    columns : int
        Columns of the contact sheet.
    manifest : dict
        Written as JSON (indent 1).
    """
    folder = os.fspath(folder)
    pd.DataFrame(rows).to_csv(os.path.join(folder, "metadata.csv"), index=False)
    write_image(os.path.join(folder, "contact_sheet.png"), contact_sheet(sheet, columns) / 255.0)
    write_text(os.path.join(folder, "manifest.json"), json.dumps(manifest, indent=1))
