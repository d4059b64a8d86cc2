"""Per-set metric tables (the layout of the paper's Tables 1-3) as CSV and Markdown.

Input: the rows of :func:`stages.evaluate.evaluate.evaluate_model` (one per model and set,
metrics as fractions). Output per set: models as rows (:data:`MODEL_ORDER` first), columns
NME, FR@10%, AUC@10% (percent, percent, fraction), eyelid and eye-opening error (percent of
the box diagonal; "-" where a set has no eyelid truth or no closed eye).
"""

from __future__ import annotations

import math
import os

import pandas as pd

from stages.io import atomic_path, write_text

#: Row order of the tables: the paper's ablation, then the baselines trained on real data.
MODEL_ORDER = ("base", "albedo_only", "displacement_only", "full", "dlib")

#: Output column -> (source column, scale, decimals).
DISPLAY = {
    "NME (%)": ("nme", 100.0, 2),
    "FR@10% (%)": ("fr10", 100.0, 1),
    "AUC@10%": ("auc10", 1.0, 3),
    "eyelid (%)": ("eyelid", 100.0, 2),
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


def write_tables(rows: pd.DataFrame, out_dir, sets, skipped: dict | None = None, header="") -> list:
    """Write ``<out_dir>/<set>.csv`` and ``.md`` for every set in ``sets`` and ``summary.md``.

    A set in ``sets`` without rows (e.g. empty) gets a table with no models, so the output
    list is the same whatever the data.

    Returns
    -------
    list of written paths
    """
    tables = set_tables(rows) if len(rows) else {}
    written, sections = [], [header] if header else []
    for name in sets:
        table = tables.get(name, pd.DataFrame(columns=list(DISPLAY)).rename_axis("model"))
        csv_path = os.path.join(out_dir, f"{name}.csv")
        with atomic_path(csv_path) as tmp:
            table.to_csv(tmp)
        md = format_markdown(name, table)
        write_text(os.path.join(out_dir, f"{name}.md"), md)
        written += [csv_path, os.path.join(out_dir, f"{name}.md")]
        sections.append(md)
    if skipped:
        sections.append(
            "## Skipped\n\n" + "\n".join(f"- {k}: {v}" for k, v in sorted(skipped.items())) + "\n"
        )
    summary = os.path.join(out_dir, "summary.md")
    write_text(summary, "\n".join(sections))
    written.append(summary)
    return written
