"""Render one shard: validation, the per-image loop, ground truth and the shard's outputs.

Output layout (one folder per variant and shard, written atomically)::

    <out_dir>/<variant>/<shard>/
        000123.png               RGB render, 8-bit sRGB
        000123_depth.exr         (H, W) float, channel Z: camera-space depth z (cm, model
                                 units); 0 = background
        000123_normal.exr        (H, W, 3) half, channels N.X, N.Y, N.Z: unit normals in
                                 OpenCV camera space (x right, y down, z forward; facing the
                                 camera = negative z); 0 = background
        000123_seg.png           (H, W) uint8 classes (manifest.json "classes", from
                                 stages.render.config.SEGMENTATION_CLASSES; left/right are
                                 the subject's own)
        000123_landmarks.json    68 landmarks and eyelid polylines: pixel (x, y), depth,
                                 visibility; camera intrinsics K and world_to_camera
        000123_weights.npz       per-vertex compression / expansion (V,) and their image
                                 (H, W, 2) as rendered (an AOV of the interpolated weights)
        metadata.csv             one row per image: every sampled parameter
        contact_sheet.png        thumbnails of the shard's renders
        manifest.json            classes, conventions, variant, config, model

The depth and normal EXRs are data, not colour: their channel names carry no colour space
(:data:`~stages.render.outputs.DEPTH_EXR`, :data:`~stages.render.outputs.NORMAL_EXR`) and
their headers hold string attributes
``tw:units`` and ``tw:convention``. Readers take the channels by index, in the order above.

Image indices of shard ``k`` are ``k * images_per_shard + (0 .. images_per_shard - 1)``; every
draw depends on ``(seed, index)`` only, so outputs do not depend on how many shards run.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time

import numpy as np

from stages.errors import InputError
from stages.facemodel import load
from stages.render.config import (
    SEGMENTATION_CLASSES,
    available_hdris,
    check_variants,
    resolve_config,
)
from stages.render.job import RenderJob, StagedTextures, settings_of
from stages.render.outputs import write_tables
from stages.render.resume import remove_stale_partials, reuse_intact
from stages.render.sampling import image_meshes, sample_params
from stages.render.textures import check_textures
from stages.render.truth import face_box_share

#: The variants a shard renders by default (keys of :data:`~stages.render.config.VARIANTS`).
DEFAULT_VARIANTS = ("base", "albedo_only", "displacement_only", "full")


@dataclasses.dataclass(frozen=True)
class ShardPlan:
    """Which images one shard renders, in which variants, and the shard's name.

    Attributes
    ----------
    shard, n_shards, images_per_shard : int
        Shard ``shard`` (0-based) of ``n_shards`` renders image indices
        ``shard * images_per_shard + i``.
    variants : sequence of str
        Subset of ``base``, ``albedo_only``, ``displacement_only``, ``full``.
    seed : int
    shard_name : str, optional
        Folder name of the shard (default ``str(shard)``; Snakemake's scatter items are
        named ``1-of-4`` and so on). Every log line names the shard by it, or, when it is not
        given, by the scatter item's form ``<shard + 1>-of-<n_shards>``.
    """

    shard: int
    n_shards: int
    images_per_shard: int
    variants: tuple = DEFAULT_VARIANTS
    seed: int = 0
    shard_name: str | None = None

    @property
    def label(self) -> str:
        """How the log lines name the shard."""
        if self.shard_name is None:
            return f"{int(self.shard) + 1}-of-{int(self.n_shards)}"
        return str(self.shard_name)

    @property
    def folder(self) -> str:
        """The shard's folder name under ``<out_dir>/<variant>/``."""
        return str(int(self.shard)) if self.shard_name is None else str(self.shard_name)

    @property
    def indices(self) -> list:
        """The image indices of the shard."""
        n = int(self.images_per_shard)
        return [int(self.shard) * n + k for k in range(n)]


def _checked_plan(plan: ShardPlan, variants: list) -> ShardPlan:
    """``plan`` with its checked ``variants`` and integer numbers (InputError when bad)."""
    _check_shard_numbers(plan.shard, plan.n_shards, plan.images_per_shard)
    return dataclasses.replace(
        plan,
        shard=int(plan.shard),
        n_shards=int(plan.n_shards),
        images_per_shard=int(plan.images_per_shard),
        variants=tuple(variants),
        seed=int(plan.seed),
    )


