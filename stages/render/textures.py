"""Texture checks and staging of the render jobs (no bpy).

:func:`check_textures` validates every map of every identity before anything renders;
:func:`stage_udim` links one identity's maps under the ``<kind>.<tile>.exr`` names that
Blender's UDIM images read.
"""

from __future__ import annotations

import os
import shutil

import OpenImageIO as oiio

from stages.errors import InputError
from stages.render.config import TEXTURE_KINDS


def _expand_textures(identity: str, maps, tiles) -> dict:
    """``kind -> {tile: path}`` from a mapping by tile or a ``<UDIM>`` path pattern."""
    out = {}
    for kind in TEXTURE_KINDS:
        if kind not in maps:
            raise InputError(
                f"textures of identity {identity!r} lack {kind!r}; need: {', '.join(TEXTURE_KINDS)}"
            )
        value = maps[kind]
        if isinstance(value, (str, os.PathLike)):
            value = {t: os.fspath(value).replace("<UDIM>", str(t)) for t in tiles}
        by_tile = {int(t): os.fspath(p) for t, p in dict(value).items()}
        missing = [t for t in tiles if t not in by_tile]
        if missing:
            raise InputError(
                f"textures of identity {identity!r}: {kind} has no file for UDIM tile(s) {missing}"
            )
        out[kind] = {t: by_tile[t] for t in tiles}
    return out


def _header(path: str):
    """``(width, height, channels)`` of a texture file; InputError when missing or unreadable."""
    if not os.path.isfile(path):
        raise InputError("texture file does not exist", path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise InputError(f"cannot open texture: {oiio.geterror()}", path)
    spec = inp.spec()
    inp.close()
    return spec.width, spec.height, spec.nchannels


def _check_tile(identity: str, maps: dict, tile) -> None:
    """InputError unless every map of one tile has the right channels and one size."""
    sizes = {}
    for kind in TEXTURE_KINDS:
        path = maps[kind][tile]
        w, h, c = _header(path)
        want = (1,) if kind.endswith("displacement") else (3, 4)
        if c not in want:
            raise InputError(
                f"{kind} texture must have {' or '.join(map(str, want))} channel(s), found {c}",
                path,
            )
        sizes[path] = (w, h)
    if len(set(sizes.values())) > 1:
        first = next(iter(sizes.values()))
        bad = next(p for p, s in sizes.items() if s != first)
        raise InputError(
            f"texture size {sizes[bad]} differs from {first} of the other maps of "
            f"identity {identity!r} in tile {tile}",
            bad,
        )


def check_textures(identity_textures: dict, tiles) -> dict:
    """Validate every texture file (exists, readable, channels, same size per tile).

    Parameters
    ----------
    identity_textures : dict
        identity -> kind -> (tile -> path, or a path with ``<UDIM>``), kinds
        :data:`~stages.render.config.TEXTURE_KINDS`.
    tiles : sequence of int
        The UDIM tiles every kind needs.

    Returns
    -------
    dict identity -> kind -> tile -> path
    """
    if not identity_textures:
        raise InputError("no textured identities given (identity_textures is empty)")
    out = {}
    for identity, maps in identity_textures.items():
        maps = _expand_textures(str(identity), maps, tiles)
        for t in tiles:
            _check_tile(identity, maps, t)
        out[str(identity)] = maps
    return out


def stage_udim(maps: dict, folder: str) -> dict:
    """Symlink (or copy) one identity's maps as ``<kind>.<tile>.exr``; kind -> first tile path."""
    os.makedirs(folder, exist_ok=True)
    out = {}
    for kind, by_tile in maps.items():
        for t, path in by_tile.items():
            dst = os.path.join(folder, f"{kind}.{t}.exr")
            if not os.path.lexists(dst):
                try:
                    os.symlink(os.path.abspath(path), dst)
                except OSError:
                    shutil.copyfile(path, dst)
        out[kind] = os.path.join(folder, f"{kind}.{min(by_tile)}.exr")
    return out
