"""One render job: the set-up that the shards, the showcase and the real-analog set share.

A :class:`RenderJob` holds the face model, the resolved render config, the tension set-up
(:class:`~stages.render.images.ImageTension`), the texture staging folder, the job's atomic
output folders and, once built, the Cycles scene. An entry point validates its inputs, builds
the job, opens its scene (bpy loads there), describes its images
(:class:`~stages.render.images.ImageSpec`), renders them (:meth:`RenderJob.render`), writes
its tables and commits the folders::

    with RenderJob(model, cfg, stage=stage, finals={"base": out_dir}) as job:
        job.open_scene()
        done = job.render(specs, describe=describe)
        ...  # tables into job.folders["base"]
        job.commit()

Leaving the ``with`` block closes the scene and removes the staging and partial folders
(after :meth:`RenderJob.commit` the partial folders are the final ones, moved into place).
"""

from __future__ import annotations

import os
import shutil
from typing import NamedTuple

from stages.render.config import available_hdris
from stages.render.images import ImageSpec, ImageTension, RenderClock, render_images
from stages.render.outputs import IMAGE_OUTPUTS
from stages.render.resume import partial_dirs, replace_dir
from stages.render.sampling import framing_info, head_transform, image_camera
from stages.render.scene import build_scene


class StagedTextures(NamedTuple):
    """One image's textures: ``maps`` (kind -> {tile: path}), linked into ``folder`` when the
    image's ``key`` differs from the image before it."""

    key: object
    maps: dict
    folder: str


def settings_of(cls, settings, fields: dict, what: str):
    """``settings``, or a ``cls`` (a settings dataclass) made of ``fields``; not both.

    Parameters
    ----------
    cls : type
        The frozen dataclass of an entry point's settings.
    settings : cls or None
    fields : dict
        Keyword arguments naming fields of ``cls``.
    what : str
        The entry point (for the error).

    Raises
    ------
    TypeError
        Both given, or a field that ``cls`` does not have.
    """
    if settings is None:
        return cls(**fields)
    if fields:
        raise TypeError(f"{what} got a {cls.__name__} and its fields {sorted(fields)}")
    return settings


class RenderJob:
    """The model, config, scene, tension, staging and output folders of one render job.

    Parameters
    ----------
    model : FaceModel
    cfg : dict
        Resolved render config (:func:`stages.render.config.resolve_config`).
    stage : path
        Folder the textures are staged in (:func:`stages.render.textures.stage_udim`);
        removed when the job ends.
    finals : dict, optional
        variant -> the final output folder. Each gets a fresh partial folder
        (:func:`stages.render.resume.partial_dirs`, made here) that the job writes into and
        :meth:`commit` moves into place.
    log : callable
        Receives the scene's messages (the device it renders on).

    Attributes
    ----------
    folders : dict
        variant -> the partial folder the job writes.
    tension : ImageTension
        The tension set-up of the model under ``cfg``: :meth:`ImageTension.weights` gives an
        image's per-vertex wrinkle weights.
    scene : stages.render.blender.Scene or None
        The scene, once :meth:`open_scene` built it.
    clock : RenderClock or None
        The clock of :meth:`start_clock`.
    """

    def __init__(self, model, cfg: dict, *, stage, finals: dict | None = None, log=print):
        self.model = model
        self.cfg = cfg
        self.stage = os.fspath(stage)
        self.log = log
        self.finals = {v: os.fspath(p) for v, p in (finals or {}).items()}
        self.tension = ImageTension.of(model, cfg)
        self.folders = partial_dirs(self.finals)
        self.scene = None
        self.clock = None

    def __enter__(self) -> RenderJob:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open_scene(self):
        """Build the Cycles scene of the model (bpy loads here: inputs are checked by now)."""
        self.scene = build_scene(self.model, self.cfg, log=self.log)
        return self.scene

    def start_clock(self, total: int) -> RenderClock:
        """A :class:`~stages.render.images.RenderClock` of ``total`` renders, started now."""
        self.clock = RenderClock(total)
        return self.clock

    def posed_spec(self, params: dict, rest, deformed, textures: StagedTextures, *, stem: str,
                   info: dict, hdris: dict | None = None) -> ImageSpec:  # fmt: skip
        """The :class:`~stages.render.images.ImageSpec` of a mesh of the model's topology.

        ``deformed`` (V, 3) is posed, framed and lit as ``params``
        (:func:`~stages.render.sampling.sample_params`) draws, its tension weights taken
        against ``rest``, the identity's neutral; ``hdris`` (name -> file) defaults to
        :func:`~stages.render.config.available_hdris`.
        """
        model, cfg, p = self.model, self.cfg, params
        rot, centre = head_transform(model, rest, p)
        comp, expa = self.tension.weights(rest, deformed)
        cam = image_camera(model, rest, p, cfg)
        hdris = available_hdris() if hdris is None else hdris
        return ImageSpec(
            stem=stem,
            texture_key=textures.key,
            textures=textures.maps,
            stage_dir=textures.folder,
            world=(deformed - centre) @ rot.T,
            compression=comp,
            expansion=expa,
            camera_matrix=cam["camera_matrix"],
            world_to_camera=cam["world_to_camera"],
            K=cam["K"],
            focal_length=p["focal_length"],
            hdri=hdris[p["hdri"]],
            hdri_rotation=p["hdri_rotation"],
            hdri_strength=p["hdri_strength"],
            render_seed=p["render_seed"],
            info={**info, **framing_info(cam)},
        )

    def render(self, specs, *, outputs=IMAGE_OUTPUTS, describe, progress=print, kept=None):
        """:func:`~stages.render.images.render_images` of ``specs`` into :attr:`folders`."""
        return render_images(
            self.scene,
            self.model,
            specs,
            self.folders,
            outputs=outputs,
            describe=describe,
            progress=progress,
            kept=kept,
        )

    def commit(self) -> None:
        """Remove the staged textures and move every partial folder to its final place."""
        shutil.rmtree(self.stage, ignore_errors=True)
        for v, final in self.finals.items():
            replace_dir(self.folders[v], final)

    def close(self) -> None:
        """Close the scene; remove the staging folder and what is left of the partial ones."""
        if self.scene is not None:
            self.scene.close()
        shutil.rmtree(self.stage, ignore_errors=True)
        for d in self.folders.values():
            shutil.rmtree(d, ignore_errors=True)