def render_shard(
    model_path,
    identity_textures: dict,
    out_dir,
    plan: ShardPlan | None = None,
    *,
    config: dict | None = None,
    model=None,
    reuse: dict | None = None,
    progress=print,
    **plan_fields,
) -> dict:
    """Render one shard (:class:`ShardPlan`) for every variant.

    Parameters
    ----------
    model_path : path
        ``face_model.npz`` (:func:`stages.facemodel.load`).
    identity_textures : dict
        identity -> kind -> (tile -> path, or a path with ``<UDIM>``), kinds
        :data:`~stages.render.config.TEXTURE_KINDS`.
    out_dir : path
        ``results/renders``; writes ``<out_dir>/<variant>/<shard>/``.
    plan : ShardPlan, optional
        The shard, its images and variants; or give its fields as keywords instead
        (``shard=``, ``n_shards=``, ``images_per_shard=``, ``variants=``, ``seed=``,
        ``shard_name=``).
    config : dict
        The ``render`` config section (:data:`~stages.render.config.DEFAULTS`).
    model : FaceModel, optional
        Already loaded model (skips reading ``model_path``; tests).
    reuse : dict, optional
        variant -> ``(folder, {file name: sha256})``: an earlier render of this shard with the
        same inputs, moved aside when a file of it was found damaged
        (:func:`stages.records.salvaged`). Its images whose files all have their written sha256
        are kept (:func:`~stages.render.resume.reuse_intact`), the others rendered again; the
        folders are removed once the shard is written.
    progress : callable
        Receives the log lines: the scene's device, then one line per image and variant with
        its seconds, the mean so far and the time left (renders left times that mean).

    Returns
    -------
    dict
        ``dirs`` (variant -> folder), ``seconds`` (per image and variant), ``setup_seconds``,
        ``indices``, ``device`` (what Cycles renders on, :attr:`Scene.device`).

    Raises
    ------
    InputError
        Before anything renders: unknown variant, bad config (resolution <= 0, unknown HDRI,
        unknown key), bad shard numbers, missing or malformed texture, a model without UVs.
    """
    t_start = time.perf_counter()
    plan = settings_of(ShardPlan, plan, plan_fields, "render_shard")
    variants = check_variants(plan.variants)
    cfg = resolve_config(config)
    plan = _checked_plan(plan, variants)
    model = _shard_model(model_path, model)
    textures = check_textures(identity_textures, model.skin_tiles)
    hdri_paths = available_hdris()
    log = _shard_log(progress, plan.label)
    with _shard_job(model, cfg, os.fspath(out_dir), plan, log) as job:
        kept = _keep_intact(reuse, job.folders, plan.shard, plan.images_per_shard, log)
        scene = job.open_scene()  # bpy loads here: validation passed
        setup = time.perf_counter() - t_start
        log(
            f"scene built in {setup:.2f} s ({model.name} model, {len(plan.variants)} variant(s) "
            f"of {plan.images_per_shard} images, device {scene.device})"
        )
        result = _render_images(job, plan, textures, hdri_paths, kept, progress)
        job.commit()
        for old, _ in (reuse or {}).values():
            shutil.rmtree(old, ignore_errors=True)
    result["setup_seconds"] = setup
    result["device"] = scene.device
    result["dirs"] = job.finals
    return result


def _shard_job(model, cfg: dict, out_dir: str, plan: ShardPlan, log) -> RenderJob:
    """The shard's render job: ``<out_dir>/<variant>/<shard>`` folders, staging in ``out_dir``.

    What a killed render of the shard left is removed first
    (:func:`~stages.render.resume.remove_stale_partials`).
    """
    remove_stale_partials(out_dir, plan.folder, plan.variants)
    finals = {v: os.path.join(out_dir, v, plan.folder) for v in plan.variants}
    stage = os.path.join(out_dir, f".textures-{plan.folder}-{os.getpid()}")
    return RenderJob(model, cfg, stage=stage, finals=finals, log=log)


def _check_shard_numbers(shard, n_shards, images_per_shard) -> None:
    """InputError unless ``0 <= shard < n_shards``, ``n_shards >= 1``, ``images_per_shard >= 0``."""
    for name, value in (("n_shards", n_shards), ("images_per_shard", images_per_shard)):
        if int(value) != value or int(value) < (1 if name == "n_shards" else 0):
            raise InputError(f"render {name} must be a positive integer, got {value!r}")
    if not (0 <= int(shard) < int(n_shards)):
        raise InputError(f"render shard {shard!r} is outside 0..{int(n_shards) - 1}")


def _shard_model(model_path, model):
    """The face model (``model``, else loaded from ``model_path``); InputError without UVs."""
    if model is None:
        model = load(model_path)
    if len(model.uvs) == 0 or len(model.uv_faces.indices) == 0:
        raise InputError("face model has no UVs; textures cannot be mapped", model_path)
    return model


def _keep_intact(reuse, tmp_dirs, shard: int, n_images: int, log) -> dict:
    """:func:`~stages.render.resume.reuse_intact` of the shard's images (``{}`` without ``reuse``), with a log line."""
    if not reuse:
        return {}
    stems = [f"{shard * n_images + k:06d}" for k in range(n_images)]
    kept = reuse_intact(reuse, tmp_dirs, stems)
    total = len(stems) * len(tmp_dirs)
    log(f"{sum(map(len, kept.values()))} of {total} renders kept from the earlier render")
    return kept


def _shard_log(progress, label: str):
    """``progress`` with ``render shard <label>: `` after a message's ``warning: `` if any."""
    warn = "warning: "

    def log(message: str) -> None:
        if message.startswith(warn):
            progress(f"{warn}render shard {label}: {message[len(warn) :]}")
        else:
            progress(f"render shard {label}: {message}")

    return log


