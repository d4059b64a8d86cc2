"""Scores of a pipeline run against the simulator's truth (tests and by-hand checks only).

The pipeline never reads ``truth/``; these functions do, to measure on the DAG's own outputs
whether each stage kept the signal the next one needs:

* :func:`fine_mask_scores`: the fine mask against the true neutral artefacts, inside the coarse
  region (IoU and flagged / true area).
* :func:`wrinkle_corr`: correlation of an expression's displacement minus the clean neutral with
  the true wrinkle displacement, after baking or after cleanup.
* :func:`wrinkle_map_corr`: per expression, the compressed displacement map minus the neutral at
  the texels where that expression holds most of the softmax weight, against its true wrinkles.
* :func:`wrinkle_residual`: where an expression's displacement departs from its true wrinkles
  (what the correlation misses), as numbers and as a figure (:func:`residual_figure`).
* :func:`render_difference`: ``|full - base|`` over head pixels of paired renders.

Run ``python -m stages.simulate.scores [results] [--residuals DIR]`` for a table of every
identity (and a residual figure of every expression scan in ``DIR``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import cv2
import numpy as np
import pandas as pd

from stages.imageio import read_image, write_image
from stages.layout import RESULTS
from stages.wrinkles.aggregate import softmax_weights

__all__ = [
    "fine_mask_scores",
    "wrinkle_corr",
    "wrinkle_map_corr",
    "wrinkle_energy",
    "wrinkle_residual",
    "residual_figure",
    "render_difference",
    "score_run",
]


def _gray(path) -> np.ndarray:
    return read_image(path)[..., 0]


def _disp(path) -> np.ndarray:
    return read_image(path)[..., 0].astype(np.float64)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 0.0


def _tiles(results) -> list[int]:
    names = os.listdir(os.path.join(results, "masks"))
    return sorted(
        int(n.split(".")[1]) for n in names if n.startswith("coarse.") and n.endswith(".png")
    )


def _clean_neutral(results, identity, kind, tile) -> str:
    return os.path.join(results, "textures_clean", identity, "neutral", f"{kind}.{tile}.exr")


def fine_mask_scores(results, identity: str) -> dict:
    """IoU of the fine mask with the true neutral artefacts inside the coarse region.

    The true artefacts count where the neutral scan covers the texel: elsewhere the scan holds
    nothing (and cleanup takes the clean neutral there anyway).

    Returns
    -------
    dict with, summed over tiles: ``iou``, ``flagged`` and ``true`` texel counts,
    ``area_ratio`` (flagged / true), ``recall`` and ``precision``.
    """
    inter = union = flagged = true = 0
    for tile in _tiles(results):
        coarse = _gray(os.path.join(results, "masks", f"coarse.{tile}.png")) > 0
        fine = _gray(os.path.join(results, "masks", identity, f"fine.{tile}.png")) > 0.5
        truth = (
            _gray(
                os.path.join(
                    results, "scans", identity, "truth", "neutral", f"artefacts.{tile}.png"
                )
            )
            > 0.5
        )
        cov = (
            _gray(os.path.join(results, "textures", identity, "neutral", f"coverage.{tile}.png"))
            > 0.5
        )
        f, t = fine & coarse, truth & coarse & cov  # artefacts the scan did not capture are moot
        inter += int((f & t).sum())
        union += int((f | t).sum())
        flagged += int(f.sum())
        true += int(t.sum())
    return {
        "iou": inter / union if union else 1.0,
        "flagged": flagged,
        "true": true,
        "area_ratio": flagged / true if true else float("inf") if flagged else 1.0,
        "recall": inter / true if true else 1.0,
        "precision": inter / flagged if flagged else 1.0,
    }


def _region(results, identity, expression, tile) -> np.ndarray:
    coarse = _gray(os.path.join(results, "masks", f"coarse.{tile}.png")) >= 0.99
    cov = (
        _gray(os.path.join(results, "textures", identity, expression, f"coverage.{tile}.png")) > 0.5
    )
    ncov = (
        _gray(os.path.join(results, "textures", identity, "neutral", f"coverage.{tile}.png")) > 0.5
    )
    return coarse & cov & ncov


def _estimate_and_truth(results, identity, expression, stage, tile):
    """(expression displacement - neutral, true wrinkle displacement, region) of one tile."""
    folder = {"baked": "textures", "cleaned": "textures_clean"}[stage]
    region = _region(results, identity, expression, tile)
    d = _disp(os.path.join(results, folder, identity, expression, f"displacement.{tile}.exr"))
    if stage == "baked":  # baking alone: against the baked raw neutral (same artefacts)
        n = _disp(
            os.path.join(results, "textures", identity, "neutral", f"displacement.{tile}.exr")
        )
    else:
        n = _disp(_clean_neutral(results, identity, "displacement", tile))
    t = _disp(
        os.path.join(
            results, "scans", identity, "truth", expression, f"wrinkle_displacement.{tile}.exr"
        )
    )
    return d - n, t, region


def wrinkle_corr(results, identity: str, expression: str, stage: str = "cleaned") -> float:
    """corr(expression displacement - clean neutral, true wrinkle displacement).

    Over the texels inside the coarse mask that both scans cover, all skin tiles together.
    ``stage`` is ``"baked"`` (``results/textures``, against the baked raw neutral: baking alone)
    or ``"cleaned"`` (``results/textures_clean``, against the clean neutral).
    """
    est, tru = [], []
    for tile in _tiles(results):
        x, t, region = _estimate_and_truth(results, identity, expression, stage, tile)
        est.append(x[region])
        tru.append(t[region])
    return _corr(np.concatenate(est), np.concatenate(tru))


def wrinkle_residual(results, identity: str, expression: str, stage: str = "cleaned") -> dict:
    """What of an expression's displacement (minus the neutral) the true wrinkles do not explain.

    Over the texels of :func:`wrinkle_corr`, all tiles together: the estimate ``x`` and the
    truth ``t`` are centred, ``gain`` is the least-squares scale of ``t`` in ``x`` and the
    residual is ``x - gain * t`` (so ``residual_share``, its variance over the estimate's, is
    ``1 - corr**2``). ``top5_share`` is the share of the residual's energy in its largest 5 %
    of texels: near 0.05 for noise spread over the face, near 1 for a few blobs.

    Returns
    -------
    dict: ``gain``, ``corr``, ``residual_share``, ``top5_share`` and ``tiles``, tile ->
    (scaled truth, estimate, residual) images (centred; zero outside the texels).
    """
    parts = {tile: _estimate_and_truth(results, identity, expression, stage, tile)
             for tile in _tiles(results)}  # fmt: skip
    x = np.concatenate([p[0][p[2]] for p in parts.values()])
    t = np.concatenate([p[1][p[2]] for p in parts.values()])
    xm, tm = x.mean(), t.mean()
    var_t = float(((t - tm) ** 2).sum())
    gain = float(((x - xm) * (t - tm)).sum() / var_t) if var_t > 0 else 0.0
    r = (x - xm) - gain * (t - tm)
    energy = np.sort(r * r)[::-1]
    tiles = {}
    for tile, (xi, ti, region) in parts.items():
        st = np.where(region, gain * (ti - tm), 0.0)
        sx = np.where(region, xi - xm, 0.0)
        tiles[tile] = (st, sx, sx - st)
    total = float(((x - xm) ** 2).sum())
    return {
        "gain": gain,
        "corr": _corr(x, t),
        "residual_share": float((r * r).sum() / total) if total > 0 else 0.0,
        "top5_share": float(energy[: max(1, len(energy) // 20)].sum() / energy.sum())
        if energy.sum() > 0
        else 0.0,
        "tiles": tiles,
    }


def residual_figure(residual: dict, out_png, title: str = "") -> np.ndarray:
    """Scaled truth | estimate | residual of :func:`wrinkle_residual`, one row per tile.

    Grey is zero; the scale (white and black) is the largest scaled-truth magnitude, the same
    for the three panels. Writes an 8-bit PNG and returns it.
    """
    rows = []
    for st, sx, res in residual["tiles"].values():
        scale = float(np.abs(st).max()) or float(np.abs(sx).max()) or 1.0
        rows.append(np.hstack([np.clip(0.5 + 0.5 * p / scale, 0.0, 1.0) for p in (st, sx, res)]))
    img = (np.vstack(rows) * 255.0 + 0.5).astype(np.uint8)
    img = np.repeat(img[..., None], 3, axis=-1)
    h = max(24, img.shape[0] // 24)
    band = np.full((h, img.shape[1], 3), 255, np.uint8)
    labels = ["true wrinkles (scaled)", "estimate", "residual"]
    w = img.shape[1] // 3
    for i, text in enumerate(labels):
        cv2.putText(band, text, (i * w + 6, int(h * 0.7)), cv2.FONT_HERSHEY_SIMPLEX,
                    h / 40.0, (0, 0, 0), max(1, h // 24), cv2.LINE_AA)  # fmt: skip
    if title:  # right-aligned, after the labels
        fs = h / 48.0
        (tw, _), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, fs, 1)
        cv2.putText(band, title, (img.shape[1] - tw - 6, int(h * 0.7)), cv2.FONT_HERSHEY_SIMPLEX,
                    fs, (80, 80, 80), 1, cv2.LINE_AA)  # fmt: skip
    img = np.vstack([band, img])
    write_image(out_png, img / 255.0)  # 8-bit PNG of [0, 1] values
    return img


def wrinkle_energy(results, identity: str, expression: str) -> float:
    """RMS of the true wrinkle displacement over the coarse region (model units)."""
    vals = []
    for tile in _tiles(results):
        coarse = _gray(os.path.join(results, "masks", f"coarse.{tile}.png")) >= 0.99
        t = _disp(
            os.path.join(
                results, "scans", identity, "truth", expression, f"wrinkle_displacement.{tile}.exr"
            )
        )
        vals.append(t[coarse])
    v = np.concatenate(vals)
    return float(np.sqrt(np.mean(v * v)))


def wrinkle_map_corr(results, identity: str, expressions, temperature: float, share=0.5) -> dict:
    """Per expression: corr(compressed displacement map - neutral, true wrinkles) where it wins.

    The texels are those inside the coarse mask where the expression's softmax weight in the
    compressed map (from the run's tension maps and ``temperature``) is at least ``share``.

    Returns
    -------
    dict expression -> {"corr": float, "texels": int}
    """
    expressions = list(expressions)
    est = {e: [] for e in expressions}
    tru = {e: [] for e in expressions}
    for tile in _tiles(results):
        coarse = _gray(os.path.join(results, "masks", f"coarse.{tile}.png")) >= 0.99
        comp = np.stack(
            [
                read_image(os.path.join(results, "tension_maps", identity, f"{e}.{tile}.exr"))[
                    ..., 0
                ]
                for e in expressions
            ]
        )
        _, w = softmax_weights(comp, temperature)
        m = _disp(
            os.path.join(results, "wrinkles", identity, f"compressed_displacement.{tile}.exr")
        )
        n = _disp(_clean_neutral(results, identity, "displacement", tile))
        for j, e in enumerate(expressions):
            sel = coarse & (w[j] >= share)
            t = _disp(
                os.path.join(
                    results, "scans", identity, "truth", e, f"wrinkle_displacement.{tile}.exr"
                )
            )
            est[e].append((m - n)[sel])
            tru[e].append(t[sel])
    out = {}
    for e in expressions:
        a, b = np.concatenate(est[e]), np.concatenate(tru[e])
        out[e] = {"corr": _corr(a, b) if a.size > 1 else float("nan"), "texels": int(a.size)}
    return out


def render_difference(full_dir, base_dir) -> list[dict]:
    """Per image of a shard: mean and p99 of ``|full - base|`` (0-255) over head pixels.

    Head pixels are those of the segmentation's non-background classes in the ``base`` render.
    """
    meta = pd.read_csv(os.path.join(base_dir, "metadata.csv"))
    rows = []
    for _, r in meta.iterrows():
        name = str(r["image"])
        a = read_image(os.path.join(full_dir, name)).astype(np.float64) * 255.0
        b = read_image(os.path.join(base_dir, name)).astype(np.float64) * 255.0
        seg = read_image(os.path.join(base_dir, name[: -len(".png")] + "_seg.png"))[..., 0]
        head = seg > 0
        d = np.abs(a - b)[..., :3].max(axis=-1)[head]
        rows.append(
            {
                "image": name,
                "mean": float(d.mean()) if d.size else 0.0,
                "p99": float(np.percentile(d, 99)) if d.size else 0.0,
                "expression": r.get("expression_kind", ""),
            }
        )
    return rows


def score_run(results=RESULTS, temperature: float | None = None) -> dict:
    """Every score of a run, per identity with expression scans."""
    out = {}
    scans = os.path.join(results, "scans")
    for identity in sorted(os.listdir(scans)):
        manifest_path = os.path.join(scans, identity, "manifest.json")
        if identity.startswith(".") or not os.path.exists(manifest_path):
            continue
        with open(manifest_path) as fh:
            manifest = json.load(fh)
        expressions = [e for e in manifest["scans"] if e != "neutral"]
        if not expressions or not os.path.exists(os.path.join(results, "masks", identity)):
            continue
        row = {"fine_mask": fine_mask_scores(results, identity), "expressions": {}}
        for e in expressions:
            row["expressions"][e] = {
                "baked": wrinkle_corr(results, identity, e, "baked"),
                "cleaned": wrinkle_corr(results, identity, e, "cleaned"),
                "energy": wrinkle_energy(results, identity, e),
            }
        if temperature is not None and os.path.exists(os.path.join(results, "wrinkles", identity)):
            for e, v in wrinkle_map_corr(results, identity, expressions, temperature).items():
                row["expressions"][e]["map"] = v["corr"]
        out[identity] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m stages.simulate.scores", description=__doc__.splitlines()[0]
    )
    ap.add_argument("results", nargs="?", default=RESULTS)
    ap.add_argument(
        "--temperature", type=float, default=0.05, help="wrinkles.temperature of the run"
    )
    ap.add_argument(
        "--residuals",
        metavar="DIR",
        help="also write DIR/<identity>_<expression>.png: true wrinkles, estimate and residual",
    )
    args = ap.parse_args(argv)
    scores = score_run(args.results, args.temperature)
    for identity, row in scores.items():
        fm = row["fine_mask"]
        print(
            f"{identity}: fine mask IoU {fm['iou']:.3f}, flagged/true {fm['area_ratio']:.2f} "
            f"({fm['flagged']}/{fm['true']} texels), recall {fm['recall']:.3f}, "
            f"precision {fm['precision']:.3f}"
        )
        for e, v in row["expressions"].items():
            extra = f", map {v['map']:.3f}" if "map" in v else ""
            print(
                f"  {e:>10}: corr baked {v['baked']:.3f}, cleaned {v['cleaned']:.3f}{extra}; "
                f"wrinkle rms {10 * v['energy']:.4f} mm"
            )
            if args.residuals:
                res = wrinkle_residual(args.results, identity, e)
                out = os.path.join(args.residuals, f"{identity}_{e}.png")
                os.makedirs(args.residuals, exist_ok=True)
                residual_figure(res, out, f"{identity} {e}")
                print(
                    f"  {'':>10}  residual {100 * res['residual_share']:.0f} % of the "
                    f"estimate's variance, {100 * res['top5_share']:.0f} % of it in the largest "
                    f"5 % of texels: {out}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
