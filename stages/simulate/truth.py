"""Readers of a simulated identity folder: manifest, scan inputs and ground truth.

The pipeline reads only the scan inputs (:func:`scan_paths`); tests and evaluation read the
``truth/`` folder through :func:`load_truth` and :func:`truth_paths`. :func:`write_json` writes
the folder's JSON files as the simulator lays them out.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np

from stages.errors import InputError
from stages.io import write_text

from .scan import apply_pose, invert_pose


def write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON with sorted keys, atomically."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def _read_json(path):
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("file does not exist", path)
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError) as exc:
        raise InputError(f"not a readable JSON file ({exc})", path) from exc


def read_manifest(identity_dir) -> dict:
    """The ``manifest.json`` of a simulated identity folder.

    Returns
    -------
    dict with ``identity``, ``scans`` (neutral first), ``expressions`` (name -> shape weights),
    ``tiles``, ``texture_size``, ``seed``, ``mesh_format``, ``files`` (relative path -> sha256).
    """
    return _read_json(os.path.join(os.fspath(identity_dir), "manifest.json"))


def verify_manifest(identity_dir) -> list[str]:
    """Relative paths whose sha256 no longer matches the manifest (missing files included)."""
    identity_dir = os.fspath(identity_dir)
    bad = []
    for rel, digest in read_manifest(identity_dir)["files"].items():
        path = os.path.join(identity_dir, rel)
        if not os.path.exists(path):
            bad.append(rel)
            continue
        with open(path, "rb") as fh:
            if hashlib.sha256(fh.read()).hexdigest() != digest:
                bad.append(rel)
    return bad


def scan_paths(identity_dir, scan: str, mesh_format: str = "obj", tiles=()) -> dict:
    """Paths of one scan's pipeline inputs.

    Returns
    -------
    dict with ``mesh``, ``albedo``, ``displacement``, ``landmarks`` and, for the neutral scan,
    ``clean_albedo`` / ``clean_displacement``: dicts tile -> path.
    """
    d = os.path.join(os.fspath(identity_dir), scan)
    out = {
        "mesh": os.path.join(d, f"scan.{mesh_format}"),
        "albedo": os.path.join(d, "albedo.exr"),
        "displacement": os.path.join(d, "displacement.exr"),
        "landmarks": os.path.join(d, "landmarks.json"),
    }
    if tiles:
        out["clean_albedo"] = {t: os.path.join(d, f"clean_albedo.{t}.exr") for t in tiles}
        out["clean_displacement"] = {
            t: os.path.join(d, f"clean_displacement.{t}.exr") for t in tiles
        }
    return out


def truth_paths(identity_dir, scan: str, tiles) -> dict:
    """Paths of one scan's truth files; per-tile entries are dicts tile -> path."""
    d = os.path.join(os.fspath(identity_dir), "truth", scan)
    per_tile = (
        "albedo",
        "displacement",
        "raw_albedo",
        "raw_displacement",
        "artefacts",
        "wrinkle_displacement",
        "wrinkle_albedo",
        "compression",
    )
    out = {}
    for key in per_tile:
        ext = "png" if key == "artefacts" else "exr"
        out[key] = {t: os.path.join(d, f"{key}.{t}.{ext}") for t in tiles}
    for key, name in (
        ("vertices", "vertices.npy"),
        ("transform", "transform.json"),
        ("expression", "expression.json"),
        ("tension", "tension.npy"),
        ("artefacts_scan", "artefacts_scan.png"),
        ("artefact_stats", "artefacts.json"),
    ):
        out[key] = os.path.join(d, name)
    return out


def load_truth(identity_dir, scan: str | None = None) -> dict:
    """Ground truth of an identity, or of one of its scans.

    Parameters
    ----------
    identity_dir : path
    scan : str, optional
        ``neutral`` or an expression name; ``None`` gives the identity parameters only.

    Returns
    -------
    dict
        Without ``scan``: the contents of ``truth/identity.json``. With it: ``vertices`` (V, 3)
        model frame before the pose, ``transform`` (``R`` (3, 3), ``t`` (3,), ``scale``),
        ``weights`` (shape -> weight), ``tension`` ((V,) or None for the neutral) and
        ``paths`` (:func:`truth_paths`).
    """
    identity_dir = os.fspath(identity_dir)
    if scan is None:
        return _read_json(os.path.join(identity_dir, "truth", "identity.json"))
    manifest = read_manifest(identity_dir)
    if scan not in manifest["scans"]:
        raise InputError(
            f"no scan {scan!r} in this identity; it has: " + ", ".join(manifest["scans"]),
            identity_dir,
        )
    paths = truth_paths(identity_dir, scan, manifest["tiles"])
    tr = _read_json(paths["transform"])
    transform = {
        "R": np.asarray(tr["R"], dtype=np.float64),
        "t": np.asarray(tr["t"], dtype=np.float64),
        "scale": float(tr["scale"]),
    }
    tension = np.load(paths["tension"]) if os.path.exists(paths["tension"]) else None
    return {
        "vertices": np.load(paths["vertices"]),
        "transform": transform,
        "weights": _read_json(paths["expression"])["weights"],
        "tension": tension,
        "paths": paths,
    }


def to_scan_frame(points, transform) -> np.ndarray:
    """Model-frame points to the scan frame: ``scale * R @ p + t``, ``(N, 3) -> (N, 3)``."""
    return apply_pose(np.asarray(points, dtype=np.float64), transform)


def to_model_frame(points, transform) -> np.ndarray:
    """Scan-frame points back to the model frame (inverse of :func:`to_scan_frame`)."""
    return invert_pose(np.asarray(points, dtype=np.float64), transform)
