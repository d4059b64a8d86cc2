"""Per-set metric tables (the layout of the paper's Tables 1-3) as CSV, Markdown and HTML.

Input: the rows of :func:`stages.evaluate.evaluate.evaluate_model` (one per model and set,
metrics as fractions). Output per set: models as rows (:data:`MODEL_ORDER` first), columns
NME, FR@10%, AUC@10% (percent, percent, fraction), eyelid error over all images and over the
closed-eye (blink and wink) images, and eye-opening error (percent of the box diagonal; "-"
where a set has no eyelid truth or no closed eye).

Beside each set's table, :func:`paired_table` gives every model's difference to ``base`` on the
same images with a paired bootstrap 95 % interval (:mod:`stages.evaluate.stats`).
"""

from __future__ import annotations

import html
import math
import os

import numpy as np
import pandas as pd

from stages.evaluate.stats import paired_difference
from stages.io import atomic_path, write_text

#: Row order of the tables: the paper's ablation, then the baselines trained on real data.
MODEL_ORDER = ("base", "albedo_only", "displacement_only", "full", "dlib")

#: Output column -> (source column, scale, decimals).
DISPLAY = {
    "NME (%)": ("nme", 100.0, 2),
    "FR@10% (%)": ("fr10", 100.0, 1),
    "AUC@10%": ("auc10", 1.0, 3),
    "eyelid (%)": ("eyelid", 100.0, 2),
    "eyelid, closed eyes (%)": ("eyelid_closed", 100.0, 2),
    "eye opening (%)": ("eye_opening", 100.0, 2),
    "images": ("images", 1.0, 0),
    "closed eyes": ("closed_eyes", 1.0, 0),
}


def _model_key(name: str):
    return (MODEL_ORDER.index(name), name) if name in MODEL_ORDER else (len(MODEL_ORDER), name)


def set_tables(rows: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """set name -> table (index: model) with the :data:`DISPLAY` columns, rounded."""
    out = {}
    for name, group in rows.groupby("set", sort=True):
        group = group.set_index("model")
        order = sorted(group.index, key=_model_key)
        table = pd.DataFrame(index=pd.Index(order, name="model"))
        for col, (src, scale, dec) in DISPLAY.items():
            if src not in group.columns:  # metrics written before the column existed
                group[src] = float("nan")
            values = group.loc[order, src].astype(float) * scale
            table[col] = values.round(dec) if dec else values.round(0).astype("Int64")
        out[str(name)] = table
    return out


def _cell(v) -> str:
    if v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return str(v)


def format_markdown(name: str, table: pd.DataFrame, note: str = "") -> str:
    """One set's table as a Markdown section."""
    cols = ["model", *table.columns]
    lines = [f"## {name}", ""]
    if note:
        lines += [note, ""]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "|".join("---" if c == "model" else "---:" for c in cols) + "|")
    for model, row in table.iterrows():
        lines.append("| " + " | ".join([str(model), *(_cell(v) for v in row.values)]) + " |")
    return "\n".join(lines) + "\n"


#: Paired-difference columns: label -> (per-image column, closed-eye images only).
PAIRED = {
    "NME": ("nme", False),
    "eyelid error": ("eyelid", False),
    "eyelid error, closed eyes": ("eyelid", True),
}


def paired_table(per_image: dict, reference: str = "base", seed: int = 0) -> pd.DataFrame:
    """Every model's difference to ``reference`` on one set, with paired 95 % intervals.

    Parameters
    ----------
    per_image : dict
        model -> DataFrame of that set's per-image values (``image`` and the columns of
        :data:`stages.evaluate.evaluate.PER_IMAGE`), the same images for every model.
    reference : str
        The model the others are compared with.

    Returns
    -------
    DataFrame (index: model) with per :data:`PAIRED` label the mean difference, interval and
    whether it excludes zero (percent of the metric's normaliser), and the number of pairs.
    Empty when the reference is missing.
    """
    if reference not in per_image:
        return pd.DataFrame()
    ref = per_image[reference].set_index("image").sort_index()
    rows = {}
    for model in sorted(per_image, key=_model_key):
        if model == reference:
            continue
        other = per_image[model].set_index("image").reindex(ref.index)
        row = {}
        for label, (col, closed_only) in PAIRED.items():
            a = other[col].to_numpy(float) if col in other else np.full(len(ref), np.nan)
            b = ref[col].to_numpy(float) if col in ref else np.full(len(ref), np.nan)
            if closed_only:
                keep = (
                    ref["closed"].to_numpy(float) > 0.5
                    if "closed" in ref
                    else np.zeros(len(ref), bool)
                )
                a, b = a[keep], b[keep]
            d = paired_difference(100.0 * a, 100.0 * b, seed=seed)
            row[f"{label}: difference"] = d["mean"]
            row[f"{label}: 95 % interval"] = (d["low"], d["high"])
            row[f"{label}: excludes 0"] = d["excludes_zero"]
            row[f"{label}: images"] = d["n"]
        rows[model] = row
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("model")


def _signed(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:+.2f}"


