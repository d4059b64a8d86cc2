"""The artist-clean neutral: made from the pipeline's own baked neutral, as a studio makes it.

An artist cleans the neutral scan *after* it is baked into the model's UV layout: hair,
stubble, sensor speckle and specular highlights are painted over, and nothing else changes.
The clean neutral and the baked raw neutral therefore come out of the same baking and differ
only where the artist painted, which is what the fine mask (MOG2 background subtraction)
compares. Two ways in:

* **Edit layer.** The scan folder holds ``edit_mask.<ext>`` in the scan's own atlas (what the
  artist marked); registration bakes it with the textures (``edit.<tile>.png``) and
  :func:`repair_tile` fills the marked texels of the baked neutral by inpainting.
* **Override.** A library may supply ``<scans>/<id>/neutral/clean_albedo.<tile>.exr`` and
  ``clean_displacement.<tile>.exr``, made by an artist from ``results/textures/<id>/neutral/``
  after a first run; they are checked and used as they are.

* **Automatic.** Without either (a library as a lab delivers it), the artefacts are found in
  the baked neutral itself (:func:`~stages.clean.auto.auto_artefact_region`: texels far from
  the local median, in albedo or displacement) and filled the same way; ``clean.auto_mask:
  null`` switches this off, and the baked neutral is then used unrepaired (the fine mask is
  empty).

The fill is the harmonic interpolant of the texels around each marked region
(:func:`~stages.clean.core.inpaint_region`), so a repaired texel takes the smooth skin around
it (a painted-over artefact loses its pores, which an artist's clone brush would keep; the
fill keeps no trace of the artefact).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from stages.errors import InputError
from stages.facemodel import FaceModel, load
from stages.imageio import BackgroundWriter, image_info, read_image, write_preview_png
from stages.io import write_text

from .auto import AutoMaskParams, auto_artefact_region, keep_mask
from .core import inpaint_region
from .run import _overlay, _small, read_mask, tile_paths

__all__ = [
    "edit_region",
    "repair_tile",
    "run_repair_neutral",
    "NeutralRepairFiles",
    "EDIT_THRESHOLD",
]

#: A baked texel is marked for repair when its edit-layer value is at least this (bilinear
#: baking of a binary layer: 0.5 is the half-texel border).
EDIT_THRESHOLD = 0.5


def edit_region(edit: np.ndarray, coverage: np.ndarray | None = None) -> np.ndarray:
    """Texels to repair: ``edit >= EDIT_THRESHOLD`` (and covered), (S, S) bool."""
    region = np.asarray(edit, np.float32) >= EDIT_THRESHOLD
    if coverage is not None:
        region &= np.asarray(coverage, bool)
    return region


def repair_tile(
    albedo: np.ndarray,
    displacement: np.ndarray,
    region: np.ndarray,
):
    """Fill the ``region`` texels of one baked tile from their surroundings.

    Parameters
    ----------
    albedo : (S, S, 3) float
    displacement : (S, S) or (S, S, 1) float
    region : (S, S) bool
        Texels to repair (filled by :func:`~stages.clean.core.inpaint_region`).

    Returns
    -------
    albedo : (S, S, 3) float32
    displacement : (S, S) float32
        Equal to the inputs outside ``region``, bit for bit.
    """
    albedo = np.asarray(albedo, np.float32)
    d = np.asarray(displacement, np.float32)
    d = d[..., 0] if d.ndim == 3 else d
    region = np.asarray(region, bool)
    if albedo.shape[:2] != region.shape or d.shape != region.shape or albedo.shape[2:] != (3,):
        raise ValueError(
            f"repair_tile: albedo {albedo.shape}, displacement {d.shape} and region "
            f"{region.shape} must be (S, S, 3), (S, S) and (S, S)"
        )
    out_a, out_d = albedo.copy(), d.copy()
    inpaint_region([out_a[..., c] for c in range(3)] + [out_d], region)
    return out_a, out_d


def _automatic(auto_mask, model, edit: dict, size: int) -> tuple:
    """``(AutoMaskParams or None, {tile: kept texels})``: the automatic mask's parameters when
    it is on and the edit layer marks nothing in any tile."""
    if auto_mask is None or any(edit_region(read_mask(p, size)).any() for p in edit.values()):
        return None, {}
    auto = AutoMaskParams.from_dict(auto_mask)
    if model is None:
        return auto, {}
    return auto, keep_mask(model if isinstance(model, FaceModel) else load(model), size, auto)


@dataclass(frozen=True)
class NeutralRepairFiles:
    """The files of :func:`run_repair_neutral`; every per-tile one is a tile -> path spec.

    Attributes
    ----------
    albedo, displacement, edit, coverage
        The baked neutral: ``results/textures/<id>/neutral/{albedo,displacement}.<tile>.exr``,
        ``edit.<tile>.png`` and ``coverage.<tile>.png``.
    out_albedo, out_displacement
        ``results/textures_clean/<id>/neutral/{albedo,displacement}.<tile>.exr``.
    out_report : path
        JSON: the source (``edit layer``, ``override``, ``automatic`` or ``none``) and repaired
        texels per tile.
    preview_png : path, optional
        Rows per tile: baked | repaired region in red | clean.
    override_albedo, override_displacement : optional
        An artist-clean neutral supplied with the library; used instead of the repair.
    """

    albedo: object
    displacement: object
    edit: object
    coverage: object
    out_albedo: object
    out_displacement: object
    out_report: object
    preview_png: object = None
    override_albedo: object = None
    override_displacement: object = None


def _neutral_paths(files: NeutralRepairFiles) -> dict:
    """Every per-tile spec of ``files`` resolved (``tile -> path``), the overrides None when
    there are none."""
    ba = tile_paths(files.albedo, "baked neutral albedo")
    tiles = list(ba)
    if (files.override_albedo is None) != (files.override_displacement is None):
        raise InputError("a clean neutral override needs both clean_albedo and clean_displacement")
    paths = {
        "ba": ba,
        "bd": tile_paths(files.displacement, "baked neutral displacement", tiles),
        "ed": tile_paths(files.edit, "baked edit layer", tiles),
        "cv": tile_paths(files.coverage, "neutral coverage", tiles),
        "oa": tile_paths(files.out_albedo, "clean neutral albedo outputs", tiles),
        "od": tile_paths(files.out_displacement, "clean neutral displacement outputs", tiles),
        "over_a": None,
        "over_d": None,
    }
    if files.override_albedo is not None:
        paths["over_a"] = tile_paths(files.override_albedo, "clean albedo override", tiles)
        paths["over_d"] = tile_paths(
            files.override_displacement, "clean displacement override", tiles
        )
    return paths


def _repair_one(paths: dict, t: int, size: int, auto, keep: dict, report: dict) -> tuple:
    """One tile's baked and clean textures and repaired region; sets ``report["source"]``."""
    raw_a = read_image(paths["ba"][t], channels=3, size=size)
    raw_d = read_image(paths["bd"][t], channels=1, size=size)[..., 0]
    if paths["over_a"] is not None:
        # the baked neutral's size and channels; read_image names the file otherwise
        clean_a = read_image(paths["over_a"][t], channels=3, size=size)
        clean_d = read_image(paths["over_d"][t], channels=1, size=size)[..., 0]
        region = np.zeros((size, size), bool)
        report["source"] = "override"
    elif auto is not None:
        cov = read_mask(paths["cv"][t], size) > 0.5
        region = auto_artefact_region(raw_a, raw_d, cov, auto, keep.get(int(t)))
        clean_a, clean_d = repair_tile(raw_a, raw_d, region)
        report["source"] = "automatic"
    else:
        cov = read_mask(paths["cv"][t], size) > 0.5
        region = edit_region(read_mask(paths["ed"][t], size), cov)
        clean_a, clean_d = repair_tile(raw_a, raw_d, region)
        report["source"] = "edit layer" if region.any() or report["source"] else "none"
    return raw_a, clean_a, clean_d, region


