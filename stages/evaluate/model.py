"""A compact CNN landmark regressor (torch, CPU): face crops -> 68 landmarks + eyelid points.

Input: a square crop around the face box (the box widened by ``margin`` on every side),
resized to ``crop_size`` pixels, grey or RGB, each crop standardised to zero mean and unit
variance. Output: ``68 + 4 * eyelid_points`` points in normalised crop coordinates ``n`` in
[-1, 1] (``n = 2 u - 1`` with ``u`` the crop position in [0, 1], corner convention, the same
as ``torch.nn.functional.affine_grid(align_corners=False)``), as the mean training shape plus
a learned offset. Eyelid targets are every lid's polyline resampled at ``eyelid_points``
interior points of normalised arc length (inner to outer corner), so upper and lower point
``i`` face each other and give the eye aperture.

Checkpoints (:func:`save_checkpoint`, :func:`load_checkpoint`) carry :data:`FORMAT`, the
architecture dict and the weights; loading one with another format or architecture raises one
:class:`~stages.errors.InputError` naming the file. Prediction with the eye model's lids is
:func:`stages.evaluate.predict.predict`. torch is imported by this module: import it only where
torch is installed (the ``eval`` extra).
"""

from __future__ import annotations

import io
import os

import cv2
import numpy as np
import torch
from torch import nn

from stages.errors import InputError
from stages.evaluate.samples import LIDS, LandmarkSet
from stages.facemodel.model import resample_polyline
from stages.io import atomic_path
from stages.schema import defaults

#: Format tag written into every checkpoint.
FORMAT = "tension-wrinkles/landmark-cnn/1"

#: Architecture defaults (config ``evaluate.model``).
DEFAULT_ARCH = defaults("evaluate", "model")  # the config schema is their one source


def resolve_arch(arch: dict | None = None) -> dict:
    """DEFAULT_ARCH updated by ``arch``; unknown keys and bad values raise InputError."""
    out = {**DEFAULT_ARCH, "channels": list(DEFAULT_ARCH["channels"])}
    unknown = sorted(set(arch or {}) - set(DEFAULT_ARCH))
    if unknown:
        raise InputError(f"evaluate.model: unknown keys {unknown}; known: {sorted(DEFAULT_ARCH)}")
    out.update(arch or {})
    out["channels"] = [int(c) for c in out["channels"]]
    out["crop_size"], out["hidden"] = int(out["crop_size"]), int(out["hidden"])
    out["convs_per_block"] = int(out["convs_per_block"])
    out["eyelid_points"], out["grey"] = int(out["eyelid_points"]), bool(out["grey"])
    out["margin"] = float(out["margin"])
    blocks = len(out["channels"])
    if not out["channels"] or min(out["channels"]) < 1:
        raise InputError(f"evaluate.model.channels must be positive integers: {out['channels']}")
    if out["crop_size"] < 2**blocks or out["crop_size"] % 2**blocks:
        raise InputError(
            f"evaluate.model.crop_size {out['crop_size']} must be a multiple of 2^{blocks} "
            f"(one halving per conv block)"
        )
    if min(out["eyelid_points"], out["hidden"], out["convs_per_block"]) < 1 or out["margin"] < 0:
        raise InputError(
            "evaluate.model: eyelid_points, hidden and convs_per_block must be >= 1, margin >= 0"
        )
    out["eye_channels"] = [int(c) for c in out["eye_channels"]]
    out["eye_crop_size"], out["eye_hidden"] = int(out["eye_crop_size"]), int(out["eye_hidden"])
    out["eye_margin"] = float(out["eye_margin"])
    if out["eye_crop_size"]:
        eb = len(out["eye_channels"])
        if not eb or min(out["eye_channels"]) < 1 or out["eye_hidden"] < 1:
            raise InputError("evaluate.model: eye_channels and eye_hidden must be positive")
        if out["eye_crop_size"] < 2**eb or out["eye_crop_size"] % 2**eb or out["eye_margin"] < 0:
            raise InputError(
                f"evaluate.model.eye_crop_size {out['eye_crop_size']} must be 0 or a multiple of "
                f"2^{eb} (one halving per eye conv block), eye_margin >= 0"
            )
    return out


def n_points(arch: dict) -> int:
    """Points the model predicts: 68 landmarks then 4 lids of ``eyelid_points``."""
    return 68 + len(LIDS) * int(arch["eyelid_points"])


