"""The render texture pool: every textured identity's neutral and wrinkle-map files.

Render shards read the same pool. Listing it once (:func:`write_pool`, the ``list_render_pool``
rule) and giving each shard that one file as its input, instead of every texture, keeps the
DAG small: at the paper's scale (208 identities, 1,000 shards) the per-shard texture inputs
were about a million file nodes and most of a four-minute dry run.
"""

from __future__ import annotations

import json
import os

from stages.errors import InputError
from stages.io import write_text
from stages.layout import MAP_NAMES, WRINKLES, wrinkle_map


def texture_pool(identities, clean_root, tiles, wrinkles_root=WRINKLES) -> dict:
    """``{identity: {kind: {tile: path}}}`` with the kinds of ``stages.render.TEXTURE_KINDS``.

    The neutral textures are the identity's clean neutral
    (``<clean_root>/<identity>/neutral/{albedo,displacement}.<tile>.exr``).
    """
    pool = {}
    for identity in identities:
        neutral = os.path.join(clean_root, identity, "neutral")
        pool[identity] = {
            "neutral_albedo": {t: os.path.join(neutral, f"albedo.{t}.exr") for t in tiles},
            "neutral_displacement": {
                t: os.path.join(neutral, f"displacement.{t}.exr") for t in tiles
            },
            **{
                m: {t: wrinkle_map(identity, m, t, wrinkles_root) for t in tiles} for m in MAP_NAMES
            },
        }
    return pool


def write_pool(path, identities, clean_root, tiles, wrinkles_root=WRINKLES, progress=print):
    """Check that every pool file exists and write the pool with file sizes as JSON.

    Raises
    ------
    InputError
        A texture of the pool is missing (named).
    """
    pool = texture_pool(identities, clean_root, tiles, wrinkles_root)
    sizes = {}
    for kinds in pool.values():
        for by_tile in kinds.values():
            for p in by_tile.values():
                if not os.path.isfile(p):
                    raise InputError("render pool texture does not exist", p)
                sizes[p] = os.path.getsize(p)
    doc = {"identities": list(pool), "tiles": [int(t) for t in tiles], "textures": pool,
           "bytes": sizes}  # fmt: skip
    write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    progress(f"render pool: {len(pool)} identities, {len(sizes)} files, "
             f"{sum(sizes.values()) / 2**20:.1f} MiB")  # fmt: skip
    return doc


def read_pool(path) -> dict:
    """The pool that :func:`write_pool` listed, as :func:`texture_pool` returns it.

    Identities in the listing's order, kinds in the canonical order, tiles as integers.

    Raises
    ------
    InputError
        The listing cannot be read or lacks an identity's texture kind.
    """
    try:
        with open(path) as fh:
            doc = json.load(fh)
        listed = doc["textures"]
        kinds = ("neutral_albedo", "neutral_displacement", *MAP_NAMES)
        return {
            identity: {k: {int(t): p for t, p in listed[identity][k].items()} for k in kinds}
            for identity in doc["identities"]
        }
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"cannot read the render pool listing ({exc})", path) from None


def pool_paths(path) -> list:
    """Every texture file the listing names, sorted (``[]`` when it cannot be read)."""
    try:
        pool = read_pool(path)
    except InputError:
        return []
    return sorted(
        {p for kinds in pool.values() for tiles in kinds.values() for p in tiles.values()}
    )
