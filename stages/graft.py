"""Wrinkle grafting for identities without expression scans (the paper's "Identities With
Missing Expression Scans").

For a target identity, the source is the identity with wrinkle maps whose clean neutral albedo
is closest, by mean squared error over the coarse mask (hockey mask + neck)::

    mse(target, cand) = sum_tiles sum_texels m * mean_rgb((a_target - a_cand)^2)
                        / sum_tiles sum_texels m

with ``m`` the coarse mask values in [0, 1] (resized bilinearly to the texture size if it was
made at another size). Ties go to the identity name that sorts first. With ``k > 1`` the source
is drawn uniformly among the ``k`` nearest from a ``numpy.random.default_rng`` seeded by
(config seed, this stage, target identity), so it is the same at any ``--cores``.

The source's wrinkle effect is added to the target's neutral, for all four maps::

    target_map = target_neutral + (source_map - source_neutral)

Albedo is clipped to [0, 1]. Displacement is **not** clipped: it is a signed height with no
natural range, and clipping to the source's range would cut genuine target detail where the
target's neutral is deeper or higher than the source's.

Files: ``run_select_source`` writes a small JSON (the choice and the whole MSE table);
``run_graft`` writes ``results/wrinkles/{target}/{compressed,expanded}_{albedo,displacement}
.{tile}.exr``, ``manifest.json`` (source: grafted-from) and ``preview.png`` (source map,
difference, result).
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from stages.errors import InputError
from stages.imageio import read_image, write_image, write_preview_png
from stages.io import sha256, staged_writes, write_text
from stages.layout import MAP_NAMES
from stages.panels import colour_bar, grid, panel

__all__ = [
    "STAGE_ID",
    "graft_rng",
    "mse_table",
    "select_source",
    "select_sources",
    "graft",
    "run_select_source",
    "GraftFiles",
    "run_graft",
]

STAGE_ID = zlib.crc32(b"graft")


def graft_rng(seed: int, identity: str) -> np.random.Generator:
    """The generator of one target identity: seeded by (seed, stage, identity name)."""
    return np.random.default_rng([int(seed), STAGE_ID, zlib.crc32(identity.encode())])


def _image(value, channels=None, size=None) -> np.ndarray:
    """An array as float32 (H, W, C), or a path read with :func:`read_image`."""
    if isinstance(value, (str, os.PathLike)):
        return read_image(value, channels=channels, size=size)
    a = np.asarray(value, dtype=np.float32)
    return a[..., None] if a.ndim == 2 else a


def _mask(value, shape) -> np.ndarray:
    m = _image(value)[..., 0]
    if m.shape != shape:
        m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return np.clip(m, 0.0, 1.0).astype(np.float64)


def mse_table(target: Mapping, candidates: Mapping, coarse: Mapping) -> dict:
    """Coarse-masked MSE of the target's neutral albedo against every candidate's.

    Parameters
    ----------
    target : dict of tile -> (S, S, 3) array or path
    candidates : dict of identity -> dict of tile -> (S, S, 3) array or path
        Paths are read one at a time (bounded memory with many 4096 px candidates).
    coarse : dict of tile -> (H, W) or (H, W, 1) mask in [0, 1], or path

    Returns
    -------
    dict of identity -> float
    """
    tiles = sorted(target)
    tgt = {t: _image(target[t], channels=3) for t in tiles}
    masks = {}
    for t in tiles:
        if t not in coarse:
            raise InputError(f"no coarse mask for tile {t}")
        masks[t] = _mask(coarse[t], tgt[t].shape[:2])
    total = sum(float(m.sum()) for m in masks.values())
    if total <= 0:
        raise InputError("the coarse mask is empty: no texels to compare neutral albedos on")
    table = {}
    for name in sorted(candidates):  # one candidate identity at a time
        acc = 0.0
        for t in tiles:
            if t not in candidates[name]:
                raise InputError(f"candidate {name!r} has no neutral albedo for tile {t}")
            img = _image(candidates[name][t], channels=3, size=tgt[t].shape[:2])
            if img.shape != tgt[t].shape:
                raise ValueError(f"candidate {name!r} tile {t}: {img.shape} != {tgt[t].shape}")
            d = np.square(img - tgt[t], dtype=np.float32).mean(axis=2, dtype=np.float64)
            acc += float(np.einsum("ij,ij->", d, masks[t]))
        table[name] = acc / total
    return table


def select_source(
    target_neutral_albedo: Mapping,
    candidates: Mapping,
    coarse: Mapping,
    k: int = 1,
    rng: np.random.Generator | None = None,
) -> tuple[str, dict]:
    """The source identity of a graft and the MSE table it was chosen from.

    Parameters
    ----------
    target_neutral_albedo : dict of tile -> (S, S, 3) array or path
    candidates : dict of identity -> dict of tile -> (S, S, 3) array or path
        Identities with wrinkle maps (the target itself is skipped if present).
    coarse : dict of tile -> mask array or path
    k : int
        1 picks the nearest; k > 1 draws uniformly among the k nearest.
    rng : numpy.random.Generator
        Required when ``k > 1`` (see :func:`graft_rng`).

    Returns
    -------
    source : str
    table : dict of identity -> float (MSE)
    """
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if not candidates:
        raise InputError("no candidate source identities (none has expression scans)")
    table = mse_table(target_neutral_albedo, candidates, coarse)
    ranked = sorted(table, key=lambda n: (table[n], n))
    if k == 1:
        return ranked[0], table
    if rng is None:
        raise ValueError("k > 1 needs a seeded rng (stages.graft.graft_rng)")
    pool = ranked[: min(k, len(ranked))]
    return pool[int(rng.integers(len(pool)))], table


def select_sources(
    targets: Mapping, candidates: Mapping, coarse: Mapping, k: int = 1, seed: int = 0
) -> dict:
    """:func:`select_source` for several targets, each with its own :func:`graft_rng`.

    Parameters
    ----------
    targets : dict of identity -> dict of tile -> albedo array or path
    candidates, coarse, k : as :func:`select_source`
    seed : int
        Config seed.

    Returns
    -------
    dict of target -> {"source": str, "mse": float, "table": dict}
    """
    out = {}
    for name in sorted(targets):  # one target after another
        cands = {c: v for c, v in candidates.items() if c != name}
        src, table = select_source(targets[name], cands, coarse, k, graft_rng(seed, name))
        out[name] = {"source": src, "mse": table[src], "table": table}
    return out


def graft(target_neutral, source_neutral, source_map, clip: tuple | None = None) -> np.ndarray:
    """``target_neutral + (source_map - source_neutral)``, optionally clipped.

    Parameters
    ----------
    target_neutral, source_neutral, source_map : (S, S, C) float
    clip : (lo, hi), optional
        ``(0, 1)`` for albedo; None (displacement) leaves values unclipped.

    Returns
    -------
    (S, S, C) float32
    """
    tn = np.asarray(target_neutral, dtype=np.float32)
    sn = np.asarray(source_neutral, dtype=np.float32)
    sm = np.asarray(source_map, dtype=np.float32)
    if not tn.shape == sn.shape == sm.shape:
        raise ValueError(
            f"target neutral {tn.shape}, source neutral {sn.shape} and source map {sm.shape} "
            "must have the same shape"
        )
    out = sm - sn
    out += tn
    if clip is not None:
        np.clip(out, clip[0], clip[1], out=out)
    return out


def run_select_source(
    target: str,
    target_albedo: Mapping,
    candidate_albedo: Mapping,
    coarse: Mapping,
    output,
    *,
    k: int = 1,
    seed: int = 0,
    progress=print,
) -> dict:
    """Choose the source of one target and write the choice as a small JSON.

    Parameters
    ----------
    target : str
    target_albedo : dict of tile -> path
        The target's clean neutral albedo.
    candidate_albedo : dict of identity -> dict of tile -> path
        Clean neutral albedos of the identities with expression scans.
    coarse : dict of tile -> path
        ``results/masks/coarse.{tile}.png``.
    output : path
        ``results/graft/{target}.json``: ``target``, ``source``, ``mse``, ``table``, ``k``,
        ``seed``. Written byte-identically for identical inputs (no time stamps), so a rerun
        that chooses the same source leaves a file Snakemake sees as unchanged.

    Returns
    -------
    dict (the JSON)
    """
    progress = progress or (lambda *_: None)
    cands = {c: v for c, v in candidate_albedo.items() if c != target}
    source, table = select_source(target_albedo, cands, coarse, k, graft_rng(seed, target))
    doc = {
        "target": target,
        "source": source,
        "mse": table[source],
        "table": table,
        "k": int(k),
        "seed": int(seed),
    }
    write_text(output, json.dumps(doc, indent=2, sort_keys=True) + "\n")
    progress(f"{target}: source {source} (MSE {table[source]:.6g} among {len(table)})")
    return doc


@dataclass(frozen=True)
class GraftFiles:
    """The files of one graft.

    Parameters
    ----------
    target_neutral, source_neutral : dict with ``albedo`` and ``displacement``, each a dict of
        tile -> path (clean neutral textures).
    source_maps : dict of map name -> dict of tile -> path
        The source's four wrinkle maps (:data:`stages.wrinkles.MAP_NAMES`).
    outputs : dict of map name -> dict of tile -> path
    manifest, preview : path
    source_manifest : path, optional
        The source's wrinkle ``manifest.json``: its parameters are copied into the target's.
    """

    target_neutral: Mapping
    source_neutral: Mapping
    source_maps: Mapping
    outputs: Mapping
    manifest: object
    preview: object
    source_manifest: object = None


def _read_selection(selection, target: str) -> dict:
    """The selection of :func:`run_select_source` for ``target`` (a path or its content)."""
    sel_path = None
    if not isinstance(selection, Mapping):
        sel_path = os.fspath(selection)
        try:
            with open(sel_path, encoding="utf-8") as fh:
                selection = json.load(fh)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read the graft selection ({exc})", sel_path) from exc
    if selection.get("target", target) != target:
        raise InputError(f"selection is for {selection.get('target')!r}, not {target!r}", sel_path)
    return selection


def _source_parameters(source_manifest) -> dict | None:
    """The wrinkle parameters of the source's manifest, or None without one."""
    if source_manifest is None:
        return None
    try:
        with open(source_manifest, encoding="utf-8") as fh:
            src_doc = json.load(fh)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read ({exc})", source_manifest) from exc
    return {k: src_doc.get(k) for k in ("expressions", "temperature", "tension_params", "formula")}


