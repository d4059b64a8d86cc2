"""File-level entry points of the wrinkle-map stage: tension maps, then aggregation.

File naming (the workflow's rules pass explicit paths; the helpers build the standard ones)::

    results/tension_maps/{identity}/{expr}.{tile}.exr        2 channels: compression, expansion
    results/wrinkles/{identity}/{expanded,compressed}_{albedo,displacement}.{tile}.exr
    results/wrinkles/{identity}/manifest.json, preview.png
"""

from __future__ import annotations

import contextlib
import json
import os
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from stages.errors import InputError
from stages.facemodel import FaceModel, load
from stages.imageio import write_image, write_preview_png
from stages.io import sha256, staged_writes, write_text
from stages.layout import MAP_NAMES
from stages.report.panels import colour_bar, grid, panel
from stages.tension import TensionParams

from .aggregate import DEFAULT_BLOCK_ROWS, aggregate_rows, check_temperature
from .maps import gate_flag, iter_tension_maps, load_registered, vertex_weights
from .rows import ImageStack, image_header

__all__ = [
    "MAP_NAMES",
    "FORMULA",
    "tension_map_paths",
    "wrinkle_map_paths",
    "run_tension_maps",
    "run_aggregate",
    "mapped_expressions",
    "TENSION_LISTING",
]

#: The tension-map folder's listing of the expressions mapped and those the gate left out.
TENSION_LISTING = "expressions.json"
#: Channels per texture kind.
CHANNELS = {"albedo": 3, "displacement": 1}
#: The aggregation formula, recorded in every manifest.
FORMULA = (
    "per texel: a_0 = 1 (neutral), a_j = c_j * exp(c_j / T) for expression j with tension c_j "
    "in [0,1]; w_j = a_j / sum_k a_k; map = sum_j w_j * texture_j"
)


def _progress(progress):
    return progress if progress is not None else (lambda *_: None)


def tension_map_paths(out_dir, expressions, tiles) -> dict:
    """``{expr: {tile: out_dir/expr.tile.exr}}``."""
    d = os.fspath(out_dir)
    return {e: {t: os.path.join(d, f"{e}.{t}.exr") for t in tiles} for e in expressions}


def wrinkle_map_paths(out_dir, tiles) -> dict:
    """``{map name: {tile: out_dir/name.tile.exr}}`` for the four :data:`MAP_NAMES`."""
    d = os.fspath(out_dir)
    return {m: {t: os.path.join(d, f"{m}.{t}.exr") for t in tiles} for m in MAP_NAMES}


def _model(model) -> FaceModel:
    return model if isinstance(model, FaceModel) else load(model)


