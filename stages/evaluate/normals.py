"""Surface normals from images: a small U-Net per render variant (the paper's Sec. 4.2).

Each render variant's training shards give (image, camera-space normal) pairs; a U-Net learns
the map with a cosine loss over face pixels; every trained model is then tested on the
held-out shards of every variant and on the real-analog set, whose normals come from the true
meshes with their true displacement and so hold the true wrinkles.

Data
----
Per image of a shard folder: ``NNNNNN.png`` (the input, sRGB), ``NNNNNN_normal.exr``
(camera-space unit normals, OpenCV axes: x right, y down, z forward), ``NNNNNN_seg.png``
(classes of the shard manifest), ``NNNNNN_weights.npz`` (``image``: per-pixel compression
and expansion weight) and ``NNNNNN_landmarks.json`` (the face box). The crop is a square
around the 68 landmarks, ``margin`` (default 1.6) times their larger side and raised by 15 %
of its side so the forehead is in it, resampled to ``crop_size`` pixels (a similarity without
rotation, so the normals keep their camera-space values). A crop that shrinks the render
averages each crop pixel's footprint (:func:`stages.evaluate.model.warp_crop`), the image and
the normals alike (the normals are renormalised after it), so folds finer than a crop pixel
blur instead of aliasing.

Pixels
------
* **Face pixels**: the skin, brows and lips classes of the segmentation (not the eyes, the
  mouth interior, hair or background).
* **Wrinkle pixels**: face pixels whose rendered compression weight is at least
  :data:`WRINKLE_WEIGHT` (0.3): where the mesh is compressed enough for the wrinkle maps to
  show. The same pixels in every variant's render of an image (the weights do not depend on
  the variant).

Metrics (per image, then averaged over images): mean angular error in degrees and the share
of pixels within 11.25, 22.5 and 30 degrees (the thresholds of the normal-estimation
literature, e.g. Eigen and Fergus 2015), over face pixels and over wrinkle pixels.

Training is deterministic on the CPU (:func:`stages.evaluate.train.set_determinism`): the same
config gives byte-identical checkpoints.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torch import nn

from stages.errors import InputError
from stages.evaluate.model import read_payload, warp_crop, write_payload
from stages.evaluate.train import Schedule, run_epochs, set_determinism
from stages.imageio import read_image
from stages.schema import defaults

__all__ = [
    "UNet",
    "angular_error",
    "normal_metrics",
    "load_normal_set",
    "train_normals",
    "evaluate_normals",
    "save_normals_checkpoint",
    "load_normals_checkpoint",
    "FACE_CLASSES",
    "WRINKLE_WEIGHT",
    "THRESHOLDS",
]

#: Checkpoint format tag.
FORMAT = "tension-wrinkles/normals-unet/1"
#: Segmentation classes that count as face pixels (skin, brows, lips).
FACE_CLASSES = (1, 2, 3, 6)  # skin, left_brow, right_brow, lips (stages.render.config)
#: Compression weight from which a face pixel is a wrinkle pixel.
WRINKLE_WEIGHT = 0.3
#: Angular thresholds (degrees) of the "within" shares.
THRESHOLDS = (11.25, 22.5, 30.0)
#: Defaults of ``evaluate.normals`` (the config schema is their one source).
DEFAULTS = defaults("evaluate", "normals")


# ----------------------------------------------------------------------------- the network
class UNet(nn.Module):
    """A small U-Net: RGB (B, 3, S, S) -> unit normals (B, 3, S, S).

    Encoder levels of two 3x3 convolutions (each followed by batch normalisation with
    ``batch_norm``, then ReLU) with ``channels[k]`` features, 2x2 max pooling between levels;
    the decoder upsamples (nearest, then a 3x3 convolution), joins the encoder features of
    the same level and applies two convolutions; a 1x1 convolution gives three values,
    normalised to unit length. ``S`` must be divisible by ``2 ** (len(channels) - 1)``.

    With ``coords`` two more input channels hold each pixel's position in the crop (x and y
    in [-1, 1], as in CoordConv, Liu et al. 2018): the crop is centred on the face, so
    position tells a convolution where on the face it is, which shading alone leaves open
    (the cheek's normal turns outwards whatever the light).
    """

    def __init__(self, channels=(16, 32, 64), coords: bool = False, batch_norm: bool = False):
        super().__init__()
        channels = [int(c) for c in channels]
        if len(channels) < 2 or min(channels) < 1:
            raise InputError(
                f"evaluate.normals.channels needs >= 2 positive widths, got {channels}"
            )
        self.channels = channels
        self.coords = bool(coords)
        self.batch_norm = bool(batch_norm)

        def block(cin, cout):
            layers = []
            for a in (cin, cout):
                layers.append(nn.Conv2d(a, cout, 3, padding=1, bias=not self.batch_norm))
                if self.batch_norm:
                    layers.append(nn.BatchNorm2d(cout))
                layers.append(nn.ReLU(inplace=True))
            return nn.Sequential(*layers)

        self.down = nn.ModuleList()
        cin = 5 if self.coords else 3
        for c in channels:
            self.down.append(block(cin, c))
            cin = c
        self.up = nn.ModuleList()
        self.merge = nn.ModuleList()
        for c_skip, c_in in zip(channels[-2::-1], channels[:0:-1], strict=True):
            self.up.append(nn.Conv2d(c_in, c_skip, 3, padding=1))
            self.merge.append(block(2 * c_skip, c_skip))
        self.head = nn.Conv2d(channels[0], 3, 1)

    def forward(self, x):
        if self.coords:
            b, _, h, w = x.shape
            ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], dim=1)
        skips = []
        for k, level in enumerate(self.down):
            if k:
                x = F.max_pool2d(x, 2)
            x = level(x)
            skips.append(x)
        for up, merge, skip in zip(self.up, self.merge, skips[-2::-1], strict=True):
            x = F.relu(up(F.interpolate(x, scale_factor=2.0, mode="nearest")))
            x = merge(torch.cat([x, skip], dim=1))
        return F.normalize(self.head(x), dim=1, eps=1e-6)


# ----------------------------------------------------------------------------- metrics
def angular_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Angle in degrees between normal maps (..., 3) (each normalised first), shape (...)."""
    p = np.asarray(pred, np.float64)
    t = np.asarray(true, np.float64)
    if p.shape != t.shape or p.shape[-1] != 3:
        raise ValueError(f"angular_error: shapes {p.shape} and {t.shape} must match, (..., 3)")
    p = p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-12)
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip((p * t).sum(-1), -1.0, 1.0)))


