"""How well rendered wrinkles reproduce the true ones: change correlation and gain, per region.

Three renders of one face, pose, camera, light and seed are compared: ``base`` (the clean
neutral), ``full`` (the pipeline's wrinkle maps blended by tension) and ``truth`` (the
simulator's own textures for that expression mesh). On face pixels, the change the pipeline
renders, ``full - base``, is compared with the change the true wrinkles make, ``truth - base``:

* **correlation**: Pearson's r of the two changes, every component of every pixel together (the
  three normal components, or the three linear colour channels). A ``full`` that renders no
  change gets 0, not a high score: the metric fails when the effect is missing.
* **gain**: the least-squares amplitude ``g`` of ``full - base ~ g (truth - base)``; 1 when the
  rendered wrinkles are as deep as the true ones, 0 when absent.

Regions come from the image's iBUG-68 landmarks (:func:`face_regions`): forehead, glabella,
periorbital, cheeks, mouth, each limited to face pixels, each pixel in at most one region.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from stages.imageio import read_image, srgb_to_linear, write_preview_png
from stages.io import write_text
from stages.panels import grid, panel
from stages.render.config import SEGMENTATION_IDS

__all__ = [
    "COLUMNS",
    "FACE_CLASS_IDS",
    "REGIONS",
    "change_metrics",
    "face_mask",
    "face_regions",
    "fidelity_figure",
    "read_compression",
    "read_segmentation",
    "score_expression",
    "score_folder",
    "write_table",
]

#: Segmentation classes of face pixels: skin, brows, lips (the eyes and the mouth's inside are
#: not skin that wrinkles).
FACE_CLASS_IDS = tuple(SEGMENTATION_IDS[n] for n in ("skin", "left_brow", "right_brow", "lips"))
#: Compression weights of strongly compressed pixels, and of compressed ones.
STRONG, COMPRESSED = 0.5, 0.3
#: Region names, in the order a pixel claimed by two is given to the first.
REGIONS = ("glabella", "periorbital", "forehead", "mouth", "cheeks")


def face_mask(segmentation: np.ndarray) -> np.ndarray:
    """(H, W) bool: the face pixels of a class-id image (:data:`FACE_CLASS_IDS`)."""
    return np.isin(np.asarray(segmentation), FACE_CLASS_IDS)


def change_metrics(base: np.ndarray, full: np.ndarray, truth: np.ndarray, mask) -> dict:
    """Correlation and gain of ``full - base`` against ``truth - base`` on ``mask``.

    Parameters
    ----------
    base, full, truth : (H, W, C) float
        Camera-space normals or linear colour of the same view.
    mask : (H, W) bool
        The pixels compared.

    Returns
    -------
    dict
        ``correlation`` (Pearson's r over all components; 0 when ``full`` renders no change,
        NaN when the truth holds none), ``gain`` (least-squares amplitude of the rendered
        change against the true one; NaN when the truth holds none), ``pixels``, and the RMS
        of both changes (``rms_full``, ``rms_truth``).
    """
    mask = np.asarray(mask, bool)
    shapes = {np.shape(base), np.shape(full), np.shape(truth)}
    if len(shapes) != 1 or np.shape(base)[:2] != mask.shape:
        raise ValueError(f"images and mask differ in shape: {sorted(shapes)}, {mask.shape}")
    b = np.asarray(base, np.float64)[mask]
    a = (np.asarray(full, np.float64)[mask] - b).ravel()
    t = (np.asarray(truth, np.float64)[mask] - b).ravel()
    out = {
        "pixels": int(mask.sum()),
        "rms_full": float(np.sqrt(np.mean(a * a))) if a.size else float("nan"),
        "rms_truth": float(np.sqrt(np.mean(t * t))) if t.size else float("nan"),
    }
    tt = float(np.dot(t, t))
    if not a.size or tt == 0.0:
        return {**out, "correlation": float("nan"), "gain": float("nan")}
    out["gain"] = float(np.dot(a, t) / tt)
    ac, tc = a - a.mean(), t - t.mean()
    denom = float(np.sqrt(np.dot(ac, ac) * np.dot(tc, tc)))
    out["correlation"] = float(np.dot(ac, tc) / denom) if denom > 0 else 0.0
    return out


def _poly(shape, points) -> np.ndarray:
    img = np.zeros(shape, np.uint8)
    cv2.fillPoly(img, [np.round(np.asarray(points)).astype(np.int32)], 1)
    return img.astype(bool)


def _dilate(mask: np.ndarray, radius: float) -> np.ndarray:
    r = max(1, int(round(radius)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask.astype(np.uint8), disc).astype(bool)


def face_regions(landmarks: np.ndarray, face: np.ndarray) -> dict[str, np.ndarray]:
    """The wrinkle regions of one image from its iBUG-68 landmarks (pixels, x right, y down).

    With ``d`` the distance between the eye centres:

    * **glabella**: between the inner brow ends (21, 22), from ``0.35 d`` above them down to
      the top of the nose bridge (27);
    * **periorbital**: within ``0.35 d`` of an eye contour (36-41, 42-47), outside the eye;
    * **forehead**: above the brows (17-26), up to ``0.9 d`` above them;
    * **mouth**: within ``0.3 d`` of the outer lip contour (48-59), the lips included;
    * **cheeks**: between the lower eye lid, the nose wing, the mouth corner and the jaw
      (36, 41, 40, 31, 48, 4, 3, 2, 1 and their mirror on the other side).

    Every region is limited to ``face`` and a pixel goes to the first region of
    :data:`REGIONS` that claims it.

    Returns
    -------
    dict of name -> (H, W) bool, the names of :data:`REGIONS`.
    """
    p = np.asarray(landmarks, np.float64)
    if p.shape != (68, 2):
        raise ValueError(f"landmarks must be (68, 2) image points, got {p.shape}")
    face = np.asarray(face, bool)
    shape = face.shape
    d = float(np.linalg.norm(p[36:42].mean(0) - p[42:48].mean(0)))
    up = np.array([0.0, -1.0])
    brows = p[17:27]
    eyes = _poly(shape, p[36:42]) | _poly(shape, p[42:48])
    claims = {
        "glabella": _poly(
            shape,
            [
                p[21] + 0.35 * d * up,
                p[22] + 0.35 * d * up,
                [p[22, 0], p[27, 1]],
                [p[21, 0], p[27, 1]],
            ],
        ),  # fmt: skip
        "periorbital": (_dilate(eyes, 0.35 * d)) & ~eyes,
        "forehead": _poly(shape, np.vstack([brows, brows[::-1] + 0.9 * d * up])),
        "mouth": _dilate(_poly(shape, p[48:60]), 0.3 * d),
        "cheeks": _poly(shape, p[[36, 41, 40, 31, 48, 4, 3, 2, 1]])
        | _poly(shape, p[[45, 46, 47, 35, 54, 12, 13, 14, 15]]),
    }
    taken = ~face
    out = {}
    for name in REGIONS:
        out[name] = claims[name] & ~taken
        taken = taken | out[name]
    return out


#: Columns of ``fidelity.csv``, one row per identity, expression and region (``all`` first).
#: ``normal_*`` and ``colour_*`` compare full - base with truth - base (the change the user's
#: renders should show); ``wrinkle_*`` compare it with truth - true_neutral (the true wrinkles
#: alone, without what the pipeline's neutral differs from the true one, which
#: ``neutral_error_deg`` measures). ``compression_mean`` is the mean compression weight of the
#: tension blend on the region's pixels, ``compression_at_wrinkles`` that mean weighted by the
#: true wrinkles' squared normal change (the gain the blend gives a perfect wrinkle map);
#: ``strong_share`` the share of the region's pixels at a weight >= :data:`STRONG`,
#: ``compressed_normal_change_deg`` the mean full - base normal change on its pixels at a weight
#: >= :data:`COMPRESSED`; ``mm_per_pixel`` the pixel footprint on the skin at the face centre.
COLUMNS = (
    "framing", "identity", "expression", "kind", "region", "pixels", "mm_per_pixel",
    "compression_mean", "compression_at_wrinkles", "strong_share", "compressed_normal_change_deg",
    "normal_correlation", "normal_gain", "wrinkle_normal_correlation", "wrinkle_normal_gain",
    "normal_change_deg", "truth_normal_change_deg", "neutral_error_deg",
    "colour_correlation", "colour_gain", "wrinkle_colour_correlation", "wrinkle_colour_gain",
    "colour_p99_full_base",
)  # fmt: skip


def read_segmentation(path) -> np.ndarray:
    """(H, W) int64 class ids of a render's ``_seg.png``."""
    return np.rint(read_image(path)[..., 0] * 255.0).astype(np.int64)


