"""Wrinkle maps from expression scans (the paper's "Tension-Weighted Wrinkle Maps").

Per identity with expression scans:

1. :func:`tension_maps` / :func:`run_tension_maps`: tension of every registered expression mesh
   against the registered neutral, split into compression and expansion weights and rasterised
   into UV space (one batched tension call, one rasterisation of all channels per tile).
2. :func:`aggregate` / :func:`run_aggregate`: per texel, a softmax over the expressions plus the
   neutral (zero tension) weights the cleaned expression textures into the compressed and the
   expanded map, for albedo and displacement (:mod:`stages.wrinkles.aggregate` gives the exact
   formula and what the temperature does).

Identities without expression scans get their maps by grafting (:mod:`stages.graft`).
"""

from __future__ import annotations

from .aggregate import DEFAULT_BLOCK_ROWS, aggregate, aggregate_rows, softmax_weights
from .maps import UVSampler, iter_tension_maps, load_registered, tension_maps, vertex_weights
from .rows import ArrayRows, ImageStack, image_header
from .run import (
    FORMULA,
    MAP_NAMES,
    AggregateFiles,
    AggregateSettings,
    run_aggregate,
    wrinkle_map_paths,
)
from .tension_run import (
    TENSION_LISTING,
    TensionMapSettings,
    mapped_expressions,
    run_tension_maps,
    tension_map_paths,
)

__all__ = [
    "DEFAULT_BLOCK_ROWS",
    "FORMULA",
    "MAP_NAMES",
    "TENSION_LISTING",
    "AggregateFiles",
    "AggregateSettings",
    "ArrayRows",
    "ImageStack",
    "aggregate",
    "aggregate_rows",
    "mapped_expressions",
    "image_header",
    "load_registered",
    "run_aggregate",
    "run_tension_maps",
    "softmax_weights",
    "tension_map_paths",
    "tension_maps",
    "TensionMapSettings",
    "iter_tension_maps",
    "UVSampler",
    "vertex_weights",
    "wrinkle_map_paths",
]
