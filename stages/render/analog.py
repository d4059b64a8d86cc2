"""The "real-analog" test set: renders of the simulated scans with their TRUE wrinkles.

The training renders blend the pipeline's *estimated* wrinkle maps by mesh tension. This set
instead renders what the simulator says the faces really look like: for every posed scan of a
simulated identity (``results/scans/<identity>/``) the true mesh of that expression
(``truth/<scan>/vertices.npy``, model topology) skinned with the true textures of that
expression (``truth/<scan>/albedo.<tile>.exr``, ``displacement.<tile>.exr``: the identity's
clean skin with the wrinkles the simulator put there). Nothing the pipeline estimated is used,
so a model trained on the renders is tested on faces it did not help make.

Each image is rendered by a render job (:class:`stages.render.job.RenderJob`) in its
``base`` variant, with the truth maps staged as the neutral maps (and as the compressed and
expanded ones, so every blend is the truth map itself). Head pose, camera and lighting are
drawn by :func:`stages.render.sampling.sample_params` from ``(seed, image key)``, where the key
is a CRC of ``identity/scan/view``: an image does not depend on which other identities exist.

Eye-state scans (blink, wink, squint) get ``views`` renders each, the others ``other_views``,
so the set is rich in closed and narrowed eyes. The eye state comes from the scan's true
expression weights (:func:`eye_state_of_weights`); the simulator names ``blink``, ``squint``,
``wink_L`` and ``wink_R`` among its posed expressions (the demo library poses blink and squint;
add ``wink_L``/``wink_R`` to ``scans.expressions`` for winks).

Output: one folder in the render-shard layout, so
:func:`stages.evaluate.renders.load_shard` reads it as a LandmarkSet::

    <out_dir>/000000.png, 000000_landmarks.json, 000000_normal.exr, 000000_seg.png,
             000000_weights.npz, ...   (as in a render shard; the normals are those of the
             true mesh with its true displacement, the weights its tension against the true
             neutral)
    <out_dir>/metadata.csv   image, identity, scan, view, eye_state, expression_kind
                             (the eye state in the shards' vocabulary: neutral = eyes open), ...
    <out_dir>/manifest.json, contact_sheet.png
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import zlib
from pathlib import Path

import numpy as np

from stages.errors import InputError
from stages.facemodel import load
from stages.render.config import (
    SEGMENTATION_CLASSES,
    TEXTURE_KINDS,
    available_hdris,
    resolve_config,
)
from stages.render.job import RenderJob, StagedTextures, settings_of
from stages.render.outputs import write_tables
from stages.render.resume import partial_path
from stages.render.sampling import (
    sample_params,
)
from stages.render.textures import check_textures
from stages.simulate.truth import read_manifest, truth_paths

__all__ = [
    "AnalogPlan",
    "eye_state_of_weights",
    "list_scans",
    "render_analog",
    "truth_textures",
]

#: Eye-shape weight from which an eye counts as closed (blink) or narrowed (squint).
CLOSED_AT = 0.5
SQUINT_AT = 0.5

#: LandmarkSet eye state -> render-shard ``expression_kind`` (see stages.evaluate.renders).
KIND_OF_EYE_STATE = {"blink": "blink", "wink": "wink", "squint": "squint", "open": "neutral"}

#: Sampled parameters of an image that the real-analog metadata lists.
ROW_PARAMS = (
    "head_yaw",
    "head_pitch",
    "head_roll",
    "camera_distance",
    "focal_length",
    "camera_yaw",
    "camera_pitch",
    "hdri",
    "hdri_rotation",
    "hdri_strength",
    "render_seed",
)


def eye_state_of_weights(weights: dict) -> str:
    """``blink``, ``wink``, ``squint`` or ``open`` from ICT/ARKit-named expression weights."""
    closed = [float(weights.get(f"eyeBlink_{s}", 0.0)) >= CLOSED_AT for s in "LR"]
    if all(closed):
        return "blink"
    if any(closed):
        return "wink"
    if any(float(weights.get(f"eyeSquint_{s}", 0.0)) >= SQUINT_AT for s in "LR"):
        return "squint"
    return "open"


def list_scans(scans_dir, identities=None) -> list[tuple[str, str, dict]]:
    """``(identity, scan, weights)`` of every scan of the simulated identities, sorted.

    Only identities whose folder has ``truth/`` (a simulated library) are listed; a real scan
    library has no truth and cannot make this set.
    """
    scans_dir = Path(scans_dir)
    if not scans_dir.is_dir():
        raise InputError("scan library folder not found", scans_dir)
    names = sorted(p.name for p in scans_dir.iterdir() if (p / "manifest.json").is_file())
    if identities is not None:
        missing = sorted(set(identities) - set(names))
        if missing:
            raise InputError(f"identities {missing} are not in the scan library", scans_dir)
        names = [n for n in names if n in set(identities)]
    out = []
    for name in names:
        folder = scans_dir / name
        if not (folder / "truth").is_dir():
            raise InputError(
                "no truth/ folder: the real-analog set needs a simulated library", folder
            )
        manifest = read_manifest(folder)
        for scan in manifest["scans"]:
            out.append((name, scan, dict(manifest.get("expressions", {}).get(scan, {}))))
    if not out:
        raise InputError("no simulated identities in the scan library", scans_dir)
    return out


def truth_textures(identity_dir, scan: str, tiles) -> dict:
    """``kind -> {tile: path}`` for every render texture kind, all pointing at the truth maps.

    The true albedo and displacement of ``scan`` serve as neutral, compressed and expanded
    maps, so the render's tension blend leaves them unchanged.
    """
    paths = truth_paths(identity_dir, scan, list(tiles))
    for key in ("albedo", "displacement"):
        for t, p in paths[key].items():
            if not os.path.isfile(p):
                raise InputError(f"true {key} texture of tile {t} is missing", p)
    return {
        kind: dict(paths["displacement" if kind.endswith("displacement") else "albedo"])
        for kind in TEXTURE_KINDS
    }


def _vertices(identity_dir: Path, scan: str, n_vertices: int) -> np.ndarray:
    """(V, 3) float64: the true mesh of a scan (InputError when missing or of another model)."""
    path = identity_dir / "truth" / scan / "vertices.npy"
    if not path.is_file():
        raise InputError("true mesh of the scan is missing", path)
    v = np.load(path)
    if v.shape != (n_vertices, 3) or not np.isfinite(v).all():
        raise InputError(
            f"true mesh has shape {v.shape}, the face model has {n_vertices} vertices "
            "(simulated with another model?)",
            path,
        )
    return v.astype(np.float64)


@dataclasses.dataclass(frozen=True)
class AnalogPlan:
    """Which scans the real-analog set renders and how often.

    Attributes
    ----------
    views, other_views : int
        Renders per blink/wink/squint scan and per other scan (0 leaves those out).
    identities : list of str, optional
        Restrict to these identities.
    seed : int
    """

    views: int = 2
    other_views: int = 1
    identities: object = None
    seed: int = 0


def render_analog(
    scans_dir,
    model_path,
    out_dir,
    plan: AnalogPlan | None = None,
    *,
    config: dict | None = None,
    model=None,
    progress=print,
    **plan_fields,
) -> dict:
    """Render the real-analog set into ``out_dir`` (replaced atomically when complete).

    Parameters
    ----------
    scans_dir : path
        A simulated scan library (``results/scans``).
    model_path : path
        The ``face_model.npz`` the library was simulated from.
    out_dir : path
        Output folder (render-shard layout, see the module docstring).
    plan : AnalogPlan, optional
        Views per scan, identities and seed; or give its fields as keywords instead
        (``views=``, ``other_views=``, ``identities=``, ``seed=``).
    config : dict, optional
        The ``render`` config section (:func:`stages.render.resolve_config`); its expression
        settings are not used (the expressions are the scans').
    model : FaceModel, optional
        Already loaded model (tests).

    Returns
    -------
    dict
        ``dir``, ``images`` (count), ``eye_states`` (state -> count).
    """
    plan = settings_of(AnalogPlan, plan, plan_fields, "render_analog")
    views, other_views, seed = plan.views, plan.other_views, plan.seed
    if int(views) < 0 or int(other_views) < 0 or int(views) + int(other_views) == 0:
        raise InputError(
            f"views ({views}) and other_views ({other_views}) must be >= 0, not both 0"
        )
    cfg = resolve_config(config)
    if model is None:
        model = load(model_path)
    scans_dir = Path(scans_dir)
    scans = list_scans(scans_dir, plan.identities)
    images, textures = _image_plan(scans_dir, scans, model, views, other_views)
    hdris = available_hdris()

    out_dir = Path(out_dir)
    stage = os.path.join(partial_path(out_dir), ".textures")
    with RenderJob(model, cfg, stage=stage, finals={"base": out_dir}) as job:
        job.open_scene()  # the render shards' scene: eyes, hidden materials
        specs = _analog_specs(job, scans_dir, images, textures, hdris, seed)
        eta = job.start_clock(len(images))

        def describe(k, spec, variant, seconds):
            scan = f"{spec.info['identity']}/{spec.info['scan']}"
            return (
                f"real-analog: image {k + 1}/{len(images)} ({scan}, {spec.info['state']}) "
                f"{eta.tick(seconds)}"
            )

        # normals and segmentation: the normals experiment's truth; weights: the true mesh's
        # compression, which picks its wrinkle pixels
        outputs = ("image", "normal", "segmentation", "landmarks", "weights")
        done = job.render(specs, outputs=outputs, describe=describe, progress=progress)
        rows = [_analog_row(k, im) for k, im in enumerate(done["images"])]
        counts = {s: sum(r["eye_state"] == s for r in rows) for s in KIND_OF_EYE_STATE}
        manifest = _analog_manifest(model, seed, views, other_views, counts, cfg)
        write_tables(
            job.folders["base"], rows, done["rgb"]["base"], cfg["contact_sheet_columns"], manifest
        )
        job.commit()
    return {"dir": os.fspath(out_dir), "images": len(rows), "eye_states": counts}


def _image_plan(scans_dir: Path, scans, model, views, other_views):
    """The images to render, ``(identity, scan, eye state, view)``, and each scan's truth maps.

    Returns
    -------
    plan : list of tuple
        ``views`` images per blink, wink or squint scan, ``other_views`` per other scan.
    textures : dict
        ``(identity, scan)`` -> :func:`truth_textures` (checked by
        :func:`stages.render.textures.check_textures`).
    """
    tiles = list(model.skin_tiles)
    plan = []
    for identity, scan, weights in scans:
        state = eye_state_of_weights(weights)
        n = int(views) if state in ("blink", "wink", "squint") else int(other_views)
        plan += [(identity, scan, state, j) for j in range(n)]
    textures = {(i, s): truth_textures(scans_dir / i, s, tiles) for i, s, _, _ in plan}
    check_textures({f"{i}/{s}": t for (i, s), t in textures.items()}, tiles)
    return plan, textures


def _analog_specs(job: RenderJob, scans_dir: Path, plan, textures, hdris, seed):
    """:class:`~stages.render.images.ImageSpec` of every planned image, one at a time.

    The scan's true mesh, posed and framed as :func:`~stages.render.sampling.sample_params`
    draws for the image's key. Its tension weights against the true neutral (``tension`` of
    the render config) are passed on for the ``_weights.npz`` output only: every staged map is
    the truth map, so the blend they drive gives the truth map whatever their values.
    """
    model, cfg = job.model, job.cfg
    rest_cache = {}
    for k, (identity, scan, state, view) in enumerate(plan):
        key = zlib.crc32(f"{identity}/{scan}/{view}".encode())
        p = sample_params(model, [identity], key, seed, cfg)
        if identity not in rest_cache:
            rest_cache[identity] = _vertices(scans_dir / identity, "neutral", model.n_vertices)
        deformed = _vertices(scans_dir / identity, scan, model.n_vertices)
        staged = StagedTextures(
            (identity, scan), textures[(identity, scan)], os.path.join(job.stage, identity, scan)
        )
        info = {"identity": identity, "scan": scan, "state": state, "view": view, "params": p}
        yield job.posed_spec(
            p, rest_cache[identity], deformed, staged, stem=f"{k:06d}", info=info, hdris=hdris
        )


def _analog_row(k: int, image: dict) -> dict:
    """The ``metadata.csv`` row of the ``k``-th image (a
    :func:`~stages.render.images.render_images` record)."""
    info, p = image["info"], image["info"]["params"]
    return {
        "index": k,
        "image": f"{image['stem']}.png",
        "identity": info["identity"],
        "scan": info["scan"],
        "view": info["view"],
        "eye_state": info["state"],
        "expression_kind": KIND_OF_EYE_STATE[info["state"]],
        "landmarks_visible": int(np.sum(image["truth"]["landmarks_visible"])),
        **{name: p[name] for name in ROW_PARAMS},
    }


def _analog_manifest(model, seed, views, other_views, counts: dict, cfg: dict) -> dict:
    """``manifest.json`` of the set (``counts``: eye state -> images)."""
    return {
        "set": "real_analog",
        "what": "simulated scans rendered with their true meshes and true textures "
        "(truth/), not the pipeline's wrinkle maps",
        "seed": int(seed),
        "model": model.name,
        "views": int(views),
        "other_views": int(other_views),
        "eye_states": counts,
        "camera_convention": "OpenCV: x right, y down, z forward; pixel (0,0) is the "
        "top-left corner of the top-left pixel",
        "classes": {str(k): n for k, n in SEGMENTATION_CLASSES.items()},
        "config": {k: val for k, val in cfg.items() if k != "threads"},  # not --cores
    }


def main(argv=None) -> None:
    """``python -m stages.render.analog --scans results/scans --model ... --out ...``."""
    ap = argparse.ArgumentParser(
        prog="python -m stages.render.analog", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--scans", required=True, help="simulated scan library (results/scans)")
    ap.add_argument("--model", required=True, help="face_model.npz the library was made from")
    ap.add_argument("--out", required=True, help="output folder (render-shard layout)")
    ap.add_argument("--views", type=int, default=2, help="renders per blink/wink/squint scan")
    ap.add_argument("--other-views", type=int, default=1, help="renders per other scan")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=None, help="image size (render default)")
    ap.add_argument("--samples", type=int, default=None, help="Cycles samples (render default)")
    args = ap.parse_args(argv)
    config = {k: v for k, v in (("resolution", args.resolution), ("samples", args.samples)) if v}
    res = render_analog(
        args.scans,
        args.model,
        args.out,
        views=args.views,
        other_views=args.other_views,
        seed=args.seed,
        config=config,
    )
    print(f"real-analog set: {res['images']} images in {res['dir']}: {res['eye_states']}")


if __name__ == "__main__":
    main()
