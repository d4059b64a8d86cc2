"""Render shards (method step 8): sampled faces rendered with Blender Cycles, with ground truth.

Only :mod:`stages.render.blender`, the small facade behind which every bpy call lives, imports
``bpy``. Importing this package does not: config validation and the DAG's dry run stay light.
Render jobs import :mod:`stages.render.blender` first, before anything that may load
pymeshlab (whose older Embree breaks a later ``import bpy``); the render entry points are
loaded on first use.

Every render entry point -- the shards, the showcase figure and the real-analog test set --
builds one :class:`~stages.render.job.RenderJob` (model, resolved config, tension set-up,
staging and atomic output folders, the scene), describes its images and renders them:

* :mod:`~stages.render.textures` (texture checks and staging), :mod:`~stages.render.scene`
  (the Cycles scene of a model), :mod:`~stages.render.truth` (per-image ground truth),
  :mod:`~stages.render.images` (the per-image loop and the one tension-weight function),
  :mod:`~stages.render.outputs` (file formats and tables), :mod:`~stages.render.resume`
  (atomic folders and reuse of intact images), :mod:`~stages.render.job`;
* entry points :mod:`~stages.render.shard`, :mod:`~stages.render.showcase` (with
  :mod:`~stages.render.figure`) and :mod:`~stages.render.analog`.

Public API
----------
* :func:`render_shard` -- the Snakemake entry point (see :mod:`stages.render.shard` for the
  output layout), :class:`ShardPlan`; :func:`render_showcase`, :func:`render_analog`;
  :class:`RenderJob`.
* :func:`sample_params` -- the per-image random parameters, deterministic in (seed, index).
* :func:`resolve_config`, :data:`DEFAULTS`, :data:`VARIANTS`, :func:`available_hdris`.
* :data:`SEGMENTATION_CLASSES` (id -> name, the one class table; ``left_*``/``right_*`` from
  the subject's view), :data:`SEGMENTATION_IDS` (name -> id), :data:`SIDED_CLASSES`.
* Camera helpers: :func:`look_at_camera`, :func:`world_to_camera`, :func:`intrinsics`,
  :func:`project`.
"""

from __future__ import annotations

from stages.lazy import lazy_exports
from stages.render.config import (
    DEFAULTS,
    SEGMENTATION_CLASSES,
    SEGMENTATION_IDS,
    SIDED_CLASSES,
    TEXTURE_KINDS,
    VARIANTS,
    available_hdris,
    resolve_config,
)
from stages.render.sampling import (
    STAGE_ID,
    intrinsics,
    look_at_camera,
    project,
    sample_params,
    world_to_camera,
)

__all__ = [
    "DEFAULTS",
    "SEGMENTATION_CLASSES",
    "SEGMENTATION_IDS",
    "SIDED_CLASSES",
    "STAGE_ID",
    "TEXTURE_KINDS",
    "VARIANTS",
    "available_hdris",
    "intrinsics",
    "look_at_camera",
    "RenderJob",
    "ShardPlan",
    "project",
    "render_analog",
    "render_shard",
    "render_showcase",
    "resolve_config",
    "sample_params",
    "world_to_camera",
]


#: Names loaded on first use (their modules import the render stack; bpy loads in a job).
_EXPORTS = {
    "RenderJob": ".job",
    "ShardPlan": ".shard",
    "render_analog": ".analog",
    "render_shard": ".shard",
    "render_showcase": ".showcase",
}

__getattr__, _ = lazy_exports(__name__, _EXPORTS)
