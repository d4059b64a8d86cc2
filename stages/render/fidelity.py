"""Render-space truth: one simulated identity rendered three ways, for scanned and novel expressions.

For every expression of one identity, one face, pose, camera, light and seed are rendered as

* ``base``: the identity's pipeline textures, no wrinkles (the clean neutral), as the shards'
  ``base`` variant renders it;
* ``full``: the same textures with the pipeline's wrinkle maps blended by the mesh tension of
  the expression, as the shards' ``full`` variant renders it;
* ``truth``: the simulator's own albedo and displacement for that expression mesh
  (:func:`stages.simulate.expression_truth.expression_truth`), through the same material;
* ``true_neutral``: the simulator's clean neutral textures on the same mesh, so that the true
  wrinkles' own change (``truth - true_neutral``) is known apart from what the pipeline's
  neutral differs from the true one.

The mesh is the simulator's true expression mesh in every variant, posed and lit as
:func:`~stages.render.sampling.sample_params` draws for the identity's key. Expressions are
the identity's scans (``kind`` ``scanned``) and any others given (``novel``: mixes no scan
holds, :func:`stages.facemodel.expressions.novel_expressions`).

Output (written atomically)::

    <out_dir>/<expression>/{base,full,truth,true_neutral}.png             the renders
    <out_dir>/<expression>/{base,full,truth,true_neutral}_normal.exr      camera-space normals
    <out_dir>/<expression>/{base,full,truth,true_neutral}_seg.png         segmentation (class ids)
    <out_dir>/<expression>/landmarks.json                    projected iBUG-68 and eyelids
    <out_dir>/<expression>/weights.npz                       the tension blend's weights
    <out_dir>/manifest.json                                  identity, seed, expressions, framing

:func:`stages.evaluate.fidelity.score_folder` measures them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import zlib

from stages.errors import InputError
from stages.imageio import write_image
from stages.io import write_text
from stages.render.config import TEXTURE_KINDS
from stages.render.images import render_images
from stages.render.job import RenderJob, StagedTextures
from stages.render.resume import partial_path, replace_dir
from stages.render.sampling import sample_params
from stages.render.textures import check_textures
from stages.simulate.expression_truth import IdentityTruth
from stages.simulate.truth import read_manifest

__all__ = ["FidelityPlan", "VIEWS", "render_fidelity_views"]

#: The renders of every expression (``true_neutral``: the simulator's clean neutral on the
#: expression mesh, which tells the wrinkles' change from the pipeline neutral's own error).
VIEWS = ("base", "full", "truth", "true_neutral")
#: What each render writes (the normals and segmentation are the metrics' inputs).
OUTPUTS = ("image", "normal", "segmentation", "landmarks", "weights")


@dataclasses.dataclass(frozen=True)
class FidelityPlan:
    """Which identity and expressions are rendered.

    Attributes
    ----------
    identity : str
    identity_dir : path
        The simulated identity's folder (``results/scans/<identity>``): its manifest gives
        the library's seed, the identity's index, texture size and scanned expressions.
    novel : dict of str -> dict of str -> float
        Expressions no scan holds (name -> shape weights), rendered beside the scanned ones.
    seed : int
        Render seed (pose, camera, light and Cycles seed).
    """

    identity: str
    identity_dir: object
    novel: dict = dataclasses.field(default_factory=dict)
    seed: int = 0


def _expressions(plan: FidelityPlan, manifest: dict) -> list[tuple[str, str, dict]]:
    """``(name, kind, weights)`` of every expression: the scanned ones, then the novel ones."""
    scanned = [(n, "scanned", dict(w)) for n, w in manifest["expressions"].items()]
    clash = sorted(set(plan.novel) & set(manifest["expressions"]))
    if clash:
        raise InputError(f"novel expressions {clash} are names of scanned expressions")
    return scanned + [(n, "novel", dict(w)) for n, w in plan.novel.items()]


def _stage_maps(albedo: dict, displacement: dict, folder: str, tiles) -> dict:
    """Write per-tile maps into ``folder``: ``kind -> {tile: path}``, every kind these maps
    (the tension blend then leaves them unchanged)."""
    os.makedirs(folder, exist_ok=True)
    paths = {"albedo": {}, "displacement": {}}
    for t in tiles:
        for key, maps in (("albedo", albedo), ("displacement", displacement)):
            paths[key][t] = os.path.join(folder, f"{key}.{t}.exr")
            write_image(paths[key][t], maps[t], dtype="float")
    return {k: dict(paths["displacement" if k.endswith("displacement") else "albedo"])
            for k in TEXTURE_KINDS}  # fmt: skip


def _view_params(job: RenderJob, plan: FidelityPlan) -> dict:
    """The identity's one pose, camera, light and seed (:func:`~stages.render.sampling.sample_params`)."""
    key = zlib.crc32(f"fidelity/{plan.identity}".encode())
    return sample_params(job.model, [plan.identity], key, plan.seed, job.cfg)


