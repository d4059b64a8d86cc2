"""Simulate one identity's scan library: raw scans in the real-scan input layout plus truth.

:func:`simulate_identity` builds the identity folder beside its final place
(``out_dir/.<identity>.partial-XXXX``) and renames it into place only when complete; each scan
is written by :func:`stages.simulate.capture.simulate_scan`.

Layout of ``<identity>/``::

    neutral/scan.obj, albedo.exr, displacement.exr, landmarks.json
    neutral/edit_mask.png   (scan UV: the artist's edit layer, texels to repair)
    <expression>/scan.obj, albedo.exr, displacement.exr, landmarks.json
    manifest.json, preview.png
    truth/identity.json
    truth/<scan>/vertices.npy, transform.json, expression.json, artefacts.json
    truth/<scan>/albedo.<tile>.exr, displacement.<tile>.exr
    truth/<scan>/raw_albedo.<tile>.exr, raw_displacement.<tile>.exr
    truth/<scan>/artefacts.<tile>.png, artefacts_scan.png
    truth/<expression>/wrinkle_displacement.<tile>.exr, wrinkle_albedo.<tile>.exr
    truth/<expression>/compression.<tile>.exr   (tension >= 0, unit direction x, y)
    truth/<expression>/tension.npy

The displacement map of a scan is its measured surface height relative to the scan mesh
(whose vertices carry sensor noise), so mesh plus map is the true surface. Scan textures
are ``capture.scan_texel_ratio`` times finer than the model's on the skin, as a scanner's
photographs are finer than the texture a pipeline bakes. The artist-clean neutral is not
written: the pipeline makes it from its own baked neutral and the edit layer, as a studio
does. The manifest's ``wrinkle_energy_mm`` gives, per posed expression, the RMS of the true
wrinkle displacement over the hockey-mask and neck texels.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import tempfile

import numpy as np

from stages.imageio import BackgroundWriter, write_preview_png
from stages.io import sha256

from .capture import ScanJob, simulate_scan
from .config import NEUTRAL, ScanCapture, check_sim_config
from .tiles import ScanSinks, identity_skin
from .truth import write_json

FORMAT_VERSION = 3


def _file_list(root) -> dict[str, str]:
    out = {}
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            full = os.path.join(folder, name)
            out[os.path.relpath(full, root).replace(os.sep, "/")] = sha256(full)
    return out


@contextlib.contextmanager
def _identity_folder(out_dir: str, identity: str):
    """A fresh partial folder beside ``out_dir/<identity>`` that replaces it on success.

    Leftovers of a killed run of this identity are removed first; on any error the partial
    folder is removed and a complete ``out_dir/<identity>`` stays as it was.

    Yields
    ------
    str
        The partial folder (``out_dir/.<identity>.partial-XXXX``).
    """
    os.makedirs(out_dir, exist_ok=True)
    final = os.path.join(out_dir, identity)
    for stale in os.listdir(out_dir):  # left by a killed run of this identity
        if stale.startswith((f".{identity}.partial-", f".{identity}.old-")):
            shutil.rmtree(os.path.join(out_dir, stale), ignore_errors=True)
    partial = tempfile.mkdtemp(prefix=f".{identity}.partial-", dir=out_dir)
    try:
        yield partial
        old = None
        if os.path.exists(final):
            old = tempfile.mkdtemp(prefix=f".{identity}.old-", dir=out_dir)
            os.rmdir(old)
            os.replace(final, old)
        os.replace(partial, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


def simulate_identity(
    model,
    identity: str,
    out_dir,
    *,
    seed: int,
    identity_index: int,
    expressions: dict[str, dict[str, float]],
    texture_size: int = 1024,
    capture: ScanCapture | None = None,
    progress=print,
) -> dict:
    """Simulate the scans of one identity and write ``out_dir/<identity>/`` atomically.

    Parameters
    ----------
    model : FaceModel
    identity : str
        Folder name (``id000``, ...).
    out_dir : path
        Scan library root.
    seed : int
        Config seed; with ``identity_index`` it fixes every random draw.
    identity_index : int
        Index of the identity (see :func:`stages.simulate.identity_table`).
    expressions : dict of str -> dict of str -> float
        Posed expression name -> model shape weights; empty for a neutral-only identity.
    texture_size : int
        Texels per tile edge of every model-UV texture (a power of two).
    capture : ScanCapture, optional
        How the scanner delivers each scan (scan atlas density, mesh format, landmarks,
        subdivisions); :class:`~stages.simulate.config.ScanCapture` defaults when omitted.
    progress : callable
        Receives one line of text per step.

    Returns
    -------
    dict
        The manifest (also written to ``<identity>/manifest.json``).

    Notes
    -----
    The folder's layout and what its maps hold are described in :mod:`stages.simulate.run`.
    """
    capture = ScanCapture() if capture is None else capture
    capture = dataclasses.replace(
        capture,
        scan_texel_ratio=float(capture.scan_texel_ratio),
        subdivisions=int(capture.subdivisions),
    )
    expressions = check_sim_config(
        model,
        expressions=dict(expressions),
        texture_size=texture_size,
        mesh_format=capture.mesh_format,
    )
    out_dir = os.fspath(out_dir)
    with _identity_folder(out_dir, identity) as partial:
        manifest = _simulate_into(
            model,
            identity,
            partial,
            seed=int(seed),
            index=int(identity_index),
            expressions=expressions,
            size=int(texture_size),
            capture=capture,
            progress=progress,
        )
    final = os.path.join(out_dir, identity)
    progress(f"{identity}: wrote {final} ({len(manifest['files'])} files)")
    return manifest


def _simulate_into(
    model,
    identity: str,
    root: str,
    *,
    seed: int,
    index: int,
    expressions: dict,
    size: int,
    capture: ScanCapture,
    progress,
) -> dict:
    """Write every file of one identity under ``root`` (the partial folder)."""
    skin = identity_skin(
        model,
        identity,
        root,
        seed=seed,
        index=index,
        expressions=expressions,
        size=size,
        progress=progress,
    )
    scans = [(NEUTRAL, {})] + list(expressions.items())
    preview, all_stats, energy = {}, {}, {}
    scan_size = None
    # encoding runs on a background thread (OpenImageIO releases the GIL): a second core
    with BackgroundWriter(pending=1) as writer:
        sinks = ScanSinks(writer=writer, neutral_textures={}, preview=preview)
        job = ScanJob(identity, root, capture, sinks, progress)
        for si, (name, weights) in enumerate(scans):  # one scan after another bounds memory
            scan_size, stats, scan_energy = simulate_scan(skin, job, si, name, weights, scan_size)
            all_stats[name] = stats
            if weights:
                energy[name] = scan_energy
    _write_preview(root, preview)
    manifest = {
        "format_version": FORMAT_VERSION,
        "identity": identity,
        "identity_index": index,
        "seed": seed,
        "model": model.name,
        "tiles": skin.tiles,
        "texture_size": size,
        "scan_texture_size": scan_size,
        "mesh_format": capture.mesh_format,
        "scans": [NEUTRAL, *expressions],
        "expressions": expressions,
        "artefacts": all_stats,
        "wrinkle_energy_mm": energy,
        "files": _file_list(root),
    }
    write_json(os.path.join(root, "manifest.json"), manifest)
    with contextlib.suppress(OSError):
        os.chmod(root, 0o755)  # mkdtemp makes the folder private
    return manifest


def _write_preview(root: str, preview: dict) -> None:
    """Write ``preview.png``: raw albedo (scan UV) | clean albedo (model UV) | true wrinkles.

    Parameters
    ----------
    root : str
        The identity's partial folder.
    preview : dict
        ``raw`` and ``clean`` panels, and ``wrinkle`` (panel, depth) when an expression gave
        one.
    """
    panels = [preview["raw"], preview["clean"]]
    if "wrinkle" in preview:
        w, depth = preview["wrinkle"]
        panels.append(np.clip(0.5 + 0.5 * w / depth, 0, 1) ** 2.2)  # grey 0.5 = no wrinkle
    else:
        panels.append(np.full_like(panels[0], 0.5**2.2))
    write_preview_png(os.path.join(root, "preview.png"), np.concatenate(panels, axis=1))
