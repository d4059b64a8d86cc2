"""Render shards (method step 8): sampled faces rendered with Blender Cycles, with ground truth.

Only this package imports ``bpy``; it does so first (``import stages.render`` loads bpy before
anything else can load pymeshlab, whose older Embree breaks a later ``import bpy``). All bpy
calls live behind the small facade :mod:`stages.render.blender`.

Public API
----------
* :func:`render_shard` -- the Snakemake entry point (see :mod:`stages.render.shard` for the
  output layout).
* :func:`sample_params` -- the per-image random parameters, deterministic in (seed, index).
* :func:`resolve_config`, :data:`DEFAULTS`, :data:`VARIANTS`, :data:`SEGMENTATION_CLASSES`,
  :func:`available_hdris`.
* Camera helpers: :func:`look_at_camera`, :func:`world_to_camera`, :func:`intrinsics`,
  :func:`project`.
"""

from __future__ import annotations

import bpy  # noqa: F401, I001 - load bpy before anything that may load pymeshlab

from stages.render.config import (
    DEFAULTS,
    SEGMENTATION_CLASSES,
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
from stages.render.shard import render_shard

__all__ = [
    "DEFAULTS",
    "SEGMENTATION_CLASSES",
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