def run_tension_maps(
    model,
    neutral_mesh,
    expression_meshes: dict,
    outputs: dict,
    *,
    tension_params: dict | None = None,
    size: int | None = None,
    reference_texture=None,
    pad: int = 4,
    listing=None,
    progress=print,
) -> dict:
    """Write the compression/expansion maps of every expression of one identity.

    An expression registration that the quality gate flagged (``registration.on_fail: warn``)
    gets no map: it is left out, with a warning, and the listing names it. When every one is
    flagged they are all mapped, with a warning: the identity is then left out of grafting and
    rendering instead (:func:`stages.pool.gate_flags`).

    Parameters
    ----------
    model : FaceModel or path
        The face model (``results/model/face_model.npz``).
    neutral_mesh : path
        ``results/registered/{identity}/neutral.npz``.
    expression_meshes : dict of str -> path
        ``results/registered/{identity}/{expr}.npz`` per expression.
    outputs : dict of str -> dict of tile -> path
        ``results/tension_maps/{identity}/{expr}.{tile}.exr`` (see :func:`tension_map_paths`);
        must name every expression and every skin tile of the model.
    tension_params : dict, optional
        :class:`~stages.tension.TensionParams` keys.
    size : int, optional
        Texels per tile edge. Default: the size of ``reference_texture``.
    reference_texture : path, optional
        A texture of the identity (e.g. its clean neutral albedo) whose size the maps take.
    pad : int
        Rings of island padding.
    listing : path, optional
        A JSON of the expressions mapped (``expressions``) and those left out (``excluded``:
        ``{expression: [failed checks]}``), which the aggregation reads
        (:func:`mapped_expressions`).
    progress : callable

    Returns
    -------
    dict with ``expressions``, ``tiles``, ``size``, ``excluded``, per-expression max weights.

    Raises
    ------
    InputError
        A missing or unreadable input (named).
    """
    progress = _progress(progress)
    model = _model(model)
    params = TensionParams.from_dict(tension_params)
    if size is None:
        if reference_texture is None:
            raise ValueError("give size or reference_texture")
        h, w, _ = image_header(reference_texture)
        if h != w:
            raise InputError(f"textures must be square, found {h}x{w}", reference_texture)
        size = h
    if not expression_meshes:
        raise InputError("no expression meshes given for the tension maps")
    neutral = load_registered(neutral_mesh, model.n_vertices)
    excluded = {e: f for e, p in expression_meshes.items() if (f := gate_flag(p))}
    if len(excluded) == len(expression_meshes):
        # nothing would be left: map them all; the render pool and the graft candidates leave
        # the identity out (stages.pool.gate_flags), so these maps reach no render or graft
        progress(f"warning: every expression registration failed the quality gate "
                 f"({', '.join(excluded)}): mapped all of them; the identity is left out of "
                 "grafting and rendering")  # fmt: skip
        excluded = {}
    for e, failed in excluded.items():
        progress(f"warning: {e} left out: its registration failed the quality gate "
                 f"({', '.join(failed)})")  # fmt: skip
    exprs = {
        e: load_registered(p, model.n_vertices)
        for e, p in expression_meshes.items()
        if e not in excluded
    }  # a few dozen meshes at most
    for e in exprs:
        missing = [t for t in model.skin_tiles if t not in outputs.get(e, {})]
        if missing:
            raise ValueError(f"outputs lack expression {e!r} tiles {missing}")
    try:
        vertex_weights(model, neutral, {e: exprs[e] for e in list(exprs)[:1]}, params)
    except ValueError as exc:  # e.g. zero-length edges in the registered neutral
        raise InputError(str(exc), neutral_mesh) from exc
    summary = {"expressions": list(exprs), "tiles": list(model.skin_tiles), "size": int(size),
               "excluded": excluded}  # fmt: skip
    summary.update({e: {"max_compression": 0.0, "max_expansion": 0.0} for e in exprs})
    with staged_writes() as stage:
        if listing is not None:
            doc = {"expressions": list(exprs), "excluded": excluded}
            write_text(stage(listing), json.dumps(doc, indent=1, sort_keys=True) + "\n")
        for e, t, img in iter_tension_maps(model, neutral, exprs, params, int(size), pad=pad):
            # one map held at a time
            write_image(stage(outputs[e][t]), img, channels=("compression", "expansion"))
            s = summary[e]
            s["max_compression"] = max(s["max_compression"], float(img[..., 0].max()))
            s["max_expansion"] = max(s["max_expansion"], float(img[..., 1].max()))
    for e in exprs:
        progress(
            f"{e}: max compression {summary[e]['max_compression']:.3f}, "
            f"max expansion {summary[e]['max_expansion']:.3f}"
        )
    progress(f"wrote tension maps of {len(exprs)} expressions at {size} px")
    return summary