def normal_metrics(pred, true, face, wrinkle) -> dict:
    """Per-image metrics of predicted normals (N, S, S, 3) against the truth.

    Returns
    -------
    dict of (N,) arrays: ``mean_face``, ``within_<t>_face`` for every threshold ``t`` of
    :data:`THRESHOLDS` (as ``11.25``, ``22.5``, ``30``), and the same with ``_wrinkle``.
    Images without a pixel of a kind get NaN for that kind.
    """
    err = angular_error(pred, true)
    out = {}
    for kind, mask in (("face", np.asarray(face, bool)), ("wrinkle", np.asarray(wrinkle, bool))):
        count = mask.sum(axis=(1, 2)).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f"mean_{kind}"] = np.where(mask, err, 0).sum(axis=(1, 2)) / count
            for t in THRESHOLDS:
                hits = (mask & (err <= t)).sum(axis=(1, 2))
                out[f"within_{t:g}_{kind}"] = hits / count
        for k in list(out):
            if k.endswith(kind):
                out[k] = np.where(count > 0, out[k], np.nan)
    return out


# ----------------------------------------------------------------------------- data
def _crop_matrix(landmarks: np.ndarray, size: int, margin: float = 1.6) -> np.ndarray:
    """2x3 affine (image -> crop) of the square face crop around (68, 2) landmarks."""
    lo, hi = landmarks.min(axis=0), landmarks.max(axis=0)
    side = float(margin) * float(max(hi - lo))
    cx, cy = (lo + hi) / 2.0
    cy -= 0.15 * side
    s = size / side
    return np.array([[s, 0.0, size / 2.0 - s * cx], [0.0, s, size / 2.0 - s * cy]])