def _arrange(passes: dict, tmp: str, names) -> None:
    """Move ``<view>/<name>*`` of the render passes into ``<tmp>/<name>/<view>*``."""
    for name in names:
        os.makedirs(os.path.join(tmp, name), exist_ok=True)
        for view, folder in passes.items():
            for suffix in (".png", "_normal.exr", "_seg.png"):
                os.replace(
                    os.path.join(folder, name + suffix), os.path.join(tmp, name, view + suffix)
                )
        for suffix, target in (
            ("_landmarks.json", "landmarks.json"),
            ("_weights.npz", "weights.npz"),
        ):
            os.replace(os.path.join(passes["base"], name + suffix), os.path.join(tmp, name, target))
    for folder in passes.values():
        shutil.rmtree(folder)


def _render_views(job: RenderJob, plan: FidelityPlan, expression, passes: dict, label: str,
                  progress) -> None:  # fmt: skip
    """Render one expression's views into ``passes`` (view -> folder).

    ``expression`` is ``(name, truth, maps)`` with ``maps`` the staged textures of ``own`` (the
    pipeline's), ``truth`` and ``true_neutral``. Returns the view's pixel footprint (mm per
    pixel at the face centre).
    """
    name, truth, maps = expression
    stage = job.stage
    p = _view_params(job, plan)
    staged = StagedTextures(("own", plan.identity), maps["own"], os.path.join(stage, "own", name))
    own = job.posed_spec(
        p, truth.neutral_vertices, truth.vertices, staged, stem=name, info={"params": p}
    )

    def describe(i, spec, variant, seconds):
        view = spec.texture_key[0] if spec.texture_key[0] != "own" else variant
        return f"{label} {view}: {seconds:.1f} s"

    folders = {"base": passes["base"], "full": passes["full"]}
    render_images(job.scene, job.model, [own], folders, outputs=OUTPUTS, describe=describe,
                  progress=progress)  # fmt: skip
    for view in ("truth", "true_neutral"):
        spec = dataclasses.replace(
            own, textures=maps[view], texture_key=(view, name),
            stage_dir=os.path.join(stage, "staged", view, name),
        )  # fmt: skip
        render_images(job.scene, job.model, [spec], {"base": passes[view]}, outputs=OUTPUTS,
                      describe=describe, progress=progress)  # fmt: skip
    return own.info["mm_per_pixel"]


def render_fidelity_views(model, textures: dict, plan: FidelityPlan, out_dir, *, config,
                          progress=print) -> list[dict]:  # fmt: skip
    """Render the :data:`VIEWS` of every expression into ``out_dir``.

    Parameters
    ----------
    model : FaceModel
        The model the library was simulated from.
    textures : dict
        kind -> {tile: path}: the identity's pipeline textures, as the render pool lists them.
    plan : FidelityPlan
    out_dir : path
        Replaced atomically when every render is written.
    config : dict
        Resolved ``render`` config (:func:`stages.render.config.resolve_config`).

    Returns
    -------
    list of dict
        Per expression: ``expression``, ``kind``, ``weights`` and ``mm_per_pixel``.
    """
    tiles = list(model.skin_tiles)
    check_textures({plan.identity: textures}, tiles)
    manifest = read_manifest(plan.identity_dir)
    expressions = _expressions(plan, manifest)
    out_dir = os.fspath(out_dir)
    tmp = partial_path(out_dir)
    shutil.rmtree(tmp, ignore_errors=True)
    passes = {v: os.path.join(tmp, f".{v}") for v in VIEWS}
    for folder in passes.values():
        os.makedirs(folder)
    stage = os.path.join(tmp, ".textures")
    person = IdentityTruth(
        model,
        seed=manifest["seed"],
        identity_index=manifest["identity_index"],
        texture_size=manifest["texture_size"],
    )
    try:
        with RenderJob(model, config, stage=stage) as job:
            job.open_scene()
            neutral, footprint = None, {}
            for k, (name, kind, weights) in enumerate(expressions):
                truth = person.expression(weights)
                if neutral is None:  # the identity's true neutral maps, staged once
                    neutral = _stage_maps(truth.neutral_albedo, truth.neutral_displacement,
                                          os.path.join(stage, "true_neutral"), tiles)  # fmt: skip
                views = {
                    "own": textures,
                    "truth": _stage_maps(truth.albedo, truth.displacement,
                                         os.path.join(stage, "truth", name), tiles),
                    "true_neutral": neutral,
                }  # fmt: skip
                label = f"fidelity {plan.identity}: {k + 1}/{len(expressions)} {name} ({kind})"
                footprint[name] = _render_views(job, plan, (name, truth, views), passes, label,
                                                progress)  # fmt: skip
        _arrange(passes, tmp, [e[0] for e in expressions])
        rows = [{"expression": n, "kind": k, "weights": w, "mm_per_pixel": footprint[n]}
                for n, k, w in expressions]  # fmt: skip
        framing = {"mode": config["framing"]["mode"], "resolution": config["resolution"]}
        write_text(
            os.path.join(tmp, "manifest.json"),
            json.dumps({"identity": plan.identity, "seed": plan.seed, "expressions": rows,
                        "framing": framing}, indent=1, sort_keys=True) + "\n",
        )  # fmt: skip
        replace_dir(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows
