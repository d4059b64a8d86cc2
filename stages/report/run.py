"""The report stage: every model's metrics -> tables per set, CED plots, figure panels."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import cv2
import pandas as pd

from stages.errors import InputError
from stages.io import atomic_path
from stages.report.closeup import closeup
from stages.report.figures import write_mosaic
from stages.report.plots import draw_ced
from stages.report.tables import MODEL_ORDER, write_tables


def _training_lines(training) -> list[str]:
    summaries = []
    for path in training:
        with open(path, encoding="utf-8") as fh:
            summaries.append(json.load(fh))
    eye = any("eye_losses" in s for s in summaries)  # the eye model's own column
    lines = [
        "| model | training images | epochs | first / last L1 |"
        + (" eye model L1 |" if eye else ""),
        "|---|---:|---:|---:|" + ("---:|" if eye else ""),
    ]
    for s in summaries:
        losses = s.get("losses") or [float("nan")]
        row = (
            f"| {s.get('variant', s.get('set'))} | {s['images']} | {len(s['losses'])} | "
            f"{losses[0]:.4f} / {losses[-1]:.4f} |"
        )
        if eye:
            e = s.get("eye_losses") or [float("nan")]
            row += f" {e[0]:.4f} / {e[-1]:.4f} |"
        lines.append(row)
    return lines


def preview_label(path) -> str:
    """A figure panel's label from its preview's place in ``results/``: the expression of an
    atlas preview, the identity of a wrinkle preview, ``variant (shard)`` of a render shard."""
    parts = os.path.normpath(os.fspath(path)).split(os.sep)
    if len(parts) >= 3 and parts[-3] == "renders":
        return f"{parts[-2]} ({parts[-1]})"
    return parts[-2] if len(parts) >= 2 else parts[-1]


def preview_figures(paths, counts: dict) -> dict:
    """figure -> (paths, labels) from the rule's flat preview inputs and the figures' counts
    (in the same order)."""
    out, start = {}, 0
    for fig, n in counts.items():
        chunk = list(paths[start : start + int(n)])
        out[fig] = (chunk, [preview_label(p) for p in chunk])
        start += int(n)
    if start != len(paths):
        raise InputError(f"report: {len(paths)} preview inputs, the figures count {start}")
    return out


@dataclass(frozen=True)
class ReportInputs:
    """What the report is made of.

    Parameters
    ----------
    metrics, errors : lists of paths
        Every model's metrics CSV and per-image NME CSV (``set,image,nme``), same order.
    training : list of paths
        ``train.json`` of every trained model.
    sets : list of str
        Test set names (a table and a CED plot each, even when empty).
    skipped : dict
        Set or baseline -> why it did not run (listed in summary.md).
    previews : dict
        figure -> (paths, labels); a path that is a folder means its ``contact_sheet.png``.
    split : (train items, test items)
    """

    metrics: list
    errors: list
    training: list
    sets: list
    skipped: dict
    previews: dict
    split: tuple


def _summary_header(training, split) -> str:
    """The head of summary.md: what the metrics are, the split, the training table."""
    train_items, test_items = split
    return "\n".join(
        [
            "# Landmark evaluation",
            "",
            "Metrics as in the paper: NME normalised by the inter-ocular distance (outer eye "
            "corners), FR@10% and AUC@10% of the per-image NME, eyelid point-to-polyline error "
            "(all images, and the blink and wink images) and eye-opening error on the closed "
            "eyes of blink and wink images (percent of the face box diagonal). '-' = the set has "
            "no eyelid truth or no closed eye.",
            "",
            f"Render shards: trained on {', '.join(train_items)}; tested on "
            f"{', '.join(test_items)} of every variant (same sampled faces for every variant).",
            "",
            *_training_lines(training),
            "",
        ]
    )


def _per_image_errors(errors, sets) -> tuple[dict, dict]:
    """``per_model`` (model -> set -> NME array) and ``per_set`` (set -> model -> rows) of the
    per-image NME CSVs."""
    per_model, per_set = {}, {s: {} for s in sets}
    for path in errors:
        name = os.path.basename(path).removesuffix("_nme.csv")
        table = pd.read_csv(path)
        per_model[name] = {k: g["nme"].to_numpy() for k, g in table.groupby("set", sort=False)}
        for k, g in table.groupby("set", sort=False):
            if k in per_set:
                per_set[k][name] = g.reset_index(drop=True)
    return per_model, per_set


def _write_ced_plots(per_model: dict, sets, out_tables) -> None:
    """One CED plot per set, ``out_tables/ced_{set}.png``, models in :data:`MODEL_ORDER`."""
    order = sorted(per_model, key=lambda m: MODEL_ORDER.index(m) if m in MODEL_ORDER else 99)
    for s in sets:
        curves = {m: per_model[m][s] for m in order if s in per_model[m]}
        img = draw_ced(curves, f"CED: {s}")
        out = os.path.join(out_tables, f"ced_{s}.png")
        with atomic_path(out) as tmp:
            if not cv2.imwrite(tmp, img):
                raise InputError("cannot write the CED plot", out)


def _write_figures(previews: dict, out_figures: dict, progress) -> None:
    """The figure mosaics of the previews, one per entry of ``out_figures``; the renders
    figure with the close-up of its strongest-compression image below."""
    for fig, out in out_figures.items():
        paths, labels = previews.get(fig, ([], []))
        below = _render_closeup(paths) if fig == "renders" else None
        paths = [os.path.join(p, "contact_sheet.png") if os.path.isdir(p) else p for p in paths]
        height, columns = {"renders": (384, 1), "wrinkles": (320, 1), "graft": (320, 1)}.get(
            fig, (256, 4)
        )
        write_mosaic(paths, labels, out, height=height, columns=columns, below=below)
        progress(f"figure {fig}: {len(paths)} panels -> {out}")


def _render_closeup(folders):
    """The close-up under the renders figure (:func:`stages.report.closeup.closeup`) from the
    ``base`` and ``full`` shard folders among ``folders``; None without both."""
    by_variant = {os.path.basename(os.path.dirname(os.path.normpath(f))): f for f in folders}
    if not {"base", "full"} <= set(by_variant):
        return None
    return closeup(by_variant["base"], by_variant["full"])


def write_report(inputs: ReportInputs, out_tables, out_figures: dict, progress=print) -> None:
    """Write the tables (CSV, Markdown, summary.md), one CED plot per set and the figures.

    Parameters
    ----------
    inputs : ReportInputs
        Metrics, per-image errors, training summaries, sets, skipped runs, previews, split.
    out_tables : path
        Folder of the tables and CED plots.
    out_figures : dict
        figure -> output path of its mosaic.
    progress : callable
    """
    metrics, sets = inputs.metrics, inputs.sets
    rows = pd.concat([pd.read_csv(p) for p in metrics], ignore_index=True) if metrics else None
    if rows is None or rows.empty:
        rows = pd.DataFrame(columns=["model", "set"])
    train_items, test_items = inputs.split
    header = _summary_header(inputs.training, inputs.split)
    per_model, per_set = _per_image_errors(inputs.errors, sets)
    intro = (
        "NME normalised by the inter-ocular distance; eyelid and eye-opening errors in percent "
        "of the face box diagonal; closed eyes are those of the blink and wink images. "
        f"Trained on the render shards {', '.join(train_items)}, tested on "
        f"{', '.join(test_items)} of every variant."
    )
    written = write_tables(
        rows, out_tables, sets, inputs.skipped, header=header, per_image=per_set, intro=intro
    )
    progress(f"tables: {len(written)} files in {out_tables}")
    _write_ced_plots(per_model, sets, out_tables)
    _write_figures(inputs.previews, out_figures, progress)
