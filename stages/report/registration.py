"""Registration QA: one row per registered scan, as a CSV and an HTML table for the report.

Every row comes from the scan's registration report (``results/registered/<id>/<scan>.json``):
the landmark residual after the rigid alignment and after the fit (RMS, percent of the face
diagonal, after a landmarks-only similarity; empty without landmarks), the face coverage, the
median and 95th-percentile face residual, the share of covered face vertices farther from the
scan than ``far_percent`` of the diagonal, and the quality gate's verdict (``passed``, or the
failed checks of a registration written with ``registration.on_fail: warn``).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd

from stages.errors import InputError
from stages.io import write_text
from stages.register.phases import FAR_PERCENT

from .tables import write_html

__all__ = ["registration_rows", "write_registration_qa"]

COLUMNS = [
    "identity",
    "scan",
    "kind",
    "landmarks rigid %",
    "landmarks fit %",
    "face coverage",
    "residual median %",
    "residual p95 %",
    "far share",
    "gate",
]


#: Decimals of the HTML page's columns (the CSV keeps four significant digits).
DECIMALS = {
    "landmarks rigid %": 2,
    "landmarks fit %": 2,
    "face coverage": 3,
    "residual median %": 4,
    "residual p95 %": 4,
    "far share": 3,
}


def _number(x):
    return np.nan if x is None else float(x)


def registration_rows(reports) -> pd.DataFrame:
    """The QA table of the registration reports ``reports`` (paths ``.../<id>/<scan>.json``).

    Raises
    ------
    InputError
        A report that cannot be read or lacks a key (named).
    """
    rows = []
    for path in reports:
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as fh:
                doc = json.load(fh)
            gate = doc.get("gate", {})
            metrics = gate.get("metrics", {})
            rigid, fit = metrics.get("rigid", {}), metrics.get("fit", {})
            rows.append(
                {
                    "identity": os.path.basename(os.path.dirname(path)),
                    "scan": os.path.splitext(os.path.basename(path))[0],
                    "kind": doc["kind"],
                    "landmarks rigid %": _number(rigid.get("landmark_rigid_residual_percent")),
                    "landmarks fit %": _number(fit.get("landmark_residual_percent")),
                    "face coverage": _number(doc["coverage_face"]),
                    "residual median %": _number(doc["residual_median_percent"]),
                    "residual p95 %": _number(doc["residual_p95_percent"]),
                    "far share": _number(doc.get("far_share_face")),
                    "gate": "passed"
                    if gate.get("passed", True)
                    else "failed: " + ", ".join(gate.get("failed", [])),
                }
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"cannot read the registration report ({exc!r})", path) from None
    return pd.DataFrame(rows, columns=COLUMNS)


def write_registration_qa(reports, csv_path, html_path) -> pd.DataFrame:
    """Write the QA table as CSV and as an HTML page (the report's Registration category)."""
    table = registration_rows(reports)
    write_text(csv_path, table.to_csv(index=False, float_format="%.4g"))
    flagged = int((table["gate"] != "passed").sum())
    text = (
        f"{len(table)} registrations, {flagged} flagged by the quality gate. Landmark residuals: "
        "RMS distance after a landmarks-only similarity, percent of the face diagonal, against "
        "the starting shape (rigid) and the fitted face (fit); empty without landmarks. Far "
        f"share: covered face vertices farther than {FAR_PERCENT:g}% of the diagonal from the "
        "scan."
    )
    shown = table.round(DECIMALS).set_index("identity")  # as many digits as a reader uses
    write_html(html_path, "Registration QA", [("", text, shown)])
    return table
