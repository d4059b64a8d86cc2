"""The results layout: every folder and file name the workflow's stages write and read.

The workflow's rule files (``workflow/rules/*.smk``) and the tests build their paths from here;
the stage code itself takes paths as arguments and never names the results folder. All paths
are relative to the work directory.

Layout::

    results/model/face_model.npz
    results/atlas/<expression>/tension.npz, preview.png, stats.json; results/atlas/stats.csv
    results/scans/<identity>/...                        (simulated libraries only)
    results/registered/<identity>/<scan>.npz, .json, .png
    results/textures/<identity>/<scan>/<kind>.<tile>.exr, coverage.<tile>.png, edit.<tile>.png
    results/textures_clean/<identity>/<scan>/<kind>.<tile>.exr, preview.png (repair.json)
    results/masks/coarse.<tile>.png, results/masks/<identity>/fine.<tile>.png, fine_preview.png
    results/tension_maps/<identity>/...
    results/wrinkles/<identity>/<map>.<tile>.exr, manifest.json, preview.png
    results/graft/<identity>.json, results/graft/_candidates.json
    results/renders/<variant>/<shard>/..., results/renders/texture_pool.json
    results/analog/real_analog/...
    results/landmarks/<variant>/..., results/normals/<variant>/...
    results/evaluation/..., results/report/...

Wildcard patterns: every path function takes its names as arguments, and a rule passes
Snakemake wildcards for them (:data:`IDENTITY`, :data:`SCAN`, :data:`TILE`, ...), e.g.
``texture(IDENTITY, SCAN, "albedo", TILE)`` is
``results/textures/{identity}/{expression}/albedo.{tile}.exr``; the workflow expands
:data:`TILE` over the skin tiles itself (``per_tile`` in ``workflow/rules/common.smk``).
Logs and benchmarks (``logs/``, ``benchmarks/``) lie outside the results folder and are named
by the rules.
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
LANDMARKS = os.path.join(RESULTS, "landmarks")
NORMALS = os.path.join(RESULTS, "normals")
FIDELITY = os.path.join(RESULTS, "fidelity")
#: Every identity's fidelity rows in one table (stages.evaluate.fidelity.COLUMNS).
FIDELITY_TABLE = os.path.join(FIDELITY, "fidelity.csv")

#: Snakemake wildcards of the rules' patterns (pass them for a path function's names).
IDENTITY = "{identity}"
#: A scan of an identity (the neutral or a posed expression), or a model expression.
SCAN = "{expression}"
TILE = "{tile}"
VARIANT = "{variant}"
FRAMING = "{framing}"
SHARD = "{scatteritem}"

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
#: The tension atlas over every expression.
ATLAS_STATS = os.path.join(ATLAS, "stats.csv")


def texture(identity: str, scan: str, kind: str, tile: int, clean: bool = False) -> str:
    """A baked (or, with ``clean``, cleaned) texture of one scan in one skin tile."""
    return os.path.join(CLEAN if clean else TEXTURES, identity, scan, f"{kind}.{tile}.exr")


def clean_neutral(identity: str, kind: str, tile: int) -> str:
    """The identity's clean neutral texture (the background of cleanup and the render base)."""
    return texture(identity, "neutral", kind, tile, clean=True)


def wrinkle_map(identity: str, name: str, tile: int, root: str = WRINKLES) -> str:
    """One wrinkle map of an identity (``name`` in :data:`MAP_NAMES`)."""
    return os.path.join(root, identity, f"{name}.{tile}.exr")


def registration(identity: str, scan: str, ext: str = "npz") -> str:
    """The registered mesh of one scan (``ext``: ``json``, its report; ``png``, its preview)."""
    return os.path.join(REGISTERED, identity, f"{scan}.{ext}")


def atlas(expression: str, name: str) -> str:
    """A file of one model expression's tension atlas (``tension.npz``, ``preview.png``, ...)."""
    return os.path.join(ATLAS, expression, name)


def scan_folder(identity: str) -> str:
    """A simulated identity's scan folder, in the real-scan input layout."""
    return os.path.join(SCANS, identity)


def baked_mask(identity: str, scan: str, kind: str, tile: int) -> str:
    """A mask baked with a scan's textures (``kind``: ``coverage`` or ``edit``), one tile."""
    return os.path.join(TEXTURES, identity, scan, f"{kind}.{tile}.png")


def clean_file(identity: str, scan: str, name: str) -> str:
    """Another file of a cleaned scan (``preview.png``; the neutral's ``repair.json``)."""
    return os.path.join(CLEAN, identity, scan, name)


def coarse_mask(tile: int) -> str:
    """The identity-agnostic coarse mask of one skin tile."""
    return os.path.join(MASKS, f"coarse.{tile}.png")


def fine_mask(identity: str, tile: int) -> str:
    """The identity's fine mask of one skin tile."""
    return os.path.join(MASKS, identity, f"fine.{tile}.png")


def fine_preview(identity: str) -> str:
    """The preview of the identity's fine mask."""
    return os.path.join(MASKS, identity, "fine_preview.png")


def tension_maps(identity: str) -> str:
    """The folder of an identity's per-expression tension maps."""
    return os.path.join(TENSION, identity)


def wrinkle_file(identity: str, name: str, root: str = WRINKLES) -> str:
    """Another file of an identity's wrinkle maps (``manifest.json``, ``preview.png``)."""
    return os.path.join(root, identity, name)


def wrinkle_maps(identity: str, tiles) -> list:
    """Every wrinkle map of an identity: :data:`MAP_NAMES` order, then ``tiles`` order."""
    return [wrinkle_map(identity, name, tile) for name in MAP_NAMES for tile in tiles]


def maps_by_name(files, tiles) -> dict:
    """``{map name: {tile: path}}`` of a :func:`wrinkle_maps` list made with ``tiles``."""
    files, tiles = list(files), list(tiles)
    if len(files) != len(MAP_NAMES) * len(tiles):
        raise ValueError(f"{len(files)} wrinkle maps for {len(tiles)} tile(s)")
    return {
        name: dict(zip(tiles, files[i * len(tiles) : (i + 1) * len(tiles)], strict=True))
        for i, name in enumerate(MAP_NAMES)
    }


def graft_selection(identity: str) -> str:
    """The graft source chosen for an identity without expression scans."""
    return os.path.join(GRAFT, f"{identity}.json")


def landmark_model(variant: str, name: str = "model.pt") -> str:
    """A file of one variant's landmark CNN (``model.pt``, ``train.json``)."""
    return os.path.join(LANDMARKS, variant, name)


def normals_model(variant: str, name: str = "model.pt") -> str:
    """A file of one variant's normals U-Net (``model.pt``, ``train.json``)."""
    return os.path.join(NORMALS, variant, name)


def evaluation(name: str) -> str:
    """A file of the evaluation (``summary.md``, ``<set>.csv``, ``models/<model>.csv``, ...)."""
    return os.path.join(EVALUATION, name)


def report(name: str) -> str:
    """A figure or page of the report (``<figure>.png``, ``registration.html``)."""
    return os.path.join(REPORT, name)


def fidelity(framing: str, identity: str) -> str:
    """One identity's render-space truth folder at one framing (views per expression)."""
    return os.path.join(FIDELITY, framing, identity)


def fidelity_figure(framing: str, identity: str) -> str:
    """One identity's fidelity figure at one framing: base | full | truth | differences."""
    return os.path.join(FIDELITY, framing, f"{identity}.png")


def render_shard(variant: str, item: str) -> str:
    """The folder of one render shard of one variant."""
    return os.path.join(RENDERS, variant, item)