def read_compression(path) -> np.ndarray:
    """(H, W) per-pixel compression weight of the tension blend from a render's ``_weights.npz``."""
    with np.load(path) as w:
        return np.asarray(w["image"], np.float64)[..., 0]


def _view(folder: Path, view: str) -> dict:
    seg = read_segmentation(folder / f"{view}_seg.png")
    srgb = read_image(folder / f"{view}.png")[..., :3]
    return {
        "normal": read_image(folder / f"{view}_normal.exr"),
        "colour": srgb_to_linear(srgb),
        "srgb": srgb,
        "seg": seg,
    }


def _degrees(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Mean angle (degrees) between the unit normals ``a`` and ``b`` on ``mask``."""
    if not mask.any():
        return float("nan")
    dot = np.clip((a[mask] * b[mask]).sum(axis=1), -1.0, 1.0)
    return float(np.degrees(np.arccos(dot)).mean())


def score_expression(folder, identity: str, expression: str, kind: str) -> list[dict]:
    """The rows of one expression's renders (``<folder>/{base,full,truth,true_neutral}*``),
    ``all`` first.

    Face pixels are those face pixels in every view's segmentation; the regions come from the
    projected landmarks (``landmarks.json``); the compression weights from ``weights.npz``.
    """
    folder = Path(folder)
    v = {name: _view(folder, name) for name in ("base", "full", "truth", "true_neutral")}
    face = np.logical_and.reduce([face_mask(x["seg"]) for x in v.values()])
    with open(folder / "landmarks.json", encoding="utf-8") as fh:
        landmarks = np.asarray(json.load(fh)["landmarks"], np.float64)
    compression = read_compression(folder / "weights.npz")
    regions = {"all": face, **face_regions(landmarks, face)}
    rows = []
    for region, mask in regions.items():
        row = _row(v, mask, (identity, expression, kind, region))
        row["compression_mean"] = float(compression[mask].mean()) if mask.any() else np.nan
        row["compression_at_wrinkles"] = _at_wrinkles(v, compression, mask)
        row["strong_share"] = float(np.mean(compression[mask] >= STRONG)) if mask.any() else np.nan
        row["compressed_normal_change_deg"] = _degrees(
            v["full"]["normal"], v["base"]["normal"], mask & (compression >= COMPRESSED)
        )
        rows.append(row)
    return rows


def _at_wrinkles(v: dict, compression: np.ndarray, mask: np.ndarray) -> float:
    """The compression weight where the true wrinkles are: its mean weighted by the squared
    normal change of ``truth - true_neutral``. The gain the tension blend gives a perfect
    wrinkle map (``neutral + c (compressed - neutral)`` renders ``c`` times its wrinkles)."""
    d = v["truth"]["normal"][mask] - v["true_neutral"]["normal"][mask]
    energy = (d * d).sum(axis=-1)
    total = float(energy.sum())
    return float((compression[mask] * energy).sum() / total) if total > 0 else np.nan


def _row(v: dict, mask: np.ndarray, key: tuple) -> dict:
    """One region's row of :func:`score_expression` (``key``: identity, expression, kind,
    region)."""
    b, f, t, tn = v["base"], v["full"], v["truth"], v["true_neutral"]
    row = dict(zip(("identity", "expression", "kind", "region"), key, strict=True))
    for what in ("normal", "colour"):
        m = change_metrics(b[what], f[what], t[what], mask)
        # the rendered change against the true wrinkles' own change, on the true neutral
        w = change_metrics(b[what], f[what], b[what] + (t[what] - tn[what]), mask)
        row.update({f"{what}_correlation": m["correlation"], f"{what}_gain": m["gain"],
                    f"wrinkle_{what}_correlation": w["correlation"],
                    f"wrinkle_{what}_gain": w["gain"]})  # fmt: skip
        row["pixels"] = m["pixels"]
    row["normal_change_deg"] = _degrees(f["normal"], b["normal"], mask)
    row["truth_normal_change_deg"] = _degrees(t["normal"], b["normal"], mask)
    row["neutral_error_deg"] = _degrees(tn["normal"], b["normal"], mask)
    diff = np.abs(f["srgb"] - b["srgb"]).max(axis=2)[mask]
    row["colour_p99_full_base"] = float(np.percentile(diff, 99) * 255.0) if diff.size else np.nan
    return row


def score_folder(folder, identity: str, framing: str = "own") -> list[dict]:
    """Every row of one identity's fidelity folder (its ``manifest.json`` names the expressions
    and their pixel footprints); ``framing`` names the folder's framing in the rows."""
    folder = Path(folder)
    with open(folder / "manifest.json", encoding="utf-8") as fh:
        manifest = json.load(fh)
    rows = []
    for e in manifest["expressions"]:
        more = score_expression(folder / e["expression"], identity, e["expression"], e["kind"])
        rows += [{"framing": framing, "mm_per_pixel": e["mm_per_pixel"], **r} for r in more]
    return rows


