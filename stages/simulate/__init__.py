"""Scan simulator: a scan library in the real-scan input layout, from any face model, plus truth.

Public API
----------
- :func:`simulate_identity` writes ``out_dir/<identity>/`` atomically and returns its manifest;
  :class:`ScanCapture` groups how the scanner delivers each scan.
- :func:`identity_table`, :func:`check_sim_config`, :data:`DEFAULT_POSED_EXPRESSIONS`.
- Readers: :func:`read_manifest`, :func:`load_truth`, :func:`scan_paths`, :func:`truth_paths`,
  :func:`to_model_frame`, :func:`to_scan_frame`.
"""

from __future__ import annotations

from stages.lazy import lazy_exports

_EXPORTS = {
    "DEFAULT_POSED_EXPRESSIONS": ".config",
    "NEUTRAL": ".config",
    "STAGE_ID": ".config",
    "ScanCapture": ".config",
    "check_sim_config": ".config",
    "identity_table": ".config",
    "load_truth": ".truth",
    "read_manifest": ".truth",
    "scan_paths": ".truth",
    "simulate_identity": ".run",
    "to_model_frame": ".truth",
    "to_scan_frame": ".truth",
    "truth_paths": ".truth",
    "verify_manifest": ".truth",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