def load_normal_set(folders, size: int, progress=print, margin: float = 1.6) -> dict:
    """Every image of the shard folders as crops: the arrays a U-Net trains or is tested on.

    Returns
    -------
    dict with ``images`` (N, 3, S, S) float32 (sRGB in [0, 1]), ``normals`` (N, S, S, 3)
    float32 unit, ``face`` and ``wrinkle`` (N, S, S) bool, ``names`` (N,) ``<folder>/<image>``.

    Raises
    ------
    InputError
        Naming the file: a missing metadata.csv, image, normal map, segmentation, weights or
        landmark file, or a normal map that is not (H, W, 3) with the image's size.
    """
    images, normals, face, wrinkle, names = [], [], [], [], []
    t0 = time.perf_counter()
    for folder in folders:
        folder = Path(folder)
        meta = folder / "metadata.csv"
        if not meta.is_file():
            raise InputError("render shard has no metadata.csv", meta)
        for image in pd.read_csv(meta)["image"].astype(str):  # per image: a handful of files
            stem = folder / Path(image).stem
            paths = {k: Path(f"{stem}{k}") for k in
                     ("_normal.exr", "_seg.png", "_weights.npz", "_landmarks.json")}  # fmt: skip
            for p in [folder / image, *paths.values()]:
                if not p.is_file():
                    raise InputError("render shard file is missing", p)
            rgb = read_image(folder / image)[..., :3]
            nrm = read_image(paths["_normal.exr"])
            if nrm.ndim != 3 or nrm.shape[2] < 3 or nrm.shape[:2] != rgb.shape[:2]:
                raise InputError(
                    f"normal map has shape {nrm.shape}, image {rgb.shape}", paths["_normal.exr"]
                )
            seg = read_image(paths["_seg.png"])[..., 0]
            seg = np.rint(seg * 255.0 if seg.max() <= 1.0 else seg).astype(np.int32)
            with np.load(paths["_weights.npz"]) as z:
                comp = np.asarray(z["image"], np.float32)[..., 0]
            with open(paths["_landmarks.json"], encoding="utf-8") as fh:
                lm = np.asarray(json.load(fh)["landmarks"], np.float64)
            m = _crop_matrix(lm, size, margin)
            rgb_c = warp_crop(np.ascontiguousarray(rgb, np.float32), m, size)
            # the mean normal of each crop pixel's footprint, renormalised
            n_c = warp_crop(np.ascontiguousarray(nrm[..., :3], np.float32), m, size)
            n_c /= np.maximum(np.linalg.norm(n_c, axis=-1, keepdims=True), 1e-6)
            seg_c = cv2.warpAffine(
                seg.astype(np.float32), m, (size, size), flags=cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT, borderValue=0,
            )  # fmt: skip
            comp_c = warp_crop(comp, m, size)
            f = np.isin(seg_c.astype(np.int32), FACE_CLASSES)
            images.append(rgb_c.transpose(2, 0, 1))
            normals.append(n_c)
            face.append(f)
            wrinkle.append(f & (comp_c >= WRINKLE_WEIGHT))
            names.append(f"{folder.name}/{image}")
    if not images:
        raise InputError(f"no images in the shard folders {[str(f) for f in folders]}")
    progress(f"{len(images)} crops of {size} px read in {time.perf_counter() - t0:.1f} s")
    return {
        "images": np.stack(images).astype(np.float32),
        "normals": np.stack(normals).astype(np.float32),
        "face": np.stack(face),
        "wrinkle": np.stack(wrinkle),
        "names": names,
    }


# ----------------------------------------------------------------------------- training
def resolve_normals(cfg: dict | None = None) -> dict:
    """:data:`DEFAULTS` updated by ``cfg``; unknown keys and bad values raise InputError."""
    cfg = dict(cfg or {})
    unknown = sorted(set(cfg) - set(DEFAULTS))
    if unknown:
        raise InputError(f"evaluate.normals: unknown keys {unknown}")
    out = {**DEFAULTS, **cfg}
    levels = len(out["channels"])
    if int(out["crop_size"]) % (2 ** (levels - 1)):
        raise InputError(
            f"evaluate.normals.crop_size {out['crop_size']} must be divisible by "
            f"{2 ** (levels - 1)} ({levels} U-Net levels)"
        )
    return out


def _standardise(x: torch.Tensor) -> torch.Tensor:
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    std = x.std(dim=(1, 2, 3), keepdim=True)
    return (x - mean) / (std + 1e-6)


def cosine_loss(pred, true, mask) -> torch.Tensor:
    """Mean ``1 - cos`` between (B, 3, S, S) normal maps over the ``mask`` (B, S, S) pixels."""
    cos = (pred * true).sum(dim=1)
    m = mask.float()
    return ((1.0 - cos) * m).sum() / m.sum().clamp(min=1.0)


