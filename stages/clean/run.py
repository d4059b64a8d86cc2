"""File-level entry points of the cleanup rules (``coarse_mask``, ``fine_mask``,
``clean_textures``).

Every per-tile argument is a *tile -> path* spec, one of:

* a mapping ``{1001: path, 1002: path}``;
* a sequence of paths whose names carry the tile as ``<name>.<tile>.<ext>`` (what
  ``expand(..., tile=TILES)`` gives a Snakemake rule);
* a string with a ``{tile}`` field (``results/masks/coarse.{tile}.png``), expanded over the
  tiles known from the other arguments (or the model);
* a plain path, only when there is exactly one tile.

File naming (one file per skin tile, also for single-tile models)::

    results/masks/coarse.<tile>.png                       coarse mask, 8-bit, soft
    results/masks/{identity}/fine.<tile>.png              fine mask, 0/255
    results/masks/{identity}/fine_preview.png             clean | raw | mask overlay
    results/textures_clean/{identity}/{expression}/albedo.<tile>.exr, displacement.<tile>.exr
    results/textures_clean/{identity}/{expression}/preview.png   raw | mask | cleaned
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from stages.errors import InputError
from stages.facemodel import load
from stages.imageio import BackgroundWriter, image_info, read_image, write_image, write_preview_png

from .core import CleanMasks, clean_textures, coarse_mask, fine_mask, keep_weight
from .params import CleanParams

__all__ = [
    "tile_paths",
    "read_mask",
    "run_coarse_mask",
    "run_fine_mask",
    "run_clean_textures",
    "FineMaskFiles",
    "CleanFiles",
]

_TILE_RE = re.compile(r"\.(1\d{3})\.[A-Za-z0-9]+$")


def tile_paths(spec, what: str, tiles=None) -> dict[int, str]:
    """Resolve a tile -> path spec (see the module docstring).

    Parameters
    ----------
    spec : mapping, sequence of paths, str pattern with ``{tile}`` or str path
    what : str
        Argument name for error messages.
    tiles : sequence of int, optional
        Expected tiles; the resolved keys must equal them.

    Returns
    -------
    dict of int -> str, ordered by tile
    """
    if spec is None:
        raise InputError(f"{what}: no paths given")
    if isinstance(spec, Mapping):
        out = {int(k): os.fspath(v) for k, v in spec.items()}
    elif isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec)
        if "{tile}" in s:
            if tiles is None:
                raise InputError(f"{what}: pattern {s!r} needs the list of tiles")
            out = {int(t): s.format(tile=int(t)) for t in tiles}
        elif tiles is not None and len(list(tiles)) == 1:
            out = {int(next(iter(tiles))): s}
        else:
            m = _TILE_RE.search(s)
            if m is None:
                raise InputError(f"{what}: cannot tell the UDIM tile of {s!r}")
            out = {int(m.group(1)): s}
    else:
        paths = [os.fspath(p) for p in spec]
        out = {}
        for p in paths:
            m = _TILE_RE.search(p)
            if m is None:
                if len(paths) == 1 and tiles is not None and len(list(tiles)) == 1:
                    out[int(next(iter(tiles)))] = p
                    continue
                raise InputError(
                    f"{what}: cannot tell the UDIM tile of {p!r} (want name.<tile>.ext)"
                )
            if int(m.group(1)) in out:
                raise InputError(f"{what}: two paths for tile {m.group(1)}")
            out[int(m.group(1))] = p
    if tiles is not None and sorted(out) != sorted(int(t) for t in tiles):
        raise InputError(
            f"{what}: paths for tiles {sorted(out)} but the tiles are {sorted(map(int, tiles))}"
        )
    return dict(sorted(out.items()))


def read_mask(path, size=None) -> np.ndarray:
    """Read a mask image: 1 channel, or 3/4 channels taken as luminance (alpha ignored).

    Returns
    -------
    (H, W) float32
    """
    img = read_image(path, size=size)
    c = img.shape[2]
    if c == 1:
        return img[..., 0]
    if c in (3, 4):
        return img[..., :3] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    raise InputError(f"a mask needs 1, 3 or 4 channels, found {c}", path)


def _read_albedo(path, size):
    return read_image(path, channels=3, size=size)


def _read_displacement(path, size):
    return read_image(path, channels=1, size=size)[..., 0]


def _image_size(path) -> int:
    """Edge length of a square tile image (first read decides the size of everything)."""
    h, w, _ = image_info(path)
    if h != w:
        raise InputError(f"texture tiles must be square, found {h}x{w}", path)
    return h


def _small(img: np.ndarray, size: int) -> np.ndarray:
    img = np.asarray(img, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    if img.shape[0] != size:
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return img


def _overlay(base: np.ndarray, mask: np.ndarray, colour=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Albedo with ``mask`` (float in [0,1]) tinted in ``colour``."""
    m = np.clip(mask, 0, 1)[..., None]
    return base * (1 - 0.7 * m) + 0.7 * m * np.asarray(colour, np.float32)


