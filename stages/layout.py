"""The results layout: every folder and file name the workflow's stages write and read.

The workflow (``workflow/rules/common.smk``) and the tests build their paths from here; the
stage code itself takes paths as arguments and never names the results folder. All paths are
relative to the work directory.

Layout::

    results/model/face_model.npz
    results/scans/<identity>/...                        (simulated libraries only)
    results/registered/<identity>/<scan>.npz, .json
    results/textures/<identity>/<scan>/<kind>.<tile>.exr
    results/textures_clean/<identity>/<scan>/<kind>.<tile>.exr
    results/wrinkles/<identity>/<map>.<tile>.exr, manifest.json, preview.png
    results/renders/<variant>/<shard>/...
    results/analog/real_analog/...
    results/evaluation/..., results/report/...
"""

from __future__ import annotations

import os

#: Root of everything the workflow writes.
RESULTS = "results"

MODEL = os.path.join(RESULTS, "model", "face_model.npz")
SCANS = os.path.join(RESULTS, "scans")
REGISTERED = os.path.join(RESULTS, "registered")
TEXTURES = os.path.join(RESULTS, "textures")
CLEAN = os.path.join(RESULTS, "textures_clean")
MASKS = os.path.join(RESULTS, "masks")
TENSION = os.path.join(RESULTS, "tension_maps")
WRINKLES = os.path.join(RESULTS, "wrinkles")
GRAFT = os.path.join(RESULTS, "graft")
RENDERS = os.path.join(RESULTS, "renders")
ANALOG = os.path.join(RESULTS, "analog", "real_analog")
EVALUATION = os.path.join(RESULTS, "evaluation")
REPORT = os.path.join(RESULTS, "report")
ATLAS = os.path.join(RESULTS, "atlas")

#: The four wrinkle maps of an identity, in manifest order:
#: ``results/wrinkles/<identity>/<name>.<tile>.exr``.
MAP_NAMES = (
    "compressed_albedo",
    "compressed_displacement",
    "expanded_albedo",
    "expanded_displacement",
)
#: The textures every scan is baked to, per skin tile: ``<kind>.<tile>.exr``.
TEXTURE_KINDS = ("albedo", "displacement")
#: The render shards' texture pool listing.
TEXTURE_POOL = os.path.join(RENDERS, "texture_pool.json")
#: The graft candidate listing. Its leading underscore keeps it apart from the selections,
#: ``results/graft/{identity}.json``: no identity name starts with one.
GRAFT_CANDIDATES = os.path.join(GRAFT, "_candidates.json")


def texture(identity: str, scan: str, kind: str, tile: int, clean: bool = False) -> str:
    """A baked (or, with ``clean``, cleaned) texture of one scan in one skin tile."""
    return os.path.join(CLEAN if clean else TEXTURES, identity, scan, f"{kind}.{tile}.exr")


def clean_neutral(identity: str, kind: str, tile: int) -> str:
    """The identity's clean neutral texture (the background of cleanup and the render base)."""
    return texture(identity, "neutral", kind, tile, clean=True)


def wrinkle_map(identity: str, name: str, tile: int, root: str = WRINKLES) -> str:
    """One wrinkle map of an identity (``name`` in :data:`MAP_NAMES`)."""
    return os.path.join(root, identity, f"{name}.{tile}.exr")


def registration(identity: str, scan: str) -> str:
    """The registered mesh of one scan."""
    return os.path.join(REGISTERED, identity, f"{scan}.npz")


def render_shard(variant: str, item: str) -> str:
    """The folder of one render shard of one variant."""
    return os.path.join(RENDERS, variant, item)