def paired_cells(table: pd.DataFrame) -> pd.DataFrame:
    """The paired table as display strings: ``+0.12 [-0.03, +0.27]``, a star where the
    interval excludes zero."""
    out = pd.DataFrame(index=table.index)
    for label in PAIRED:
        cells = []
        for _, r in table.iterrows():
            low, high = r[f"{label}: 95 % interval"]
            if math.isnan(r[f"{label}: difference"]):
                cells.append("-")
                continue
            star = " *" if r[f"{label}: excludes 0"] else ""
            cells.append(
                f"{_signed(r[f'{label}: difference'])} [{_signed(low)}, {_signed(high)}]{star}"
            )
        out[f"{label} (n = {int(table[f'{label}: images'].max()) if len(table) else 0})"] = cells
    return out


def paired_sentence(name: str, table: pd.DataFrame, reference: str = "base") -> str:
    """One plain sentence: which differences to ``reference`` exclude zero on this set."""
    hits = []
    for model, r in table.iterrows():
        for label in PAIRED:
            if r[f"{label}: excludes 0"]:
                word = "lower" if r[f"{label}: difference"] < 0 else "higher"
                hits.append(f"{model}'s {label} is {word} than {reference}'s")
    if not hits:
        return (
            f"On {name}, no difference to {reference} excludes zero: the test images do not "
            "tell the variants apart."
        )
    return f"On {name}, these differences exclude zero: " + "; ".join(hits) + "."


_CSS = (
    "body{font-family:sans-serif;margin:1.5em;max-width:1100px}"
    "table{border-collapse:collapse;margin:0.5em 0 1.5em}"
    "th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}"
    "th:first-child,td:first-child{text-align:left}th{background:#eee}"
)


def html_table(table: pd.DataFrame) -> str:
    """A table (index = first column) as an HTML ``<table>``, every cell escaped."""
    head = "".join(
        f"<th>{html.escape(str(c))}</th>" for c in [table.index.name or "", *table.columns]
    )
    body = []
    for idx, row in table.iterrows():
        cells = [str(idx), *(_cell(v) for v in row.values)]
        body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def write_html(path, title: str, blocks) -> None:
    """A standalone HTML page: ``blocks`` are (heading, paragraph text, table or None)."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]  # fmt: skip
    for heading, text, table in blocks:
        if heading:
            parts.append(f"<h2>{html.escape(heading)}</h2>")
        if text:
            parts.append(f"<p>{html.escape(text)}</p>")
        if table is not None:
            parts.append(html_table(table))
    parts.append("</body></html>\n")
    write_text(path, "".join(parts))


def write_tables(
    rows: pd.DataFrame,
    out_dir,
    sets,
    skipped: dict | None = None,
    header="",
    per_image: dict | None = None,
    intro: str = "",
) -> list:
    """Write ``<out_dir>/<set>.csv`` and ``.md`` for every set, ``summary.md`` and
    ``summary.html`` (every table, for the report).

    A set in ``sets`` without rows (e.g. empty) gets a table with no models, so the output
    list is the same whatever the data. With ``per_image`` (set -> model -> per-image
    DataFrame) every set also gets its paired differences to ``base``
    (``<set>_paired.csv``, a section of the Markdown and the HTML, and one sentence saying
    which differences exclude zero).

    Returns
    -------
    list of written paths
    """
    tables = set_tables(rows) if len(rows) else {}
    written, sections = [], [header] if header else []
    blocks = [(None, intro, None)] if intro else []
    for name in sets:
        table = tables.get(name, pd.DataFrame(columns=list(DISPLAY)).rename_axis("model"))
        csv_path = os.path.join(out_dir, f"{name}.csv")
        with atomic_path(csv_path) as tmp:
            table.to_csv(tmp)
        md = format_markdown(name, table)
        blocks.append((name, "", table))
        paired = paired_table((per_image or {}).get(name, {}))
        if per_image is not None:
            paired_path = os.path.join(out_dir, f"{name}_paired.csv")
            with atomic_path(paired_path) as tmp:
                paired.to_csv(tmp, float_format="%.6g")
            written.append(paired_path)
        if len(paired):
            cells = paired_cells(paired)
            sentence = paired_sentence(name, paired)
            note = (
                "Difference to base on the same images (percentage points; 95 % paired "
                "bootstrap interval; * = the interval excludes zero). " + sentence
            )
            md += "\n" + format_markdown(f"{name}: difference to base", cells, note)
            blocks.append((f"{name}: difference to base", note, cells))
        write_text(os.path.join(out_dir, f"{name}.md"), md)
        written += [csv_path, os.path.join(out_dir, f"{name}.md")]
        sections.append(md)
    if skipped:
        text = "\n".join(f"- {k}: {v}" for k, v in sorted(skipped.items()))
        sections.append("## Skipped\n\n" + text + "\n")
        blocks.append(("Skipped", "; ".join(f"{k}: {v}" for k, v in sorted(skipped.items())), None))
    summary = os.path.join(out_dir, "summary.md")
    write_text(summary, "\n".join(sections))
    html_path = os.path.join(out_dir, "summary.html")
    write_html(html_path, "Landmark evaluation", blocks)
    written += [summary, html_path]
    return written
