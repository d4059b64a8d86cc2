"""File-level entry point of the aggregation: tension maps and cleaned textures -> wrinkle maps.

The tension maps come first (:mod:`stages.wrinkles.tension_run`). File naming (the workflow's
rules pass explicit paths; :func:`wrinkle_map_paths` builds the standard ones)::

    results/wrinkles/{identity}/{expanded,compressed}_{albedo,displacement}.{tile}.exr
    results/wrinkles/{identity}/manifest.json, preview.png
"""

from __future__ import annotations

import contextlib
import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import cv2
import numpy as np

from stages.errors import InputError
from stages.imageio import write_image, write_preview_png
from stages.io import sha256, staged_writes, write_text
from stages.layout import MAP_NAMES
from stages.panels import colour_bar, grid, panel
from stages.tension import TensionParams
from stages.uvraster import tension_preview

from .aggregate import DEFAULT_BLOCK_ROWS, aggregate_rows, check_temperature
from .rows import ImageStack, image_header

__all__ = [
    "MAP_NAMES",
    "FORMULA",
    "AggregateFiles",
    "AggregateSettings",
    "wrinkle_map_paths",
    "run_aggregate",
]

#: Channels per texture kind.
CHANNELS = {"albedo": 3, "displacement": 1}
#: The aggregation formula, recorded in every manifest.
FORMULA = (
    "per texel: a_0 = 1 (neutral), a_j = c_j * exp(c_j / T) for expression j with tension c_j "
    "in [0,1]; w_j = a_j / sum_k a_k; map = sum_j w_j * texture_j"
)


def _progress(progress):
    return progress if progress is not None else (lambda *_: None)


def wrinkle_map_paths(out_dir, tiles) -> dict:
    """``{map name: {tile: out_dir/name.tile.exr}}`` for the four :data:`MAP_NAMES`."""
    d = os.fspath(out_dir)
    return {m: {t: os.path.join(d, f"{m}.{t}.exr") for t in tiles} for m in MAP_NAMES}


# ------------------------------------------------------------------ previews
def _tiles_side_by_side(images: dict, size: int, kind: str, scale=None) -> np.ndarray:
    """Panels of every tile side by side, resized to one ``(size, size, 3)`` panel.

    kind ``tension``: (h, w, 2) maps, compression red, expansion green; otherwise a
    :func:`~stages.panels.panel` kind.
    """
    if kind == "tension":
        images = {t: tension_preview(img[..., 0], img[..., 1]) for t, img in images.items()}
        kind = "rgb"
    parts = [panel(images[t], size, kind, scale) for t in sorted(images)]
    return cv2.resize(np.concatenate(parts, axis=1), (size, size), interpolation=cv2.INTER_AREA)


# ------------------------------------------------------------------ aggregation
def _require(mapping: dict, key, what: str):
    if key not in mapping:
        raise InputError(f"no {what} given for {key!r}")
    return mapping[key]


@dataclass(frozen=True)
class AggregateFiles:
    """The files of one identity's aggregation.

    Parameters
    ----------
    tension_maps : dict of expr -> dict of tile -> path
        ``results/tension_maps/{identity}/{expr}.{tile}.exr`` (2 channels).
    expr_albedo, expr_displacement : dict of expr -> dict of tile -> path
        ``results/textures_clean/{identity}/{expr}/{albedo,displacement}.{tile}.exr``.
    neutral_albedo, neutral_displacement : dict of tile -> path
        The clean neutral, ``<scans>/{identity}/neutral/clean_{albedo,displacement}.{tile}.exr``.
        Its tiles are the tiles aggregated; its size is the size every input must have.
    outputs : dict of map name -> dict of tile -> path
        The four :data:`MAP_NAMES` (see :func:`wrinkle_map_paths`).
    manifest, preview : path
        ``manifest.json`` and ``preview.png``.
    """

    tension_maps: dict
    expr_albedo: dict
    expr_displacement: dict
    neutral_albedo: dict
    neutral_displacement: dict
    outputs: dict
    manifest: object
    preview: object


