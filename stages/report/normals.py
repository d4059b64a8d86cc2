"""The normals experiment's tables (with paired differences to ``base``) and its figure.

Per test set a table of every variant's U-Net: mean angular error and the shares within
11.25, 22.5 and 30 degrees, over face pixels and over wrinkle pixels
(:mod:`stages.evaluate.normals`); and every variant's difference to ``base`` on the same
images, with a paired bootstrap 95 % interval (:mod:`stages.evaluate.stats`). Written as
Markdown and as HTML (which ``snakemake --report`` shows inline).
"""

from __future__ import annotations

import math
import os

import cv2
import numpy as np
import pandas as pd

from stages.errors import InputError
from stages.evaluate.stats import paired_difference
from stages.io import atomic_path, write_text
from stages.report.tables import MODEL_ORDER, format_markdown, write_html

__all__ = ["write_normal_results", "normals_tables", "write_normals_tables", "write_normals_figure"]

#: Display column -> (metric key, scale, decimals).
COLUMNS = {
    "mean error, face (deg)": ("mean_face", 1.0, 2),
    "< 11.25, face (%)": ("within_11.25_face", 100.0, 1),
    "< 22.5, face (%)": ("within_22.5_face", 100.0, 1),
    "< 30, face (%)": ("within_30_face", 100.0, 1),
    "mean error, wrinkles (deg)": ("mean_wrinkle", 1.0, 2),
    "< 11.25, wrinkles (%)": ("within_11.25_wrinkle", 100.0, 1),
    "< 22.5, wrinkles (%)": ("within_22.5_wrinkle", 100.0, 1),
    "< 30, wrinkles (%)": ("within_30_wrinkle", 100.0, 1),
    "images": ("images", 1.0, 0),
    "with wrinkle pixels": ("wrinkle_images", 1.0, 0),
}
#: Paired differences: label -> metric key (degrees).
PAIRED = {"mean error, face (deg)": "mean_face", "mean error, wrinkles (deg)": "mean_wrinkle"}


def write_normal_results(variant, rows, per_image, csv_path, per_image_path) -> None:
    """One variant's metric rows and its per-image values (long CSV ``set,image,...``)."""
    table = pd.DataFrame(rows)
    table.insert(0, "variant", variant)
    with atomic_path(csv_path) as tmp:
        table.to_csv(tmp, index=False, float_format="%.8g")
    frames = []
    for name, values in per_image.items():
        f = pd.DataFrame(values)
        f.insert(0, "image", np.arange(len(f)))
        f.insert(0, "set", name)
        frames.append(f)
    with atomic_path(per_image_path) as tmp:
        pd.concat(frames, ignore_index=True).to_csv(tmp, index=False, float_format="%.8g")


def _order(names):
    return sorted(names, key=lambda m: (MODEL_ORDER.index(m), m) if m in MODEL_ORDER else (99, m))


def normals_tables(metrics: pd.DataFrame, per_image: dict, seed: int = 0):
    """Per set: (metric table, paired-difference table of display strings, sentence).

    ``metrics``: every variant's rows (``variant``, ``set``, metric keys); ``per_image``:
    variant -> long DataFrame (``set``, ``image``, metric keys).
    """
    out = {}
    for name, group in metrics.groupby("set", sort=True):
        group = group.set_index("variant")
        order = _order(group.index)
        table = pd.DataFrame(index=pd.Index(order, name="variant"))
        for col, (key, scale, dec) in COLUMNS.items():
            v = group.loc[order, key].astype(float) * scale
            table[col] = v.round(dec) if dec else v.round(0).astype("Int64")
        paired, hits = pd.DataFrame(index=pd.Index([], name="variant")), []
        if "base" in per_image:
            ref = per_image["base"]
            ref = ref[ref["set"] == name].set_index("image").sort_index()
            rows = {}
            for variant in order:
                if variant == "base" or variant not in per_image:
                    continue
                other = per_image[variant]
                other = other[other["set"] == name].set_index("image").reindex(ref.index)
                cells = {}
                for label, key in PAIRED.items():
                    d = paired_difference(
                        other[key].to_numpy(float), ref[key].to_numpy(float), seed=seed
                    )
                    if d["n"] == 0:
                        cells[label] = "-"
                        continue
                    star = " *" if d["excludes_zero"] else ""
                    cells[label] = f"{d['mean']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]{star}"
                    if d["excludes_zero"]:
                        word = "lower" if d["mean"] < 0 else "higher"
                        hits.append(f"{variant}'s {label.split(' (')[0]} is {word} than base's")
                rows[variant] = cells
            paired = pd.DataFrame.from_dict(rows, orient="index").rename_axis("variant")
        if hits:
            sentence = f"On {name}, these differences exclude zero: " + "; ".join(hits) + "."
        else:
            sentence = f"On {name}, no difference to base excludes zero."
        out[str(name)] = (table, paired, sentence)
    return out