def run_coarse_mask(
    model_path,
    outputs,
    size: int,
    feather_px: float = 8,
    user_mask=None,
    regions=("hockey", "neck"),
    progress=print,
) -> dict[int, str]:
    """Write the coarse mask of every skin tile (``results/masks/coarse.<tile>.png``).

    Parameters
    ----------
    model_path : path
        ``results/model/face_model.npz``.
    outputs : tile -> path spec
        One PNG per skin tile of the model.
    size : int
        Texels per tile edge.
    feather_px : float
        Soft border width (texels).
    user_mask : tile -> path spec, optional
        User-drawn masks used instead of the rasterised regions: each must be ``size`` x
        ``size``, 1 channel or 3/4 (luminance), values in [0, 1] (8-bit scaled). Used as is
        (no feathering).
    regions : sequence of str
    progress : callable

    Returns
    -------
    dict of int -> str
        The written paths.
    """
    model = load(model_path)
    tiles = [int(t) for t in model.skin_tiles]
    outs = tile_paths(outputs, "coarse mask outputs", tiles)
    if user_mask is not None:
        src = tile_paths(user_mask, "user coarse mask", tiles)
        masks = {t: np.clip(read_mask(src[t], size=size), 0.0, 1.0) for t in tiles}
        progress(f"coarse mask: user masks {', '.join(src.values())}")
    else:
        masks = coarse_mask(model, size, feather_px=feather_px, regions=tuple(regions))
    for t in tiles:
        m = masks[t]
        write_image(outs[t], m)
        progress(
            f"coarse mask tile {t}: {float((m > 0.5).mean()):.1%} of the tile kept, "
            f"{int(((m > 0) & (m < 1)).sum())} soft texels -> {outs[t]}"
        )
    return outs


@dataclass(frozen=True)
class FineMaskFiles:
    """The files of :func:`run_fine_mask`; every per-tile one is a tile -> path spec.

    Attributes
    ----------
    clean_albedo, clean_displacement
        Artist-clean neutral textures (model UV): ``<scans>/<id>/neutral/clean_*.<tile>.exr``.
    raw_albedo, raw_displacement
        The raw neutral baked into model UV: ``results/textures/<id>/neutral/*.<tile>.exr``.
    coarse
        Coarse masks.
    outputs
        Fine-mask PNGs (0 / 255).
    preview_png : path, optional
        Tiles stacked vertically, each row: clean | raw | raw with the mask in red.
    coverage : optional
        The raw neutral's coverage PNGs; uncovered texels are never flagged.
    """

    clean_albedo: object
    clean_displacement: object
    raw_albedo: object
    raw_displacement: object
    coarse: object
    outputs: object
    preview_png: object = None
    coverage: object = None


def run_fine_mask(
    files: FineMaskFiles, params=None, *, preview_size: int = 512, progress=print
) -> dict:
    """Write an identity's fine mask per tile (``results/masks/{identity}/fine.<tile>.png``).

    Parameters
    ----------
    files : FineMaskFiles
    params : CleanParams or dict, optional
    preview_size : int
    progress : callable

    Returns
    -------
    dict
        Per tile: flagged texels and fraction of the coarse region.
    """
    p = CleanParams.from_dict(params)
    ca = tile_paths(files.clean_albedo, "clean albedo")
    tiles = list(ca)
    cd = tile_paths(files.clean_displacement, "clean displacement", tiles)
    ra = tile_paths(files.raw_albedo, "raw albedo", tiles)
    rd = tile_paths(files.raw_displacement, "raw displacement", tiles)
    co = tile_paths(files.coarse, "coarse mask", tiles)
    cv = None if files.coverage is None else tile_paths(files.coverage, "coverage", tiles)
    outs = tile_paths(files.outputs, "fine mask outputs", tiles)
    size = _image_size(ca[tiles[0]])
    stats, rows = {}, []
    for t in tiles:
        clean_a = _read_albedo(ca[t], size)
        raw_a = _read_albedo(ra[t], size)
        clean_d = _read_displacement(cd[t], size)
        raw_d = _read_displacement(rd[t], size)
        coarse_m = read_mask(co[t], size)
        cov = None if cv is None else read_mask(cv[t], size) > 0.5
        mask = fine_mask(clean_a, clean_d, raw_a, raw_d, coarse_m, p, coverage=cov)
        write_image(outs[t], mask.astype(np.float32))
        region = int((coarse_m > 0).sum())
        stats[t] = {"texels": int(mask.sum()), "fraction_of_coarse": mask.sum() / max(region, 1)}
        progress(
            f"fine mask tile {t}: {stats[t]['texels']} texels "
            f"({stats[t]['fraction_of_coarse']:.2%} of the coarse region) -> {outs[t]}"
        )
        if files.preview_png is not None:
            s = preview_size
            raw_s = _small(raw_a, s)
            rows.append(
                np.concatenate(
                    [_small(clean_a, s), raw_s, _overlay(raw_s, _small(mask, s)[..., 0])], 1
                )
            )
        del clean_a, raw_a, clean_d, raw_d
    if files.preview_png is not None:
        write_preview_png(files.preview_png, np.concatenate(rows, 0))
    return {"params": p.as_dict(), "tiles": stats}


