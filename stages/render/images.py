"""The per-image loop of every render job: prepared images, their tension weights, the clock.

An entry point describes its images as :class:`ImageSpec` (mesh, per-vertex wrinkle weights
from :meth:`ImageTension.weights`, camera, world, textures) and :func:`render_images` renders
each in every variant and writes its outputs (:mod:`stages.render.outputs`). The scene is a
:class:`stages.render.blender.Scene`; this module does not import bpy itself.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from stages.render.config import VARIANTS
from stages.render.outputs import IMAGE_OUTPUTS, write_render
from stages.render.resume import read_rgb, read_truth
from stages.render.textures import stage_udim
from stages.render.truth import image_truth
from stages.tension import TensionParams, VertexGraph, tension_weights


@dataclasses.dataclass(frozen=True)
class ImageTension:
    """The mesh-tension set-up of a render job: its parameters and the model's vertex graph.

    Attributes
    ----------
    params : stages.tension.TensionParams
        From the render config's ``tension`` section.
    graph : stages.tension.VertexGraph
        Of the face model's edges.
    edges : (E, 2) int
        The face model's edges.
    """

    params: TensionParams
    graph: VertexGraph
    edges: np.ndarray

    @classmethod
    def of(cls, model, cfg: dict) -> ImageTension:
        """The tension set-up of ``model`` under the resolved render config ``cfg``."""
        params = TensionParams.from_dict(cfg["tension"])
        return cls(params, VertexGraph(model.edges, model.n_vertices), model.edges)

    def weights(self, rest: np.ndarray, deformed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-vertex ``(compression, expansion)`` (V,) each of one expression mesh.

        Parameters
        ----------
        rest : (V, 3) float
            The face's neutral mesh.
        deformed : (V, 3) float
            The same face in the image's expression.
        """
        _, comp, expa = tension_weights(rest, deformed[None], self.edges, self.params, self.graph)
        return np.ascontiguousarray(comp[0]), np.ascontiguousarray(expa[0])


@dataclasses.dataclass
class ImageSpec:
    """One prepared image for :func:`render_images`: mesh, camera, world and textures.

    Attributes
    ----------
    stem : str
        File name stem of the image's outputs (``"000123"``).
    texture_key : hashable
        Consecutive images with equal keys share their textures (loaded once).
    textures : dict
        kind -> {tile: path} (:func:`~stages.render.textures.check_textures` of one identity).
    stage_dir : str
        Folder that :func:`~stages.render.textures.stage_udim` links the textures into.
    world : (V, 3) float
        World-space vertices.
    compression, expansion : (V,) float
        Per-vertex wrinkle weights of the tension blend.
    camera_matrix : (4, 4) float
        Blender camera-to-world matrix.
    world_to_camera : (4, 4) float
        OpenCV world-to-camera matrix.
    K : (3, 3) float
        Camera intrinsics (pixels).
    focal_length : float
        Lens focal length (mm).
    hdri : str
        World HDRI file.
    hdri_rotation, hdri_strength : float
        World rotation (degrees) and strength.
    render_seed : int
        Cycles seed.
    info : dict
        The caller's own description of the image (its sampled parameters), handed back
        with the image's ground truth.
    """

    stem: str
    texture_key: object
    textures: dict
    stage_dir: str
    world: np.ndarray
    compression: np.ndarray
    expansion: np.ndarray
    camera_matrix: np.ndarray
    world_to_camera: np.ndarray
    K: np.ndarray
    focal_length: float
    hdri: str
    hdri_rotation: float
    hdri_strength: float
    render_seed: int
    info: dict