def _graft_tiles(files: GraftFiles, tiles: list, stage, inputs: list) -> dict:
    """Graft and write every tile's four maps, one tile after another.

    ``inputs`` receives every path read; returns the preview images of the first tile's
    compressed albedo (``source map``, ``difference``, ``result``).
    """
    previews = {}
    for t in tiles:  # one tile after another
        for kind, channels, clip in (("albedo", 3, (0.0, 1.0)), ("displacement", 1, None)):
            tn_path = files.target_neutral[kind][t]
            tn = read_image(tn_path, channels=channels)
            size = tn.shape[:2]
            sn_path = files.source_neutral[kind][t]
            sn = read_image(sn_path, channels=channels, size=size)
            inputs += [os.fspath(tn_path), os.fspath(sn_path)]
            for m in MAP_NAMES:
                if not m.endswith(kind):
                    continue
                sm_path = files.source_maps[m][t]
                sm = read_image(sm_path, channels=channels, size=size)
                inputs.append(os.fspath(sm_path))
                out = graft(tn, sn, sm, clip)
                write_image(stage(files.outputs[m][t]), out)
                if m == "compressed_albedo" and t == tiles[0]:
                    previews = {"source map": sm, "difference": sm - sn, "result": out}
    return previews


def _graft_preview(previews: dict, source: str, target: str, preview_size: int) -> np.ndarray:
    """The preview: the source's compressed albedo, the difference it adds, the result."""
    diff = previews["difference"]
    scale = max(float(np.abs(diff).max()), 1e-6)
    rows = [
        [
            (f"{source} compressed albedo", panel(previews["source map"], preview_size)),
            ("difference", panel(diff.mean(axis=2), preview_size, "signed", scale)),
            (f"{target} result", panel(previews["result"], preview_size)),
        ]
    ]
    bar = colour_bar("signed", scale, "(albedo)", width=preview_size)
    return grid(rows, [bar])