@dataclass(frozen=True)
class CleanFiles:
    """The files of :func:`run_clean_textures`; every per-tile one is a tile -> path spec.

    Attributes
    ----------
    albedo, displacement
        The expression's baked textures ``results/textures/<id>/<expr>/*.<tile>.exr``.
    coverage
        Its ``coverage.<tile>.png`` (1 = covered); None = fully covered.
    clean_albedo, clean_displacement
        The identity's clean neutral textures.
    coarse, fine
        Coarse masks and the identity's fine masks.
    out_albedo, out_displacement
        ``results/textures_clean/<id>/<expr>/{albedo,displacement}.<tile>.exr`` (half).
    preview_png : path, optional
        Tiles stacked vertically, each row: raw | mask | cleaned, as the paper's cleanup
        figure (mask: white = expression kept, black = clean neutral, fine mask in red).
    """

    albedo: object
    displacement: object
    coverage: object
    clean_albedo: object
    clean_displacement: object
    coarse: object
    fine: object
    out_albedo: object
    out_displacement: object
    preview_png: object = None


def _clean_tile(paths: dict, t: int, size: int, p: CleanParams) -> tuple:
    """Read one tile's inputs and clean them: ``(albedo, displacement, weight, fine, coverage,
    raw albedo)``."""
    expr_a = _read_albedo(paths["ea"][t], size)
    expr_d = _read_displacement(paths["ed"][t], size)
    clean_a = _read_albedo(paths["ca"][t], size)
    clean_d = _read_displacement(paths["cd"][t], size)
    coarse_m = read_mask(paths["co"][t], size)
    fine_m = read_mask(paths["fi"][t], size) > 0.5
    cv = paths["cv"]
    cov = None if cv is None else read_mask(cv[t], size) > 0.5
    w = keep_weight(coarse_m, fine_m if p.fill == "neutral" else None, cov, p.feather_px)
    masks = CleanMasks(coarse_m, fine_m, cov)
    out_a, out_d = clean_textures(
        expr_a, expr_d, clean_a, clean_d, masks, p.feather_px, weight=w, fill=p.fill
    )
    return out_a, out_d, w, fine_m, cov, expr_a


def run_clean_textures(
    files: CleanFiles, params=None, *, preview_size: int = 512, progress=print
) -> dict:
    """Clean one expression scan of one identity, per tile.

    Parameters
    ----------
    files : CleanFiles
    params : CleanParams or dict, optional
        Only ``feather_px`` and ``fill`` are used here.
    preview_size : int
    progress : callable

    Returns
    -------
    dict
        Per tile: fraction of texels taken from the clean neutral.
    """
    p = CleanParams.from_dict(params)
    ea = tile_paths(files.albedo, "expression albedo")
    tiles = list(ea)
    paths = {
        "ea": ea,
        "ed": tile_paths(files.displacement, "expression displacement", tiles),
        "cv": None if files.coverage is None else tile_paths(files.coverage, "coverage", tiles),
        "ca": tile_paths(files.clean_albedo, "clean albedo", tiles),
        "cd": tile_paths(files.clean_displacement, "clean displacement", tiles),
        "co": tile_paths(files.coarse, "coarse mask", tiles),
        "fi": tile_paths(files.fine, "fine mask", tiles),
    }
    oa = tile_paths(files.out_albedo, "cleaned albedo outputs", tiles)
    od = tile_paths(files.out_displacement, "cleaned displacement outputs", tiles)
    size = _image_size(ea[tiles[0]])
    stats, rows = {}, []
    with BackgroundWriter(pending=1) as writer:  # encoding overlaps the next tile's work
        for t in tiles:
            out_a, out_d, w, fine_m, cov, expr_a = _clean_tile(paths, t, size, p)
            raw_small = None if files.preview_png is None else _small(expr_a, preview_size)
            del expr_a  # before the writes queue: bounded memory
            writer.write(oa[t], out_a)
            writer.write(od[t], out_d)
            stats[t] = {
                "replaced_fraction": float(1.0 - w.mean()),
                "fine_texels": int(fine_m.sum()),
                "uncovered_texels": 0 if cov is None else int((~cov).sum()),
            }
            progress(
                f"clean tile {t}: {stats[t]['replaced_fraction']:.1%} from the clean neutral, "
                f"{stats[t]['fine_texels']} fine-mask texels, "
                f"{stats[t]['uncovered_texels']} uncovered -> {oa[t]}, {od[t]}"
            )
            if files.preview_png is not None:
                s = preview_size
                panel = np.repeat(_small(w, s)[..., :1], 3, axis=2)
                panel = _overlay(panel, _small(fine_m.astype(np.float32), s)[..., 0])
                rows.append(np.concatenate([raw_small, panel, _small(out_a, s)], 1))
            del out_a, out_d, w
    if files.preview_png is not None:
        write_preview_png(files.preview_png, np.concatenate(rows, 0))
    return {"params": p.as_dict(), "tiles": stats}