def mapped_expressions(listing, expressions) -> list:
    """The expressions of ``expressions`` that :func:`run_tension_maps` mapped, by its
    ``listing`` (all of them when there is no listing).

    Raises
    ------
    InputError
        The listing cannot be read.
    """
    if not os.path.exists(listing):
        return list(expressions)
    try:
        with open(listing) as fh:
            mapped = set(json.load(fh)["expressions"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"cannot read the tension-map listing ({exc})", listing) from None
    return [e for e in expressions if e in mapped]


# ------------------------------------------------------------------ previews
def _tiles_side_by_side(images: dict, size: int, kind: str, scale=None) -> np.ndarray:
    parts = [panel(images[t], size, kind, scale) for t in sorted(images)]
    return cv2.resize(np.concatenate(parts, axis=1), (size, size), interpolation=cv2.INTER_AREA)


# ------------------------------------------------------------------ aggregation
def _require(mapping: dict, key, what: str):
    if key not in mapping:
        raise InputError(f"no {what} given for {key!r}")
    return mapping[key]


def run_aggregate(
    tension_maps: dict,
    expr_albedo: dict,
    expr_displacement: dict,
    neutral_albedo: dict,
    neutral_displacement: dict,
    outputs: dict,
    manifest,
    preview,
    *,
    temperature: float,
    identity: str | None = None,
    tension_params: dict | None = None,
    block_rows: int = DEFAULT_BLOCK_ROWS,
    threads: int = 1,
    preview_size: int = 256,
    checksums: bool = True,
    progress=print,
) -> dict:
    """Aggregate one identity's cleaned expression textures into its four wrinkle maps.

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
    temperature = check_temperature(temperature)
    params = TensionParams.from_dict(tension_params).as_dict()
    expressions = list(tension_maps)
    if not expressions:
        raise InputError("no expressions to aggregate (an identity without expression scans "
                         "gets its wrinkle maps by grafting)")  # fmt: skip
    tiles = sorted(neutral_albedo)
    inputs = _check_aggregate_inputs(
        tension_maps, expr_albedo, expr_displacement, neutral_albedo, neutral_displacement,
        outputs, expressions, tiles,
    )  # fmt: skip
    tension_small = {e: {} for e in expressions}
    maps_small = {m: {} for m in MAP_NAMES}
    written = {}
    with staged_writes() as stage:
        for t in tiles:  # a handful of UDIM tiles, one after another
            size = image_header(neutral_albedo[t])[:2]
            progress(f"tile {t}: {len(expressions)} expressions, {size[0]}x{size[1]} px")
            f = max(1, size[0] // preview_size)
            maps, sm = _aggregate_tile(
                [tension_maps[e][t] for e in expressions],
                [expr_albedo[e][t] for e in expressions],
                [expr_displacement[e][t] for e in expressions],
                neutral_albedo[t], neutral_displacement[t], size, f, temperature,
                block_rows=block_rows, threads=threads, progress=progress,
            )  # fmt: skip
            for j, e in enumerate(expressions):
                tension_small[e][t] = sm[j]
            _write_tile_maps(t, maps, f, outputs, stage, threads, maps_small, written)
            del maps, sm
        doc = _aggregate_manifest(
            identity, expressions, tiles, int(size[0]), temperature, params, outputs,
            inputs if checksums else None, written, progress,
        )  # fmt: skip
        rows, disp_scale = _aggregate_preview(
            expressions, tiles, tension_small, maps_small, preview_size
        )
        bars = [colour_bar("tension", width=preview_size),
                colour_bar("signed", disp_scale, "cm", width=preview_size)]  # fmt: skip
        write_preview_png(stage(preview), grid(rows, bars))
        write_text(stage(manifest), json.dumps(doc, indent=2, sort_keys=True) + "\n")
    progress(f"wrote {len(MAP_NAMES) * len(tiles)} wrinkle maps, {manifest}, {preview}")
    return doc


def _check_aggregate_inputs(
    tension_maps: dict,
    expr_albedo: dict,
    expr_displacement: dict,
    neutral_albedo: dict,
    neutral_displacement: dict,
    outputs: dict,
    expressions: list,
    tiles: list,
) -> dict:
    """Check every input header and every output entry of an aggregation before any work.

    Parameters
    ----------
    tension_maps, expr_albedo, expr_displacement, neutral_albedo, neutral_displacement, outputs
        As in :func:`run_aggregate`.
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
            _require(_require(outputs, m, "output"), t, f"{m} output tile")
    return inputs


def _aggregate_tile(
    tension: list,
    albedo: list,
    displacement: list,
    neutral_albedo,
    neutral_displacement,
    size: tuple[int, int],
    f: int,
    temperature: float,
    *,
    block_rows: int,
    threads: int,
    progress,
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Aggregate one tile's textures by row blocks, keeping a small copy of its tension maps.

    Parameters
    ----------
    tension, albedo, displacement : list of path
        The tile's tension maps and cleaned expression textures, one per expression.
    neutral_albedo, neutral_displacement : path
        The tile's clean neutral.
    size : (int, int)
        Height and width every input has.
    f : int
        Preview subsampling step (every ``f``-th row and column).
    temperature : float
    block_rows, threads : int
    progress : callable

    Returns
    -------
    maps : tuple of 4 ndarray
        Compressed albedo, compressed displacement, expanded albedo, expanded displacement,
        each (H, W, C) float32.
    small : (X, ceil(H / f), ceil(W / f), 2) float32
        The tension maps of the X expressions, subsampled.
    """
    small = [np.empty((len(tension), 0, len(range(0, size[1], f)), 2), np.float32)]

    def on_block(r0, r1, block):
        first = (-r0) % f
        small.append(block[:, first : r1 - r0 : f, ::f].copy())  # not a view of the block

    with contextlib.ExitStack() as stack:
        tens = stack.enter_context(ImageStack(tension, 2, size, threads))
        alb = stack.enter_context(ImageStack(albedo, 3, size, threads))
        disp = stack.enter_context(ImageStack(displacement, 1, size, threads))
        n_alb = stack.enter_context(ImageStack([neutral_albedo], 3, size))
        n_disp = stack.enter_context(ImageStack([neutral_displacement], 1, size))
        (ca, ea), (cd, ed) = aggregate_rows(
            tens,
            [alb, disp],
            [n_alb, n_disp],
            temperature,
            block_rows=block_rows,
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
    identity,
    expressions: list,
    tiles: list,
    texture_size: int,
    temperature: float,
    params: dict,
    outputs: dict,
    inputs: dict | None,
    written: dict,
    progress,
) -> dict:
    """The manifest of one identity's wrinkle maps.

    Parameters
    ----------
    identity : str or None
    expressions : list of str
    tiles : list of int
    texture_size : int
    temperature : float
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
        "identity": identity,
        "source": "scans",
        "expressions": expressions,
        "tiles": tiles,
        "texture_size": texture_size,
        "temperature": temperature,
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