class PointRegressor(nn.Module):
    """Conv blocks (conv-BN-ReLU x convs_per_block, max-pool), a two-layer head; mean + offset.

    ``points`` outputs in normalised crop coordinates, as ``mean_shape`` (set from the training
    targets) plus a learned offset whose last layer starts at zero.
    """

    def __init__(
        self, cin: int, channels, convs_per_block: int, crop_size: int, hidden: int, points: int
    ):
        super().__init__()
        layers = []
        for c in channels:
            for _ in range(convs_per_block):
                layers += [
                    nn.Conv2d(cin, c, 3, padding=1, bias=False),
                    nn.BatchNorm2d(c),
                    nn.ReLU(inplace=True),
                ]
                cin = c
            layers.append(nn.MaxPool2d(2))
        self.features = nn.Sequential(*layers)
        side = crop_size // 2 ** len(channels)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(cin * side * side, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 2 * points),
        )
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.register_buffer("mean_shape", torch.zeros(points, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) crops -> (B, K, 2) normalised points."""
        offset = self.head(self.features(x)).view(x.shape[0], -1, 2)
        return self.mean_shape + offset


class LandmarkCNN(PointRegressor):
    """The face model (68 landmarks and 4 lids from a face crop) and, when ``eye_crop_size`` is
    set, ``eye``: the eye model (one eye's two lids from a crop around it,
    :mod:`stages.evaluate.eyes`)."""

    def __init__(self, arch: dict):
        a = resolve_arch(arch)
        super().__init__(
            1 if a["grey"] else 3, a["channels"], a["convs_per_block"], a["crop_size"],
            a["hidden"], n_points(a),
        )  # fmt: skip
        self.arch = a
        self.eye = None
        if a["eye_crop_size"]:
            self.eye = PointRegressor(
                1 if a["grey"] else 3, a["eye_channels"], a["convs_per_block"],
                a["eye_crop_size"], a["eye_hidden"], 2 * a["eyelid_points"],
            )  # fmt: skip


# ----------------------------------------------------------------------------- crops
def square_boxes(boxes: np.ndarray, margin: float) -> np.ndarray:
    """(N, 4) boxes -> (N, 3) ``ox, oy, side``: a square on the box centre, widened by margin."""
    b = np.asarray(boxes, dtype=np.float64)
    centre = 0.5 * (b[:, :2] + b[:, 2:])
    side = np.max(b[:, 2:] - b[:, :2], axis=1) * (1.0 + 2.0 * margin)
    side = np.maximum(side, 1.0)
    return np.concatenate([centre - side[:, None] / 2, side[:, None]], axis=1)


def set_boxes(data: LandmarkSet) -> np.ndarray:
    """The set's face boxes, else the boxes of its ground-truth landmarks."""
    if data.boxes is not None:
        return data.boxes
    lm = data.landmarks
    return np.concatenate([lm.min(axis=1), lm.max(axis=1)], axis=1)


def read_crops(data: LandmarkSet, arch: dict, boxes: np.ndarray | None = None):
    """Standardised crops of every image of ``data`` around its box.

    Returns
    -------
    crops : (N, C, S, S) float32
    frames : (N, 3) float64
        ``ox, oy, side`` of every crop in image pixels (:func:`to_pixels` inverts it).

    Raises
    ------
    InputError
        An image that cannot be read, naming the file.
    """
    a = resolve_arch(arch)
    frames = square_boxes(set_boxes(data) if boxes is None else boxes, a["margin"])
    return crop_frames(data.images, [frames], a["crop_size"], a["grey"])[0], frames


def warp_crop(img: np.ndarray, m: np.ndarray, size: int) -> np.ndarray:
    """``size`` px crop of ``img`` under the similarity ``m`` (2x3, image -> crop: one scale
    ``m[0, 0]`` on both axes, no rotation), zero outside the image.

    OpenCV's ``warpAffine`` samples bilinearly whatever the flag (``INTER_AREA`` is a resize
    mode only), so a crop that shrinks the image aliases detail finer than the crop's pixels:
    folds a pixel or two wide turn into moire. A shrinking crop therefore first resizes the
    whole image with ``INTER_AREA`` (each output pixel the mean of its footprint) to about the
    crop's scale and then warps the small image with the remaining, near-unit similarity. An
    enlarging crop warps bilinearly.
    """
    k = float(m[0, 0])
    warp = {"dsize": (size, size), "flags": cv2.INTER_LINEAR,
            "borderMode": cv2.BORDER_CONSTANT, "borderValue": 0}  # fmt: skip
    if k >= 1.0:
        return cv2.warpAffine(img, m, **warp)
    h, w = img.shape[:2]
    w2, h2 = max(1, round(w * k)), max(1, round(h * k))
    small = cv2.resize(img, (w2, h2), interpolation=cv2.INTER_AREA)
    sx, sy = w2 / w, h2 / h
    # pixel centres: x_small = (x + 0.5) sx - 0.5, so u = k x + t = (k / sx) x_small + ...
    m2 = np.array(
        [
            [k / sx, 0.0, k * (0.5 / sx - 0.5) + m[0, 2]],
            [0.0, k / sy, k * (0.5 / sy - 0.5) + m[1, 2]],
        ]
    )
    return cv2.warpAffine(small, m2, **warp)


def crop_frames(images, frames: list, size: int, grey: bool) -> list:
    """Standardised ``size`` px crops of every image at each of several frame sets.

    ``frames`` is a list of (N, 3) ``ox, oy, side`` arrays (one crop per image and array); every
    image is decoded once. Returns one (N, C, size, size) float32 array per frame set.
    """
    out = [np.zeros((len(images), 1 if grey else 3, size, size), np.float32) for _ in frames]
    flag = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR
    for i, path in enumerate(images):  # one decode per image file
        img = cv2.imread(os.fspath(path), flag)
        if img is None:
            raise InputError("cannot read image (missing or not an image)", path)
        for crops, fr in zip(out, frames, strict=True):
            ox, oy, side = fr[i]
            k = size / side
            # corner-convention u = (x - ox) k; OpenCV indexes pixel centres: x_cv = x - 0.5
            m = np.array([[k, 0.0, (0.5 - ox) * k - 0.5], [0.0, k, (0.5 - oy) * k - 0.5]])
            c = warp_crop(img, m, size).astype(np.float32)
            c = c[None] if grey else c[..., ::-1].transpose(2, 0, 1)
            crops[i] = (c - c.mean()) / (c.std() + 1e-3)
    return out


def to_normalised(points: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N, K, 2) pixels -> normalised crop coordinates in [-1, 1]."""
    return 2.0 * (points - frames[:, None, :2]) / frames[:, None, 2:3] - 1.0


def to_pixels(points: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N, K, 2) normalised crop coordinates -> image pixels (inverse of to_normalised)."""
    return frames[:, None, :2] + 0.5 * (points + 1.0) * frames[:, None, 2:3]


def targets(data: LandmarkSet, arch: dict) -> np.ndarray:
    """(N, K, 2) pixel targets: 68 landmarks then every lid resampled at eyelid_points."""
    if data.eyelids is None:
        raise InputError(f"{data.name}: training needs eyelid polylines; this set has none")
    p = int(arch["eyelid_points"])
    lids = [resample_polyline(data.eyelids[k], p) for k in LIDS]
    return np.concatenate([data.landmarks, *lids], axis=1)


def split_points(points: np.ndarray, arch: dict) -> tuple[np.ndarray, dict]:
    """(N, K, 2) model points -> landmarks (N, 68, 2) and {lid: (N, P, 2)}."""
    p = int(arch["eyelid_points"])
    lids = {k: points[:, 68 + j * p : 68 + (j + 1) * p] for j, k in enumerate(LIDS)}
    return points[:, :68], lids


# ----------------------------------------------------------------------------- checkpoints
def save_checkpoint(path, model: LandmarkCNN, meta: dict | None = None) -> None:
    """Write the weights, the architecture and :data:`FORMAT` (atomically)."""
    payload = {
        "format": FORMAT,
        "arch": model.arch,
        "state_dict": model.state_dict(),
        "meta": dict(meta or {}),
    }
    write_payload(path, payload)


def write_payload(path, payload: dict) -> None:
    """``torch.save`` a checkpoint dict byte-reproducibly and atomically."""
    # through a buffer: torch names the zip's root folder after the file, and atomic_path's
    # temporary name is random, so saving to it directly would not be byte-reproducible
    buf = io.BytesIO()
    torch.save(payload, buf)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(buf.getvalue())


def read_payload(path, what: str, fmt: str) -> dict:
    """The checkpoint dict of ``path``; InputError naming the file when it is missing, not a
    torch checkpoint or of another format than ``fmt``."""
    if not os.path.isfile(path):
        raise InputError(f"{what} checkpoint does not exist", path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise InputError(f"not a readable torch checkpoint ({type(exc).__name__})", path) from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputError(f"checkpoint format {got!r} is not {fmt!r}", path)
    return payload


def load_checkpoint(path, expect_arch: dict | None = None) -> tuple[LandmarkCNN, dict]:
    """A model from a checkpoint, in eval mode, and its ``meta`` dict.

    Parameters
    ----------
    expect_arch : dict, optional
        The configured architecture; a checkpoint of another one is an error.

    Raises
    ------
    InputError
        Naming the file: not a torch checkpoint, another format, another architecture than
        ``expect_arch``, or weights that do not fit the stored architecture.
    """
    payload = read_payload(path, "landmark model", FORMAT)
    try:
        arch = resolve_arch(payload.get("arch"))
    except InputError as exc:
        raise InputError(f"checkpoint architecture is invalid: {exc}", path) from None
    if expect_arch is not None:
        want = resolve_arch(expect_arch)
        if want != arch:
            diff = {k: (arch[k], want[k]) for k in want if arch[k] != want[k]}
            raise InputError(
                "checkpoint is of another architecture than configured "
                f"(key: (checkpoint, configured)) {diff}",
                path,
            )
    model = LandmarkCNN(arch)
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"weights do not fit the architecture: {first}", path) from None
    model.eval()
    return model, dict(payload.get("meta") or {})


def run_batches(net: nn.Module, crops: np.ndarray, points: int, batch_size: int) -> np.ndarray:
    """(N, points, 2) outputs of ``net`` (in eval mode) on the crops, in batches."""
    net.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(crops), batch_size):  # batches, not images
            out.append(net(torch.from_numpy(crops[start : start + batch_size])).numpy())
    return np.concatenate(out) if out else np.zeros((0, points, 2), np.float32)
