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


def _gate_failed(path) -> list:
    """The failed checks of one registration report (``[]`` when it passed)."""
    try:
        with open(path) as fh:
            gate = json.load(fh).get("gate") or {}
    except (OSError, ValueError, AttributeError) as exc:
        raise InputError(f"cannot read the registration report ({exc})", path) from None
    if gate.get("passed", True):
        return []
    return [str(c) for c in gate.get("failed", [])] or ["gate"]


def gate_flags(reports) -> dict:
    """``{identity: [reasons]}`` of the identities left out for a flagged registration.

    With ``registration.on_fail: warn`` a registration that fails the quality gate is written
    with ``gate.passed`` false in its report instead of stopping the job. An identity is left
    out of the graft candidates and the render pool when its neutral is flagged, or when every
    one of its expression scans is (a single flagged expression only leaves that expression
    out of the identity's wrinkle maps). A report without a ``gate`` entry passes.

    Parameters
    ----------
    reports : dict of identity -> list of path
        Per identity, its neutral registration's report first
        (``results/registered/{identity}/neutral.json``), then its expression scans' reports.

    Raises
    ------
    InputError
        A report cannot be read (named).
    """
    flags = {}
    for identity, paths in (reports or {}).items():
        paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        neutral = _gate_failed(paths[0])
        expressions = [_gate_failed(p) for p in paths[1:]]
        if neutral:
            flags[identity] = [f"neutral: {'/'.join(neutral)}"]
        elif expressions and all(expressions):
            flags[identity] = ["every expression scan"]
    return flags


def _file_sizes(paths, what) -> dict:
    sizes = {}
    for p in paths:
        if not os.path.isfile(p):
            raise InputError(f"{what} does not exist", p)
        sizes[p] = os.path.getsize(p)
    return sizes


def _excluded_note(excluded: dict) -> str:
    if not excluded:
        return ""
    names = ", ".join(f"{i} ({'; '.join(c)})" for i, c in sorted(excluded.items()))
    return f"; left out, flagged by the registration quality gate: {names}"


def write_pool(
    path, identities, clean_root, tiles, wrinkles_root=WRINKLES, reports=None, progress=print
):
    """Check that every pool file exists and write the pool with file sizes as JSON.

    ``reports`` (``{identity: [neutral report, expression reports...]}``) leaves out the
    identities whose registrations the quality gate flagged (:func:`gate_flags`); they are
    listed under ``excluded``.

    Raises
    ------
    InputError
        A texture of the pool is missing (named), or every identity is flagged.
    """
    excluded = gate_flags(reports)
    kept = [i for i in identities if i not in excluded]
    if identities and not kept:
        raise InputError(
            "every identity of the render pool failed the registration quality gate "
            f"({', '.join(sorted(excluded))}); nothing can be rendered",
            path,
        )
    pool = texture_pool(kept, clean_root, tiles, wrinkles_root)
    files = [p for kinds in pool.values() for by_tile in kinds.values() for p in by_tile.values()]
    sizes = _file_sizes(files, "render pool texture")
    doc = {"identities": list(pool), "tiles": [int(t) for t in tiles], "textures": pool,
           "bytes": sizes, "excluded": excluded}  # fmt: skip
    write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    progress(f"render pool: {len(pool)} identities, {len(sizes)} files, "
             f"{sum(sizes.values()) / 2**20:.1f} MiB{_excluded_note(excluded)}")  # fmt: skip
    return doc


def write_candidates(path, candidates, clean_root, tiles, reports=None, progress=print) -> dict:
    """List the graft candidates once: the clean neutral albedo of every identity with wrinkle
    maps whose registration passed the quality gate, with file sizes, as JSON.

    Every ``select_graft_source`` job takes this one file as its input instead of every
    candidate's albedo, so the DAG grows linearly with the identities (with one input per
    candidate and target it grew as their product). A changed albedo reruns this listing,
    which reruns the selections.

    Raises
    ------
    InputError
        An albedo is missing (named), or no candidate passed the gate.
    """
    excluded = gate_flags(reports)
    kept = [c for c in candidates if c not in excluded]
    if not kept:
        flagged = f" (flagged: {', '.join(sorted(excluded))})" if excluded else ""
        raise InputError(
            "no identity with expression scans passed the registration quality gate"
            f"{flagged}: there is no graft source for the identities without expression scans",
            path,
        )
    listed = {
        c: {str(t): os.path.join(clean_root, c, "neutral", f"albedo.{t}.exr") for t in tiles}
        for c in kept
    }
    sizes = _file_sizes([p for by_tile in listed.values() for p in by_tile.values()],
                        "graft candidate albedo")  # fmt: skip
    doc = {"candidates": listed, "tiles": [int(t) for t in tiles], "bytes": sizes,
           "excluded": excluded}  # fmt: skip
    write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    progress(f"graft candidates: {len(listed)}{_excluded_note(excluded)}")
    return doc


def read_candidates(path) -> dict:
    """``{candidate: {tile: albedo path}}`` (tiles as integers) of :func:`write_candidates`.

    Raises
    ------
    InputError
        The listing cannot be read.
    """
    try:
        with open(path) as fh:
            listed = json.load(fh)["candidates"]
        return {c: {int(t): p for t, p in by_tile.items()} for c, by_tile in listed.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"cannot read the graft candidate listing ({exc})", path) from None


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