@dataclass(frozen=True)
class AggregateSettings:
    """How :func:`run_aggregate` weights, records and previews the maps.

    Parameters
    ----------
    temperature : float
        Softmax temperature T (:mod:`stages.wrinkles.aggregate`).
    identity : str, optional
        Recorded in the manifest.
    tension_params : dict, optional
        The tension parameters the maps were made with (recorded only).
    block_rows, threads : int
        Row-block size and worker threads (memory and speed only; results do not change).
    preview_size : int
        Edge of each preview panel.
    checksums : bool
        Record sha256 of every input and output in the manifest.
    """

    temperature: float
    identity: str | None = None
    tension_params: dict | None = None
    block_rows: int = DEFAULT_BLOCK_ROWS
    threads: int = 1
    preview_size: int = 256
    checksums: bool = True


def run_aggregate(files: AggregateFiles, settings: AggregateSettings, *, progress=print) -> dict:
    """Aggregate one identity's cleaned expression textures into its four wrinkle maps.

    Parameters
    ----------
    files : AggregateFiles
        Tension maps, cleaned expression and neutral textures, the four maps, the manifest and
        the preview.
    settings : AggregateSettings
        Temperature, recorded parameters, block size, threads, preview size, checksums.
    progress : callable

    Returns
    -------
    dict
        The manifest.

    Raises
    ------
    InputError
        A missing, unreadable, wrongly sized or shaped, or NaN input, naming the file; no output
        is replaced then.
    """
    progress = _progress(progress)
    settings = replace(settings, temperature=check_temperature(settings.temperature))
    params = TensionParams.from_dict(settings.tension_params).as_dict()
    expressions = list(files.tension_maps)
    if not expressions:
        raise InputError("no expressions to aggregate (an identity without expression scans "
                         "gets its wrinkle maps by grafting)")  # fmt: skip
    tiles = sorted(files.neutral_albedo)
    inputs = _check_aggregate_inputs(files, expressions, tiles)
    ps = settings.preview_size
    with staged_writes() as stage:
        size, tension_small, maps_small, written = _aggregate_tiles(
            files, settings, expressions, tiles, stage, progress
        )
        doc = _aggregate_manifest(
            settings, expressions, tiles, int(size[0]), params, files.outputs,
            inputs if settings.checksums else None, written, progress,
        )  # fmt: skip
        rows, disp_scale = _aggregate_preview(expressions, tiles, tension_small, maps_small, ps)
        bars = [colour_bar("tension", width=ps), colour_bar("signed", disp_scale, "cm", width=ps)]
        write_preview_png(stage(files.preview), grid(rows, bars))
        write_text(stage(files.manifest), json.dumps(doc, indent=2, sort_keys=True) + "\n")
    progress(f"wrote {len(MAP_NAMES) * len(tiles)} wrinkle maps, {files.manifest}, {files.preview}")
    return doc


