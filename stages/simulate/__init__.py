"""Scan simulator: a scan library in the real-scan input layout, from any face model, plus truth.

Public API
----------
- :func:`simulate_identity` writes ``out_dir/<identity>/`` atomically and returns its manifest.
- :func:`identity_table`, :func:`check_sim_config`, :data:`DEFAULT_POSED_EXPRESSIONS`.
- Readers: :func:`read_manifest`, :func:`load_truth`, :func:`scan_paths`, :func:`truth_paths`,
  :func:`to_model_frame`, :func:`to_scan_frame`.
"""

from __future__ import annotations

from .config import (
    DEFAULT_POSED_EXPRESSIONS,
    NEUTRAL,
    STAGE_ID,
    check_sim_config,
    identity_table,
)
from .run import simulate_identity
from .truth import (
    load_truth,
    read_manifest,
    scan_paths,
    to_model_frame,
    to_scan_frame,
    truth_paths,
    verify_manifest,
)

__all__ = [
    "DEFAULT_POSED_EXPRESSIONS",
    "NEUTRAL",
    "STAGE_ID",
    "check_sim_config",
    "identity_table",
    "load_truth",
    "read_manifest",
    "scan_paths",
    "simulate_identity",
    "to_model_frame",
    "to_scan_frame",
    "truth_paths",
    "verify_manifest",
]