#: How much the |full - truth| and |full - base| columns of the figure are amplified.
DIFFERENCE_GAIN = 8.0


#: Largest panel side of the fidelity figure (pixels); smaller renders are shown at their size.
FIGURE_PANEL = 320


def fidelity_figure(folder, out_png, size: int | None = None) -> None:
    """One row per expression: base | full | truth | 8 |full - truth| | 8 |full - base|.

    The differences are of the displayed (sRGB) renders, amplified by
    :data:`DIFFERENCE_GAIN`, so a wrinkle the renders miss or add shows as a bright line.
    Panels are ``size`` pixels wide, by default the renders' own width up to
    :data:`FIGURE_PANEL` (a wrinkle a figure shrinks away is not seen).
    """
    folder = Path(folder)
    with open(folder / "manifest.json", encoding="utf-8") as fh:
        expressions = json.load(fh)["expressions"]
    rows = []
    for e in expressions:
        d = folder / e["expression"]
        rgb = {v: read_image(d / f"{v}.png")[..., :3] for v in ("base", "full", "truth")}
        side = size or min(rgb["base"].shape[1], FIGURE_PANEL)
        miss = np.clip(DIFFERENCE_GAIN * np.abs(rgb["full"] - rgb["truth"]), 0.0, 1.0)
        made = np.clip(DIFFERENCE_GAIN * np.abs(rgb["full"] - rgb["base"]), 0.0, 1.0)
        label = f"{e['expression']} ({e['kind']})"
        rows.append(
            [(f"{label} base", panel(srgb_to_linear(rgb["base"]), side)),
             ("full", panel(srgb_to_linear(rgb["full"]), side)),
             ("truth", panel(srgb_to_linear(rgb["truth"]), side)),
             (f"{DIFFERENCE_GAIN:g}x |full - truth|", panel(srgb_to_linear(miss), side)),
             (f"{DIFFERENCE_GAIN:g}x |full - base|", panel(srgb_to_linear(made), side))]
        )  # fmt: skip
    write_preview_png(out_png, grid(rows))


def write_table(rows: list[dict], path) -> None:
    """Write the rows as ``fidelity.csv`` (:data:`COLUMNS`, figures to 4 decimals), atomically."""
    lines = [",".join(COLUMNS)]
    for r in rows:
        cells = []
        for c in COLUMNS:
            v = r[c]
            cells.append(f"{v:.4f}" if isinstance(v, float) else str(v))
        lines.append(",".join(cells))
    write_text(path, "\n".join(lines) + "\n")
