"""File-level entry point of the tension maps: one identity's registered meshes -> EXR maps.

File naming (the workflow's rules pass explicit paths; :func:`tension_map_paths` builds the
standard ones)::

    results/tension_maps/{identity}/{expr}.{tile}.exr        2 channels: compression, expansion
    results/tension_maps/{identity}/expressions.json         the expressions mapped, left out
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

from stages.errors import InputError
from stages.facemodel import FaceModel, load
from stages.imageio import write_image
from stages.io import staged_writes, write_text
from stages.tension import TensionParams

from .maps import gate_flag, iter_tension_maps, load_registered, vertex_weights
from .rows import image_header

__all__ = [
    "TENSION_LISTING",
    "TensionMapSettings",
    "mapped_expressions",
    "run_tension_maps",
    "tension_map_paths",
]

#: The tension-map folder's listing of the expressions mapped and those the gate left out.
TENSION_LISTING = "expressions.json"


def _progress(progress):
    return progress if progress is not None else (lambda *_: None)


def _model(model) -> FaceModel:
    return model if isinstance(model, FaceModel) else load(model)


def tension_map_paths(out_dir, expressions, tiles) -> dict:
    """``{expr: {tile: out_dir/expr.tile.exr}}``."""
    d = os.fspath(out_dir)
    return {e: {t: os.path.join(d, f"{e}.{t}.exr") for t in tiles} for e in expressions}


@dataclass(frozen=True)
class TensionMapSettings:
    """How :func:`run_tension_maps` makes the maps.

    Parameters
    ----------
    tension_params : dict, optional
        :class:`~stages.tension.TensionParams` keys.
    size : int, optional
        Texels per tile edge. Default: the size of ``reference_texture``.
    reference_texture : path, optional
        A texture of the identity (e.g. its clean neutral albedo) whose size the maps take.
    pad : int
        Rings of island padding.
    """

    tension_params: dict | None = None
    size: int | None = None
    reference_texture: object = None
    pad: int = 4

    def map_size(self) -> int:
        """Texels per tile edge: ``size``, else the (square) reference texture's edge.

        Raises
        ------
        InputError
            The reference texture is not square.
        """
        if self.size is not None:
            return self.size
        if self.reference_texture is None:
            raise ValueError("give size or reference_texture")
        h, w, _ = image_header(self.reference_texture)
        if h != w:
            raise InputError(f"textures must be square, found {h}x{w}", self.reference_texture)
        return h


def _gate_excluded(expression_meshes: dict, progress) -> dict:
    """``{expression: [failed checks]}`` of the registrations the quality gate flagged, or
    ``{}`` (with a warning) when every one was flagged."""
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
    return excluded


def _load_expressions(model: FaceModel, expression_meshes: dict, excluded: dict, outputs: dict):
    """The registered meshes of the expressions not ``excluded``; every one must have an
    output for every skin tile of the model."""
    exprs = {
        e: load_registered(p, model.n_vertices)
        for e, p in expression_meshes.items()
        if e not in excluded
    }  # a few dozen meshes at most
    for e in exprs:
        missing = [t for t in model.skin_tiles if t not in outputs.get(e, {})]
        if missing:
            raise ValueError(f"outputs lack expression {e!r} tiles {missing}")
    return exprs


def run_tension_maps(
    model,
    neutral_mesh,
    expression_meshes: dict,
    outputs: dict,
    settings: TensionMapSettings | None = None,
    *,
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
    settings : TensionMapSettings, optional
        Tension parameters, map size and island padding (a ``size`` or a
        ``reference_texture`` is required).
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
    settings = settings or TensionMapSettings()
    model = _model(model)
    params = TensionParams.from_dict(settings.tension_params)
    size = settings.map_size()
    if not expression_meshes:
        raise InputError("no expression meshes given for the tension maps")
    neutral = load_registered(neutral_mesh, model.n_vertices)
    excluded = _gate_excluded(expression_meshes, progress)
    exprs = _load_expressions(model, expression_meshes, excluded, outputs)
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
        maps = iter_tension_maps(model, neutral, exprs, params, int(size), pad=settings.pad)
        for e, t, img in maps:  # one map held at a time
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