def fit_unet(data: dict, cfg: dict, seed: int = 0, progress=print) -> tuple[UNet, list[float]]:
    """Train a :class:`UNet` on :func:`load_normal_set` arrays; returns it (eval mode) and the
    mean training loss per epoch."""
    cfg = resolve_normals(cfg)
    set_determinism(seed, cfg["threads"])
    x = _standardise(torch.from_numpy(data["images"]))
    y = torch.from_numpy(np.ascontiguousarray(data["normals"].transpose(0, 3, 1, 2)))
    m = torch.from_numpy(data["face"])
    model = UNet(cfg["channels"], coords=cfg["coords"], batch_norm=cfg["batch_norm"])
    schedule = Schedule(
        epochs=int(cfg["epochs"]), batch_size=int(cfg["batch_size"]),
        learning_rate=float(cfg["learning_rate"]), weight_decay=1e-4, seed=seed,
    )  # fmt: skip
    losses = run_epochs(
        model, len(x), lambda idx, _gen: cosine_loss(model(x[idx]), y[idx], m[idx]), schedule,
        label="1 - cos", progress=progress, reports=5,
    )  # fmt: skip
    return model, losses


def predict_normals(model: UNet, images: np.ndarray, batch: int = 16) -> np.ndarray:
    """(N, 3, S, S) crops -> (N, S, S, 3) unit normals."""
    out = []
    with torch.no_grad():
        for s in range(0, len(images), batch):  # batches of crops
            x = _standardise(torch.from_numpy(np.ascontiguousarray(images[s : s + batch])))
            out.append(model(x).numpy().transpose(0, 2, 3, 1))
    return np.concatenate(out) if out else np.zeros((0,) + images.shape[2:] + (3,), np.float32)


def save_normals_checkpoint(path, model: UNet, meta: dict | None = None) -> None:
    """Weights, architecture and :data:`FORMAT`, byte-reproducibly and atomically."""
    write_payload(
        path,
        {"format": FORMAT, "channels": model.channels, "coords": model.coords,
         "batch_norm": model.batch_norm, "state_dict": model.state_dict(),
         "meta": dict(meta or {})},
    )  # fmt: skip


def load_normals_checkpoint(path) -> tuple[UNet, dict]:
    """A U-Net from its checkpoint (eval mode) and its ``meta``; a bad file is an InputError."""
    payload = read_payload(path, "normals model", FORMAT)
    model = UNet(
        payload["channels"],
        coords=bool(payload.get("coords", False)),
        batch_norm=bool(payload.get("batch_norm", False)),
    )
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise InputError(
            f"weights do not fit the U-Net: {str(exc).splitlines()[0]}", path
        ) from None
    model.eval()
    return model, dict(payload.get("meta") or {})


def train_normals(
    folders, out_path, cfg: dict | None = None, seed: int = 0, progress=print
) -> dict:
    """Train on the shard folders and write the checkpoint; returns the training summary."""
    cfg = resolve_normals(cfg)
    data = load_normal_set(folders, int(cfg["crop_size"]), progress, cfg["margin"])
    t0 = time.perf_counter()
    model, losses = fit_unet(data, cfg, seed=seed, progress=progress)
    summary = {"images": len(data["names"]), "seed": int(seed), "normals": cfg, "losses": losses}
    save_normals_checkpoint(out_path, model, meta=summary)
    progress(f"trained on {len(data['names'])} crops in {time.perf_counter() - t0:.1f} s")
    return summary


def evaluate_normals(checkpoint, sets: dict, cfg: dict | None = None, progress=print):
    """One checkpoint on every test set: metric rows and the per-image values.

    Parameters
    ----------
    sets : dict
        set name -> list of shard folders.

    Returns
    -------
    rows : list of dict (``set``, ``images``, ``wrinkle_images`` and the mean of every
        :func:`normal_metrics` key over the images that have it)
    per_image : dict set -> dict of (N,) arrays (the same keys)
    """
    cfg = resolve_normals(cfg)
    torch.set_num_threads(int(cfg["threads"]))
    model, _ = load_normals_checkpoint(os.fspath(checkpoint))
    rows, per_image = [], {}
    for name, folders in sets.items():
        data = load_normal_set(folders, int(cfg["crop_size"]), progress, cfg["margin"])
        pred = predict_normals(model, data["images"])
        m = normal_metrics(pred, data["normals"], data["face"], data["wrinkle"])
        per_image[name] = m
        row = {"set": name, "images": len(data["names"]),
               "wrinkle_images": int(np.isfinite(m["mean_wrinkle"]).sum())}  # fmt: skip
        for k, v in m.items():
            row[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        rows.append(row)
        progress(
            f"{name}: {row['images']} images, mean angular error {row['mean_face']:.2f} deg on "
            f"face pixels, {row['mean_wrinkle']:.2f} deg on wrinkle pixels "
            f"({row['wrinkle_images']} images have them)"
        )
    return rows, per_image