def write_normals_tables(
    metrics_paths, per_image_paths, html_path, md_path, progress=print, signal: str | None = None
) -> None:
    """Read every variant's results and write the tables as HTML and Markdown.

    ``signal``: a statement of what the wrinkles can change on these metrics
    (:func:`stages.evaluate.normals_bound.wrinkle_signal`), written after the introduction.
    """
    metrics = pd.concat([pd.read_csv(p) for p in metrics_paths], ignore_index=True)
    per_image = {}
    for p in per_image_paths:
        variant = os.path.basename(p).removesuffix("_per_image.csv")
        per_image[variant] = pd.read_csv(p)
    tables = normals_tables(metrics, per_image)
    intro = (
        "Surface normals predicted by one U-Net per render variant. Angular error in degrees "
        "per image, averaged over images; face pixels are skin, brows and lips; wrinkle pixels "
        "are face pixels whose compression weight is at least 0.3. Differences to base: on "
        "the same images, in degrees, with a paired bootstrap 95 % interval (* = it excludes "
        "zero; negative = lower error than base)."
    )
    md, blocks = ["# Normals", "", intro, ""], [(None, intro, None)]
    if signal:
        md += ["## What the wrinkles can change", "", signal, ""]
        blocks.append(("What the wrinkles can change", signal, None))
        progress(signal)
    for name, (table, paired, sentence) in tables.items():
        md.append(format_markdown(name, table))
        blocks.append((name, "", table))
        if len(paired):
            md.append(format_markdown(f"{name}: difference to base", paired, sentence))
            blocks.append((f"{name}: difference to base", sentence, paired))
        progress(sentence)
    write_text(md_path, "\n".join(md))
    write_html(html_path, "Normals", blocks)
    progress(f"normals tables: {len(tables)} sets -> {html_path}, {md_path}")


def _rgb(normals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Unit normals (S, S, 3) as a colour image (0.5 + 0.5 n), grey outside ``mask``."""
    img = np.clip(0.5 + 0.5 * normals, 0.0, 1.0)
    img[~mask] = 0.5
    return img


def write_normals_figure(checkpoints: dict, folders, cfg, out_png, rows: int = 4, progress=print):
    """Rows of test images: input | true normals | base | full | base error | full error.

    The images are those of ``folders`` with the most wrinkle pixels (up to ``rows``); errors
    are drawn 0 (black) to 45 degrees (white) over face pixels.
    """
    from stages.evaluate.normals import (  # imports torch: only for the figure
        angular_error,
        load_normal_set,
        load_normals_checkpoint,
        predict_normals,
        resolve_normals,
    )

    cfg = resolve_normals(cfg)
    data = load_normal_set(folders, int(cfg["crop_size"]), progress, cfg["margin"])
    pick = np.argsort(-data["wrinkle"].sum(axis=(1, 2)), kind="stable")[: int(rows)]
    preds = {}
    for name in ("base", "full"):
        model, _ = load_normals_checkpoint(checkpoints[name])
        preds[name] = predict_normals(model, data["images"][pick])
    lines = []
    for j, i in enumerate(pick):
        face = data["face"][i]
        cells = [
            np.clip(data["images"][i].transpose(1, 2, 0), 0, 1),
            _rgb(data["normals"][i], face),
        ]
        cells += [_rgb(preds[n][j], face) for n in ("base", "full")]
        for n in ("base", "full"):
            err = np.clip(angular_error(preds[n][j], data["normals"][i]) / 45.0, 0, 1)
            cells.append(np.repeat(np.where(face, err, 0.0)[..., None], 3, axis=2))
        lines.append(np.concatenate(cells, axis=1))
    grid = np.concatenate(lines, axis=0).astype(np.float32)
    s = grid.shape[1] // 6
    scale = max(1, int(math.ceil(256 / s)))  # panels of at least 256 px
    grid = cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    header = np.ones((36, grid.shape[1], 3), np.float32)
    labels = ["input", "true normals", "base", "full", "base error", "full error"]
    for k, text in enumerate(labels):
        cv2.putText(
            header, text, (k * s * scale + 8, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2
        )
    page = np.concatenate([header, grid], axis=0)  # display values (sRGB input, data maps)
    with atomic_path(out_png) as tmp:
        if not cv2.imwrite(tmp, (255.0 * page[..., ::-1]).round().astype(np.uint8)):
            raise InputError("cannot write the normals figure", out_png)
    progress(f"normals figure: {len(pick)} images of {len(data['names'])} -> {out_png}")