def _aggregate_tiles(
    files: AggregateFiles, settings: AggregateSettings, expressions: list, tiles: list, stage,
    progress,
) -> tuple:  # fmt: skip
    """Aggregate and write every tile's four maps, one tile after another.

    Parameters
    ----------
    files : AggregateFiles
    settings : AggregateSettings
        With the checked temperature.
    expressions : list of str
    tiles : list of int
    stage : callable
        From :func:`staged_writes`.
    progress : callable

    Returns
    -------
    size : (int, int)
        The last tile's height and width.
    tension_small : dict of expr -> dict of tile -> ndarray
        Subsampled tension maps for the preview.
    maps_small : dict of map name -> dict of tile -> ndarray
        Subsampled wrinkle maps for the preview.
    written : dict of path -> path
        Every output path and its staged name.
    """
    tension_small = {e: {} for e in expressions}
    maps_small = {m: {} for m in MAP_NAMES}
    written = {}
    for t in tiles:  # a handful of UDIM tiles, one after another
        size = image_header(files.neutral_albedo[t])[:2]
        progress(f"tile {t}: {len(expressions)} expressions, {size[0]}x{size[1]} px")
        f = max(1, size[0] // settings.preview_size)
        maps, sm = _aggregate_tile(files, t, expressions, size, f, settings, progress)
        for j, e in enumerate(expressions):
            tension_small[e][t] = sm[j]
        _write_tile_maps(t, maps, f, files.outputs, stage, settings.threads, maps_small, written)
        del maps, sm
    return size, tension_small, maps_small, written


def _check_aggregate_inputs(files: AggregateFiles, expressions: list, tiles: list) -> dict:
    """Check every input header and every output entry of an aggregation before any work.

    Parameters
    ----------
    files : AggregateFiles
    expressions : list of str
    tiles : list of int
        The tiles aggregated (those of the neutral albedo).

    Returns
    -------
    dict of str -> None
        Every input path (:func:`os.fspath`), in the order checked.

    Raises
    ------
    InputError
        A missing entry, or a file that is missing or unreadable or whose channel count or size
        is wrong, naming the file.
    """
    tension_maps, expr_albedo, expr_displacement = (
        files.tension_maps, files.expr_albedo, files.expr_displacement
    )  # fmt: skip
    neutral_albedo, neutral_displacement = files.neutral_albedo, files.neutral_displacement
    inputs = {}
    for t in tiles:  # fail fast, name the file
        size = image_header(_require(neutral_albedo, t, "neutral albedo tile"))[:2]
        groups = [
            ([neutral_albedo[t]], 3),
            ([_require(neutral_displacement, t, "neutral displacement tile")], 1),
            ([_require(_require(tension_maps, e, "tension maps"), t, f"{e} tension map tile")
              for e in expressions], 2),
            ([_require(_require(expr_albedo, e, "albedo texture"), t, f"{e} albedo tile")
              for e in expressions], 3),
            ([_require(_require(expr_displacement, e, "displacement texture"), t,
                       f"{e} displacement tile") for e in expressions], 1),
        ]  # fmt: skip
        for paths, channels in groups:
            for p in paths:
                h, w, c = image_header(p)
                if c != channels:
                    raise InputError(f"expected {channels} channels, found {c}", p)
                if (h, w) != size:
                    raise InputError(
                        f"size {h}x{w} differs from the neutral albedo's {size[0]}x{size[1]} "
                        f"({neutral_albedo[t]})",
                        p,
                    )
                inputs[os.fspath(p)] = None
        for m in MAP_NAMES:
            _require(_require(files.outputs, m, "output"), t, f"{m} output tile")
    return inputs


def _aggregate_tile(
    files: AggregateFiles,
    t,
    expressions: list,
    size: tuple[int, int],
    f: int,
    settings: AggregateSettings,
    progress,
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Aggregate one tile's textures by row blocks, keeping a small copy of its tension maps.

    Parameters
    ----------
    files : AggregateFiles
        The tension maps and cleaned expression textures of ``expressions`` and the clean
        neutral are read at tile ``t``.
    t : int
        The tile.
    expressions : list of str
    size : (int, int)
        Height and width every input has.
    f : int
        Preview subsampling step (every ``f``-th row and column).
    settings : AggregateSettings
        Temperature (checked), block rows and threads.
    progress : callable

    Returns
    -------
    maps : tuple of 4 ndarray
        Compressed albedo, compressed displacement, expanded albedo, expanded displacement,
        each (H, W, C) float32.
    small : (X, ceil(H / f), ceil(W / f), 2) float32
        The tension maps of the X expressions, subsampled.
    """
    threads = settings.threads
    tension = [files.tension_maps[e][t] for e in expressions]
    small = [np.empty((len(tension), 0, len(range(0, size[1], f)), 2), np.float32)]

    def on_block(r0, r1, block):
        first = (-r0) % f
        small.append(block[:, first : r1 - r0 : f, ::f].copy())  # not a view of the block

    with contextlib.ExitStack() as stack:
        tens = stack.enter_context(ImageStack(tension, 2, size, threads))
        alb = stack.enter_context(
            ImageStack([files.expr_albedo[e][t] for e in expressions], 3, size, threads)
        )
        disp = stack.enter_context(
            ImageStack([files.expr_displacement[e][t] for e in expressions], 1, size, threads)
        )
        n_alb = stack.enter_context(ImageStack([files.neutral_albedo[t]], 3, size))
        n_disp = stack.enter_context(ImageStack([files.neutral_displacement[t]], 1, size))
        (ca, ea), (cd, ed) = aggregate_rows(
            tens,
            [alb, disp],
            [n_alb, n_disp],
            settings.temperature,
            block_rows=settings.block_rows,
            threads=threads,
            on_block=on_block,
            progress=progress,
        )
    return (ca, cd, ea, ed), np.concatenate(small, axis=1)


def _write_tile_maps(
    t, maps: tuple, f: int, outputs: dict, stage, threads: int, maps_small: dict, written: dict
) -> None:
    """Write one tile's four wrinkle maps to staged names, encoders in parallel.

    Parameters
    ----------
    t : int
        The tile.
    maps : tuple of 4 ndarray
        The tile's maps in :data:`MAP_NAMES` order.
    f : int
        Preview subsampling step.
    outputs : dict of map name -> dict of tile -> path
    stage : callable
        From :func:`staged_writes`.
    threads : int
        Encoders run on up to ``min(threads, 4)`` threads.
    maps_small : dict of map name -> dict of tile -> ndarray
        Receives the subsampled maps.
    written : dict of path -> path
        Receives every output path and its staged name.
    """
    jobs = []
    for m, img in zip(MAP_NAMES, maps, strict=True):
        tmp = stage(outputs[m][t])
        jobs.append((tmp, img))
        written[outputs[m][t]] = tmp
        maps_small[m][t] = img[::f, ::f].copy()
    with ThreadPoolExecutor(max(1, min(int(threads), 4))) as pool:  # encoders in parallel
        list(pool.map(lambda job: write_image(*job), jobs))


def _aggregate_manifest(
    settings: AggregateSettings,
    expressions: list,
    tiles: list,
    texture_size: int,
    params: dict,
    outputs: dict,
    inputs: dict | None,
    written: dict,
    progress,
) -> dict:
    """The manifest of one identity's wrinkle maps.

    Parameters
    ----------
    settings : AggregateSettings
        The identity and the (checked) temperature are recorded.
    expressions : list of str
    tiles : list of int
    texture_size : int
    params : dict
        Tension parameters (recorded only).
    outputs : dict of map name -> dict of tile -> path
    inputs : dict of path -> None, or None
        Every input path; None records no checksums.
    written : dict of path -> path
        Every output path and its staged name, whose bytes are hashed.
    progress : callable

    Returns
    -------
    dict
    """
    doc = {
        "identity": settings.identity,
        "source": "scans",
        "expressions": expressions,
        "tiles": tiles,
        "texture_size": texture_size,
        "temperature": settings.temperature,
        "formula": FORMULA,
        "tension_params": params,
        "outputs": {m: {str(t): os.path.basename(outputs[m][t]) for t in tiles} for m in MAP_NAMES},
    }
    if inputs is not None:
        progress(f"checksums of {len(inputs)} inputs")
        doc["inputs"] = {p: sha256(p) for p in inputs}
        doc["output_sha256"] = {os.path.basename(p): sha256(tmp) for p, tmp in written.items()}
    return doc


def _aggregate_preview(
    expressions: list, tiles: list, tension_small: dict, maps_small: dict, preview_size: int
) -> list:
    """Rows of the paper's wrinkle-map figure: the tension maps, then the four maps.

    Parameters
    ----------
    expressions : list of str
    tiles : list of int
    tension_small : dict of expr -> dict of tile -> (h, w, 2) ndarray
    maps_small : dict of map name -> dict of tile -> (h, w, C) ndarray
    preview_size : int
        Edge of each panel.

    Returns
    -------
    rows : list of list of (str, ndarray)
        Labelled panels for :func:`grid`; displacement maps share one signed scale.
    scale : float
        That scale (model units at white).
    """
    ps = preview_size
    disp_all = [maps_small[m][t] for m in MAP_NAMES if "displacement" in m for t in tiles]
    disp_scale = max(float(np.abs(d).max()) for d in disp_all) or 1.0
    return [
        [(e, _tiles_side_by_side(tension_small[e], ps, "tension")) for e in expressions],
        [
            (m.replace("_", " "), _tiles_side_by_side(
                maps_small[m], ps, "rgb" if "albedo" in m else "signed", disp_scale))
            for m in MAP_NAMES
        ],
    ], disp_scale  # fmt: skip
