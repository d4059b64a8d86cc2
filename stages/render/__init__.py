"""Render shards (method step 8): sampled faces rendered with Blender Cycles, with ground truth.

Only :mod:`stages.render.blender`, the small facade behind which every bpy call lives, imports
``bpy``. Importing this package does not: config validation and the DAG's dry run stay light.
Render jobs import :mod:`stages.render.blender` first, before anything that may load
pymeshlab (whose older Embree breaks a later ``import bpy``); :func:`render_shard` is loaded
on first use.

Public API
----------
* :func:`render_shard` -- the Snakemake entry point (see :mod:`stages.render.shard` for the
  output layout).
* :func:`sample_params` -- the per-image random parameters, deterministic in (seed, index).
* :func:`resolve_config`, :data:`DEFAULTS`, :data:`VARIANTS`, :func:`available_hdris`.
* :data:`SEGMENTATION_CLASSES` (id -> name, the one class table; ``left_*``/``right_*`` from
  the subject's view), :data:`SEGMENTATION_IDS` (name -> id), :data:`SIDED_CLASSES`.
* Camera helpers: :func:`look_at_camera`, :func:`world_to_camera`, :func:`intrinsics`,
  :func:`project`.
"""

from __future__ import annotations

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
    "project",
    "render_shard",
    "resolve_config",
    "sample_params",
    "world_to_camera",
]


def __getattr__(name):
    """Load :func:`render_shard` (and with it bpy) on first use."""
    if name == "render_shard":
        from stages.render.shard import render_shard

        return render_shard
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