def run_graft(
    target: str, selection, files: GraftFiles, *, preview_size: int = 256, progress=print
) -> dict:
    """Graft the source's wrinkle maps onto the target and write the four maps.

    Parameters
    ----------
    target : str
    selection : path or dict
        The JSON of :func:`run_select_source` (or its content).
    files : GraftFiles
        The target's and source's clean neutrals, the source's maps and manifest, the target's
        four maps, manifest and preview.
    preview_size : int
    progress : callable

    Returns
    -------
    dict
        The manifest.
    """
    progress = progress or (lambda *_: None)
    selection = _read_selection(selection, target)
    source = selection["source"]
    tiles = sorted(files.target_neutral["albedo"])
    inputs = []
    params = _source_parameters(files.source_manifest)
    if files.source_manifest is not None:
        inputs.append(os.fspath(files.source_manifest))
    outputs = files.outputs
    with staged_writes() as stage:
        previews = _graft_tiles(files, tiles, stage, inputs)
        doc = {
            "identity": target,
            "source": f"grafted-from {source}",
            "grafted_from": source,
            "mse": selection["mse"],
            "mse_table": selection["table"],
            "k": selection.get("k", 1),
            "seed": selection.get("seed"),
            "formula": "target_map = target_neutral + (source_map - source_neutral); "
            "albedo clipped to [0, 1], displacement unclipped",
            "source_parameters": params,
            "tiles": tiles,
            "outputs": {
                m: {str(t): os.path.basename(outputs[m][t]) for t in tiles} for m in MAP_NAMES
            },  # fmt: skip
            "inputs": {p: sha256(p) for p in dict.fromkeys(inputs)},
        }
        write_preview_png(
            stage(files.preview), _graft_preview(previews, source, target, preview_size)
        )
        write_text(stage(files.manifest), json.dumps(doc, indent=2, sort_keys=True) + "\n")
    progress(f"{target}: grafted wrinkle maps from {source} ({len(tiles)} tiles)")
    return doc
