"""Showcase figure: one textured identity in posed expressions, without and with wrinkles.

For every named expression (:data:`stages.facemodel.expressions.DEFAULT_POSED_EXPRESSIONS` gives
the shape weights) the identity is rendered twice, ``base`` (neutral maps only) and ``full``
(the tension-blended wrinkle maps), by the render shards' scene
(:class:`stages.render.job.RenderJob`), with a frontal camera framed on the eyes and the
forehead and a fixed world light. The figure has one column per expression, ``base`` above
``full``, each crop ``size`` pixels high (composed by :mod:`stages.render.figure`)::

    python -m stages.render.showcase --model results/model/face_model.npz \\
        --pool results/renders/texture_pool.json --identity id000 \\
        --out results/report/showcase.png --config config/config.yaml
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from collections.abc import Mapping

import numpy as np
import yaml

from stages.errors import InputError
from stages.facemodel import load
from stages.facemodel.expressions import DEFAULT_POSED_EXPRESSIONS
from stages.render.config import VARIANTS, available_hdris, resolve_config
from stages.render.figure import (
    DIFFERENCE_GAIN,
    DIFFERENCE_ROW,
    ROWS,
    compose_figure,
    crops_and_stats,
    variant_difference,
    write_figure,
)
from stages.render.job import RenderJob, settings_of
from stages.render.sampling import MODEL_TO_WORLD, intrinsics, look_at_camera, world_to_camera
from stages.render.textures import check_textures, stage_udim

__all__ = [
    "DEFAULT_EXPRESSIONS",
    "DIFFERENCE_GAIN",
    "DIFFERENCE_ROW",
    "ROWS",
    "ShowcaseSettings",
    "compose_figure",
    "expression_weights",
    "frontal_view",
    "main",
    "pool_textures",
    "render_expressions",
    "render_showcase",
    "upper_face_box",
    "variant_difference",
]

#: Expressions of the default figure (keys of ``DEFAULT_POSED_EXPRESSIONS``).
DEFAULT_EXPRESSIONS = ("blink", "squint", "frown", "surprise")


@dataclasses.dataclass(frozen=True)
class ShowcaseSettings:
    """What the showcase renders and how: expressions, crop size, face, camera and light.

    Attributes
    ----------
    expressions : sequence of str or mapping
        Posed expressions (:func:`expression_weights`), left to right.
    size : int
        Height of every crop (px); the width follows the eyes-and-forehead box.
    samples : int
        Cycles samples per render.
    shape : (I,) float, optional
        Identity-shape coefficients of the face (the model's mean face by default).
    hdri : str
        One of Blender's world HDRIs (:func:`stages.render.config.available_hdris`).
    hdri_rotation, hdri_strength : float
        World rotation (degrees) and strength.
    distance : float
        Camera distance (cm).
    seed : int
        Cycles seed of every render (``base`` and ``full`` of an expression share it).
    """

    expressions: object = DEFAULT_EXPRESSIONS
    size: int = 256
    samples: int = 32
    shape: object = None
    hdri: str = "studio"
    hdri_rotation: float = 0.0
    hdri_strength: float = 1.0
    distance: float = 60.0
    seed: int = 0


# ---------------------------------------------------------------------------- inputs
def pool_textures(pool_path, identity: str, root=None) -> dict:
    """One identity's maps from a render pool listing (``texture_pool.json``).

    Parameters
    ----------
    pool_path : path
        The listing written by :func:`stages.pool.write_pool`.
    identity : str
    root : path, optional
        Folder that relative texture paths are relative to (the workflow's working
        directory); the current directory by default.

    Returns
    -------
    dict
        kind -> {tile (int): path}.

    Raises
    ------
    InputError
        The file is missing or not a pool listing, or the identity is not in it.
    """
    pool_path = os.fspath(pool_path)
    if not os.path.isfile(pool_path):
        raise InputError("render pool listing does not exist", pool_path)
    try:
        with open(pool_path, encoding="utf-8") as fh:
            doc = json.load(fh)
        textures = doc["textures"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"not a render pool listing ({exc})", pool_path) from None
    if identity not in textures:
        raise InputError(
            f"identity {identity!r} is not in the render pool; it has: {', '.join(textures)}",
            pool_path,
        )
    base = os.getcwd() if root is None else os.fspath(root)
    return {
        kind: {int(t): os.path.join(base, p) for t, p in by_tile.items()}
        for kind, by_tile in textures[identity].items()
    }


def expression_weights(model, expressions) -> dict:
    """``name -> (X,) weights`` of the model's expression shapes for named posed expressions.

    Parameters
    ----------
    model : FaceModel
    expressions : sequence of str, or mapping of str -> {shape: weight}
        Names of :data:`~stages.facemodel.expressions.DEFAULT_POSED_EXPRESSIONS`, or the posed
        expressions themselves.

    Raises
    ------
    InputError
        An unknown expression name, or a shape the model does not have.
    """
    if isinstance(expressions, str):
        expressions = [expressions]
    if isinstance(expressions, Mapping):
        posed = {str(k): dict(v) for k, v in expressions.items()}
    else:
        unknown = [e for e in expressions if e not in DEFAULT_POSED_EXPRESSIONS]
        if unknown:
            raise InputError(
                f"unknown showcase expression {unknown[0]!r}; known: "
                + ", ".join(DEFAULT_POSED_EXPRESSIONS)
            )
        posed = {e: DEFAULT_POSED_EXPRESSIONS[e] for e in expressions}
    if not posed:
        raise InputError("no showcase expressions given")
    names = list(model.expression_names)
    out = {}
    for name, shapes in posed.items():
        missing = [s for s in shapes if s not in names]
        if missing:
            raise InputError(
                f"showcase expression {name!r} needs shape(s) {missing} that the "
                f"{model.name} face model does not have"
            )
        w = np.zeros(len(names))
        w[[names.index(s) for s in shapes]] = [float(x) for x in shapes.values()]
        out[name] = w
    return out


# ---------------------------------------------------------------------------- framing
def upper_face_box(model, rest: np.ndarray, below: float = 0.3, above: float = 0.85):
    """Model-space box of the eyes and the forehead: ``[[x0, y0], [x1, y1]]`` (cm).

    In units of the eye span ``e`` (outer lid corner to outer lid corner): a quarter of ``e``
    beside the outer corners, ``below * e`` under the lowest lid point (the crow's feet and the
    lower lids) and ``above * e`` over the highest (the brows and the forehead).

    Parameters
    ----------
    model : FaceModel
    rest : (V, 3) the identity's neutral mesh (model space)
    below, above : float
    """
    lids = rest[np.concatenate([np.asarray(ix) for ix in model.eyelids.values()])]
    (x0, y0), (x1, y1) = lids[:, :2].min(axis=0), lids[:, :2].max(axis=0)
    e = x1 - x0
    return np.array([[x0 - e / 4, y0 - below * e], [x1 + e / 4, y1 + above * e]], np.float64)


def frontal_view(model, rest: np.ndarray, size: int, distance: float, sensor_width: float):
    """Camera and placement that frame :func:`upper_face_box` frontally.

    Parameters
    ----------
    model : FaceModel
    rest : (V, 3) the identity's neutral mesh
    size : int
        Image height (px); the width follows the box's aspect.
    distance : float
        Camera distance (cm) from the box's centre.
    sensor_width : float
        Blender camera sensor width (mm).

    Returns
    -------
    dict
        ``centre`` (3,) model point at the world origin, ``rotation`` (3, 3) model -> world,
        ``camera_matrix`` (4, 4), ``world_to_camera`` (4, 4), ``K`` (3, 3),
        ``focal_length`` (mm), ``resolution`` [width, height].
    """
    (x0, y0), (x1, y1) = upper_face_box(model, rest)
    lids = np.concatenate([np.asarray(ix) for ix in model.eyelids.values()])
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, rest[lids, 2].mean()])
    width = 2 * int(round(size * (x1 - x0) / (y1 - y0) / 2))
    focal = sensor_width * distance / (x1 - x0)
    cam = look_at_camera(distance, 0.0, 0.0)
    return {
        "centre": centre,
        "rotation": MODEL_TO_WORLD,
        "camera_matrix": cam,
        "world_to_camera": world_to_camera(cam),
        "K": intrinsics(focal, sensor_width, (width, int(size))),
        "focal_length": focal,
        "resolution": [width, int(size)],
    }


# ---------------------------------------------------------------------------- rendering
def render_expressions(
    model,
    textures: dict,
    weights: dict,
    cfg: dict,
    view: dict,
    *,
    variants=ROWS,
    settings: ShowcaseSettings = ShowcaseSettings(),
    progress=print,
) -> dict:
    """Render posed expressions of one textured face in every variant from one camera.

    bpy loads here. Every render uses the Cycles seed ``settings.seed``, so variants of an
    expression differ only by the wrinkle blend.

    Parameters
    ----------
    model : FaceModel
    textures : dict
        kind -> {tile: path} (:func:`stages.render.textures.check_textures` of one identity).
    weights : dict
        expression name -> (X,) expression weights (:func:`expression_weights`).
    cfg : dict
        Resolved render config; ``resolution`` must be ``view["resolution"]``.
    view : dict
        :func:`frontal_view` (or the same keys).
    variants : sequence of str
        Keys of :data:`stages.render.config.VARIANTS`.
    settings : ShowcaseSettings
        Its ``shape`` (identity-shape coefficients), ``hdri`` (one of Blender's world HDRIs),
        ``hdri_rotation``, ``hdri_strength`` and ``seed`` apply.
    progress : callable

    Returns
    -------
    dict
        ``(expression, variant)`` -> the passes of :meth:`stages.render.blender.Scene.render`
        (``rgb`` (H, W, 3) linear, ``depth`` (H, W), ``seg`` (H, W, 9), ``weights``
        (H, W, 2), ...) plus ``seconds``; ``expression`` -> ``(compression, expansion)``, the
        per-vertex weights (V,) each.
    """
    s = settings
    rest = model.vertices(identity=s.shape)
    out = {}
    with RenderJob(model, cfg, stage=tempfile.mkdtemp(prefix="showcase-")) as job:
        scene = job.open_scene()
        scene.set_textures(stage_udim(textures, job.stage))
        scene.set_camera(view["camera_matrix"], view["focal_length"])
        scene.set_world(available_hdris()[s.hdri], float(s.hdri_rotation), float(s.hdri_strength))
        for name, w in weights.items():  # one posed mesh per expression
            deformed = model.vertices(identity=s.shape, expression=w)
            comp, expa = job.tension.weights(rest, deformed)
            scene.set_mesh((deformed - view["centre"]) @ view["rotation"].T, comp, expa)
            out[name] = (comp, expa)
            for v in variants:
                scene.set_variant(*VARIANTS[v])
                scene.set_seed(int(s.seed))
                t0 = time.perf_counter()
                passes = scene.render()
                passes["seconds"] = time.perf_counter() - t0
                out[(name, v)] = passes
                progress(f"showcase: {name} {v} {passes['seconds']:.2f} s")
    return out


# ---------------------------------------------------------------------------- entry point
def render_showcase(
    model_path,
    pool_path,
    out_png,
    settings: ShowcaseSettings | None = None,
    *,
    identity: str,
    config: dict | None = None,
    root=None,
    model=None,
    progress=print,
    **fields,
) -> dict:
    """Render the showcase figure of one pool identity (see the module docstring).

    Parameters
    ----------
    model_path : path
        ``face_model.npz`` (:func:`stages.facemodel.load`).
    pool_path : path
        ``texture_pool.json`` (:func:`stages.pool.write_pool`).
    out_png : path
        The figure (written atomically).
    settings : ShowcaseSettings, optional
        Expressions, crop size, samples, face shape, light, camera distance and seed; or give
        its fields as keywords instead (``expressions=``, ``size=``, ``samples=``, ...).
    identity : str
        A textured identity of the pool.
    config : dict, optional
        The ``render`` config section (:func:`stages.render.config.resolve_config`); its
        ``tension`` sets the wrinkle weights, its displacement, skin, denoise and threads
        settings apply. Resolution, samples, camera and lighting come from the settings.
    root : path, optional
        Folder that the pool's relative paths are relative to (default: current directory).
    model : FaceModel, optional
        Already loaded model (skips reading ``model_path``).
    progress : callable
    **fields
        The fields of :class:`ShowcaseSettings` when ``settings`` is not given.

    Returns
    -------
    dict
        ``out`` (path), ``resolution`` [width, height], ``seconds`` (per render),
        ``stats``: expression -> ``{"mean", "p99"}`` of ``|full - base|`` (8-bit levels) over
        the face's pixels and ``compressed_pixels`` (pixels with compression > 0.3).

    Raises
    ------
    InputError
        Before anything renders: a missing or malformed pool, model or texture, an identity not
        in the pool, an unknown expression or HDRI, a bad size or config.
    """
    settings = settings_of(ShowcaseSettings, settings, fields, "render_showcase")
    model, weights, textures, cfg, view = _showcase_inputs(
        model_path, pool_path, identity, settings, config=config, root=root, model=model
    )
    renders = render_expressions(
        model, textures, weights, cfg, view, settings=settings, progress=progress
    )
    crops, stats = crops_and_stats(renders, list(weights))
    figure = compose_figure(crops, list(weights), rows=(*ROWS, DIFFERENCE_ROW))
    out_png = write_figure(out_png, figure, progress)
    seconds = [r["seconds"] for k, r in renders.items() if isinstance(k, tuple)]
    return {"out": out_png, "resolution": view["resolution"], "seconds": seconds, "stats": stats}


def _showcase_inputs(
    model_path, pool_path, identity: str, settings: ShowcaseSettings, *, config, root, model
):
    """Checked inputs of :func:`render_showcase`: model, weights, textures, config and view.

    Returns
    -------
    model : FaceModel
    weights : dict
        :func:`expression_weights`.
    textures : dict
        kind -> {tile: path} of the identity (checked).
    cfg : dict
        Resolved render config at the view's resolution.
    view : dict
        :func:`frontal_view`.

    Raises
    ------
    InputError
        As :func:`render_showcase`.
    """
    s = settings
    if isinstance(s.size, bool) or int(s.size) != s.size or int(s.size) < 16:
        raise InputError(f"showcase size must be an integer >= 16, got {s.size!r}")
    if model is None:
        model = load(model_path)
    if not model.eyelids:
        raise InputError("face model has no eyelids to frame the eyes", model_path)
    weights = expression_weights(model, s.expressions)
    hdris = available_hdris()
    if s.hdri not in hdris:
        raise InputError(f"unknown HDRI {s.hdri!r}; Blender ships: " + ", ".join(hdris))
    textures = check_textures(
        {identity: pool_textures(pool_path, identity, root)}, model.skin_tiles
    )[identity]
    cfg = dict(config or {})
    cfg.update(resolution=int(s.size), samples=int(s.samples))
    cfg["lighting"] = dict(cfg.get("lighting") or {}, hdris=[s.hdri])
    cfg = resolve_config(cfg)
    rest = model.vertices(identity=s.shape)
    view = frontal_view(model, rest, int(s.size), float(s.distance), cfg["camera"]["sensor_width"])
    cfg["resolution"] = view["resolution"]
    return model, weights, textures, cfg, view


def _load_configs(paths) -> dict:
    """The pipeline config layered from YAML files (later files win, key by key)."""

    def merge(a, b):
        out = dict(a)
        for k, v in b.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    doc = {}
    for path in paths or ():
        try:
            with open(path, encoding="utf-8") as fh:
                part = yaml.safe_load(fh) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise InputError(f"cannot read config ({exc})", path) from None
        if not isinstance(part, dict):
            raise InputError("config is not a mapping", path)
        doc = merge(doc, part)
    return doc


def main(argv=None) -> int:
    """Command line: ``python -m stages.render.showcase --help``."""
    p = argparse.ArgumentParser(
        prog="python -m stages.render.showcase",
        description="Render one pool identity in posed expressions, base above full, framed "
        "on the eyes and the forehead, into one PNG figure.",
    )
    p.add_argument("--model", required=True, help="face_model.npz")
    p.add_argument("--pool", required=True, help="texture_pool.json (render pool listing)")
    p.add_argument("--identity", required=True, help="textured identity of the pool")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--expressions", nargs="+", default=list(DEFAULT_EXPRESSIONS))
    p.add_argument("--size", type=int, default=256, help="crop height in px (default 256)")
    p.add_argument("--samples", type=int, default=32)
    p.add_argument(
        "--config",
        nargs="*",
        default=[],
        help="pipeline config YAML file(s), later ones win; their render and tension "
        "sections apply",
    )
    p.add_argument("--threads", type=int, default=0, help="render threads (0: automatic)")
    p.add_argument("--hdri", default="studio")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", default=None, help="folder the pool's relative paths start from")
    args = p.parse_args(argv)
    doc = _load_configs(args.config)
    config = dict(doc.get("render") or {})
    config.setdefault("tension", dict(doc.get("tension") or {}))
    config["threads"] = args.threads
    try:
        res = render_showcase(
            args.model,
            args.pool,
            args.out,
            identity=args.identity,
            expressions=args.expressions,
            size=args.size,
            samples=args.samples,
            config=config,
            hdri=args.hdri,
            seed=args.seed,
            root=args.root,
        )
    except InputError as exc:
        p.exit(2, f"error: {exc}\n")
    for name, s in res["stats"].items():
        print(
            f"{name}: |full - base| mean {s['mean']:.2f}, p99 {s['p99']:.1f} (8-bit), "
            f"{s['compressed_pixels']} px compressed > 0.3"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
