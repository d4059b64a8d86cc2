"""The run's report: metric tables like the paper's Tables 1-3, CED plots and figure panels.

* :mod:`stages.report.tables` -- one table per test set (CSV and Markdown), models as rows.
* :mod:`stages.report.plots` -- cumulative error distribution (CED) curves drawn with OpenCV.
* :mod:`stages.report.figures` -- labelled mosaics of the stage previews (tension atlas,
  wrinkle maps, grafting, base vs full contact sheets) for the Snakemake HTML report.
"""

from __future__ import annotations

from .figures import mosaic, write_mosaic
from .plots import ced_curve, draw_ced
from .tables import MODEL_ORDER, format_markdown, set_tables, write_tables

__all__ = [
    "MODEL_ORDER",
    "ced_curve",
    "draw_ced",
    "format_markdown",
    "mosaic",
    "set_tables",
    "write_mosaic",
    "write_tables",
]