def render_images(
    scene,
    model,
    specs,
    folders: dict,
    *,
    outputs=IMAGE_OUTPUTS,
    describe,
    progress=print,
    kept=None,
) -> dict:
    """Render prepared images in every variant and write their outputs.

    Per image: the textures (when the spec's ``texture_key`` changes), mesh, camera, world and
    seed are set, the ground truth is projected
    (:func:`~stages.render.truth.image_truth`), then every variant is
    rendered into its folder and reported by one progress line.

    Parameters
    ----------
    scene : stages.render.blender.Scene
        :func:`stages.render.scene.build_scene` of ``model``.
    model : FaceModel
    specs : iterable of ImageSpec
        Consumed one at a time (a generator keeps one image's geometry in memory).
    folders : dict
        variant (keys of :data:`~stages.render.config.VARIANTS`) -> output folder, in render
        order.
    outputs : sequence of str
        Which of :data:`~stages.render.outputs.IMAGE_OUTPUTS` to write: ``image`` (``<stem>.png``), ``depth``,
        ``normal``, ``segmentation`` (``_seg.png``), ``landmarks`` (``_landmarks.json``) and
        ``weights`` (``_weights.npz``).
    describe : callable
        ``describe(k, spec, variant, seconds) -> str``: the progress line of the ``k``-th
        image (0-based) in ``variant``, rendered and written in ``seconds``.
    progress : callable
    kept : dict, optional
        variant -> stems whose files are already in the variant's folder (reused from an
        earlier render: :func:`~stages.render.resume.reuse_intact`); those are read back, not rendered. An image
        kept in every variant is not set up in the scene at all.

    Returns
    -------
    dict
        ``images``: per image, ``{"stem", "info", "truth"}`` (``truth`` as written to
        ``_landmarks.json``); ``rgb``: variant -> the (H, W, 3) uint8 renders; ``seconds``:
        per image and variant rendered.
    """
    images, rgbs, seconds = [], {v: [] for v in folders}, []
    kept = kept or {}
    current, loaded = None, False
    for k, spec in enumerate(specs):  # per-image loop
        todo = [v for v in folders if spec.stem not in kept.get(v, ())]
        if not todo:  # every variant reused
            truth = read_truth(folders[next(iter(folders))], spec.stem)
            images.append({"stem": spec.stem, "info": spec.info, "truth": truth})
            for v, folder in folders.items():
                rgbs[v].append(read_rgb(folder, spec.stem))
            continue
        if not loaded or spec.texture_key != current:
            scene.release_images()
            scene.set_textures(stage_udim(spec.textures, spec.stage_dir))
            current, loaded = spec.texture_key, True
        truth = _set_image(scene, model, spec)
        images.append({"stem": spec.stem, "info": spec.info, "truth": truth})
        for v, folder in folders.items():
            if v not in todo:
                rgbs[v].append(read_rgb(folder, spec.stem))
                continue
            t0 = time.perf_counter()
            scene.set_variant(*VARIANTS[v])
            rgb = write_render(scene.render(), spec, truth, folder, outputs)
            rgbs[v].append(rgb)
            dt = time.perf_counter() - t0
            seconds.append(dt)
            progress(describe(k, spec, v, dt))
    return {"images": images, "rgb": rgbs, "seconds": seconds}


def _set_image(scene, model, spec: ImageSpec) -> dict:
    """Set the image's mesh, camera, world and seed in ``scene``; its projected ground truth."""
    scene.set_mesh(spec.world, spec.compression, spec.expansion)
    scene.set_camera(spec.camera_matrix, spec.focal_length)
    scene.set_world(spec.hdri, spec.hdri_rotation, spec.hdri_strength)
    scene.set_seed(spec.render_seed)
    cam_position = spec.camera_matrix[:3, 3]
    return image_truth(model, spec.world, spec.world_to_camera, spec.K, scene.visible, cam_position)


def clock(seconds: float) -> str:
    """``h:mm:ss`` of a duration (rounded to the second)."""
    s = round(max(float(seconds), 0.0))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class RenderClock:
    """Time per render, the mean so far and the time left of ``total`` renders (log lines).

    The mean is the wall time since ``start`` per render done, so it includes each image's
    preparation (mesh, tension weights, ground truth, textures) as well as its renders; the
    time left is the renders left times that mean.
    """

    def __init__(self, total: int, start: float | None = None):
        self.total = int(total)
        self.done = 0
        self.start = time.perf_counter() if start is None else float(start)

    def tick(self, seconds: float, now: float | None = None) -> str:
        """Count one render of ``seconds``; ``"2.31 s (mean 2.40 s, ETA 0:01:07)"``."""
        now = time.perf_counter() if now is None else float(now)
        self.done += 1
        mean = (now - self.start) / self.done
        left = max(self.total - self.done, 0)
        return f"{seconds:.2f} s (mean {mean:.2f} s, ETA {clock(left * mean)})"