def _shard_specs(job: RenderJob, plan: ShardPlan, textures: dict, hdri_paths: dict):
    """:class:`~stages.render.images.ImageSpec` of every image of a shard, one at a time."""
    model, cfg, pool = job.model, job.cfg, sorted(textures)
    for index in plan.indices:
        p = sample_params(model, pool, index, plan.seed, cfg)
        rest, deformed = image_meshes(model, p)
        staged = StagedTextures(p["identity"], textures[p["identity"]],
                                os.path.join(job.stage, p["identity"]))  # fmt: skip
        yield job.posed_spec(p, rest, deformed, staged, stem=f"{index:06d}", info=p,
                             hdris=hdri_paths)  # fmt: skip


def _render_images(job: RenderJob, plan: ShardPlan, textures, hdri_paths, kept, progress):
    """Render a shard's images into the job's folders and write its tables, sheets, manifests.

    ``kept``: variant -> stems already in the job's folders (reused), not rendered.
    """
    label, n_images, variants = plan.label, plan.images_per_shard, plan.variants
    specs = _shard_specs(job, plan, textures, hdri_paths)
    eta = job.start_clock(n_images * len(variants) - sum(map(len, kept.values())))

    def describe(k, spec, variant, seconds):
        p = spec.info
        return (
            f"render shard {label}: image {k + 1}/{n_images} {variant} (index {p['index']}, "
            f"{p['identity']}, {p['expression_kind']}) {eta.tick(seconds)}"
        )

    done = job.render(specs, describe=describe, progress=progress, kept=kept)
    n, wall = len(done["seconds"]), time.perf_counter() - eta.start
    progress(
        f"render shard {label}: {n} renders in {wall:.1f} s ({wall / max(n, 1):.2f} s each, "
        f"{sum(done['seconds']):.1f} s of it rendering and writing)"
    )
    rows = [
        (im["stem"], _metadata_row(job.model, im["info"], im["truth"])) for im in done["images"]
    ]
    for v in variants:
        table = [{"variant": v, "image": f"{stem}.png", **row} for stem, row in rows]
        manifest = {**_shard_manifest(job, plan, v), "framing": _framing_summary(job.cfg, rows)}
        write_tables(
            job.folders[v], table, done["rgb"][v], job.cfg["contact_sheet_columns"], manifest
        )
    return {"seconds": done["seconds"], "indices": plan.indices}


def _shard_manifest(job: RenderJob, plan: ShardPlan, variant: str) -> dict:
    """``manifest.json`` of one variant's shard folder."""
    return {
        "variant": variant,
        "shard": plan.shard,
        "indices": plan.indices,
        "seed": plan.seed,
        "model": job.model.name,
        "classes": {str(k): n for k, n in SEGMENTATION_CLASSES.items()},
        "class_sides": "left_* and right_* are the subject's own left and right (the "
        "subject's left eye is on the image's right in a frontal view)",
        "camera_convention": "OpenCV: x right, y down, z forward; pixel (0,0) is the "
        "top-left corner of the top-left pixel",
        "depth": "channel Z: camera-space z in model units (cm); 0 = background",
        "normal": "channels N.X, N.Y, N.Z: unit normals in camera space (OpenCV axes), "
        "facing the camera = negative z; 0 = background",
        "device": job.scene.device,
        # the scene settings; not the thread count, which follows --cores and must not
        # change the outputs (same config, same bytes at any core count)
        "config": {k: val for k, val in job.cfg.items() if k != "threads"},
    }


def _framing_summary(cfg: dict, rows: list) -> dict:
    """The manifest's framing: mode and [min, median, max] footprint and face share of the shard."""

    def spread(key):
        values = np.array([row[key] for _, row in rows], float)
        return [round(float(f(values)), 4) for f in (np.min, np.median, np.max)]

    return {
        "mode": cfg["framing"]["mode"],
        "mm_per_pixel": spread("mm_per_pixel"),
        "face_box_share": spread("face_box_share"),
        "about": "[min, median, max] over the shard's images; mm_per_pixel: the pixel footprint "
        "on the skin at the face centre (camera distance / focal length in pixels); "
        "face_box_share: the share of the frame width the 68 projected landmarks span",
    }


def _metadata_row(model, p: dict, truth: dict) -> dict:
    """The ``metadata.csv`` row of one image: its sampled parameters and visible landmarks."""
    row = {
        k: v
        for k, v in p.items()
        if k not in ("identity_coeffs", "expression") and not isinstance(v, np.ndarray)
    }
    row["landmarks_visible"] = int(np.sum(truth["landmarks_visible"]))
    row["face_box_share"] = face_box_share(truth)
    for name, a in zip(model.identity_names, p["identity_coeffs"], strict=True):
        row[f"id.{name}"] = float(a)
    for name, w in zip(model.expression_names, p["expression"], strict=True):
        row[f"expr.{name}"] = float(w)
    return row
