"""The run's report: metric tables like the paper's Tables 1-3, CED plots and figure panels.

* :mod:`stages.report.tables` -- one table per test set (CSV and Markdown), models as rows.
* :mod:`stages.report.plots` -- cumulative error distribution (CED) curves drawn with OpenCV.
* :mod:`stages.report.figures` -- labelled mosaics of the stage previews (tension atlas,
  wrinkle maps, grafting, base vs full contact sheets) for the Snakemake HTML report.
"""

from __future__ import annotations

from stages.lazy import lazy_exports

_EXPORTS = {
    "MODEL_ORDER": ".tables",
    "ced_curve": ".plots",
    "draw_ced": ".plots",
    "format_markdown": ".tables",
    "mosaic": ".figures",
    "set_tables": ".tables",
    "write_mosaic": ".figures",
    "write_tables": ".tables",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