def run_repair_neutral(
    files: NeutralRepairFiles,
    *,
    preview_size: int = 512,
    auto_mask: dict | None = None,
    model=None,
    progress=print,
) -> dict:
    """Write an identity's clean neutral textures, per tile.

    Parameters
    ----------
    files : NeutralRepairFiles
    preview_size : int
    auto_mask : dict, optional
        :class:`~stages.clean.auto.AutoMaskParams` keys: when the edit layer marks nothing in
        any tile and there is no override, the artefacts are found automatically. ``None``
        (the default here) leaves such a neutral unrepaired.
    model : FaceModel or path, optional
        The face model, whose ``keep_regions`` the automatic mask leaves alone.
    progress : callable

    Returns
    -------
    dict
        The report.
    """
    paths = _neutral_paths(files)
    tiles = list(paths["ba"])
    oa, od = paths["oa"], paths["od"]
    size = image_info(paths["ba"][tiles[0]])[0]
    report = {"source": None, "tiles": {}}
    over = paths["over_a"] is not None
    auto, keep = (None, {}) if over else _automatic(auto_mask, model, paths["ed"], size)
    rows = []
    with BackgroundWriter(pending=1) as writer:
        for t in tiles:
            raw_a, clean_a, clean_d, region = _repair_one(paths, t, size, auto, keep, report)
            changed = int(region.sum())
            report["tiles"][str(t)] = {"repaired_texels": changed}
            writer.write(oa[t], clean_a)
            writer.write(od[t], clean_d, dtype="float")
            progress(
                f"clean neutral tile {t}: {report['source']}, {changed} texels repaired "
                f"({changed / float(size * size):.3%} of the tile) -> {oa[t]}, {od[t]}"
            )
            if files.preview_png is not None:
                s = preview_size
                raw_s = _small(raw_a, s)
                rows.append(
                    np.concatenate(
                        [raw_s, _overlay(raw_s, _small(region.astype(np.float32), s)[..., 0]),
                         _small(clean_a, s)], 1,
                    )
                )  # fmt: skip
            del raw_a, clean_a, clean_d
    if report["source"] == "none":
        progress(
            "clean neutral: no edit layer marks, no clean_albedo/clean_displacement override and "
            "clean.auto_mask off; the baked neutral is used unrepaired (the fine mask will be "
            "empty)"
        )
    if files.preview_png is not None:
        write_preview_png(files.preview_png, np.concatenate(rows, 0))
    write_text(files.out_report, json.dumps(report, indent=2, sort_keys=True) + "\n")
    return report
