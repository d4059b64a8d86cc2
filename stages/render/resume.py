"""Atomic output folders and resuming a damaged render (no bpy).

A render job writes into fresh ``.<name>.partial-<pid>`` folders beside its final ones
(:func:`partial_dirs`) and moves them into place when complete (:func:`replace_dir`). A shard
that a killed run left behind is cleaned up (:func:`remove_stale_partials`); the intact images
of an earlier render of the same inputs are linked into the new folders (:func:`reuse_intact`)
and read back (:func:`read_rgb`, :func:`read_truth`) instead of rendered again.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np

from stages.imageio import read_image
from stages.records import sha256
from stages.render.outputs import IMAGE_SUFFIXES


def partial_path(final) -> str:
    """``<parent>/.<name>.partial-<pid>``: where this process writes the folder ``final``."""
    final = os.fspath(final)
    parent, name = os.path.split(final)
    return os.path.join(parent, f".{name}.partial-{os.getpid()}")


def partial_dirs(finals: dict) -> dict:
    """Fresh, empty :func:`partial_path` folders of ``finals`` (key -> final folder).

    The parents are made; a partial folder of the same process id is removed first.
    """
    out = {}
    for key, final in finals.items():
        tmp = partial_path(final)
        os.makedirs(os.path.dirname(tmp) or os.curdir, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        os.makedirs(tmp)
        out[key] = tmp
    return out


def remove_stale_partials(out_dir, shard_name: str, variants) -> list:
    """Remove what a killed render of this shard left: partial and old shard folders, staging.

    ``<variant>/.<shard>.partial-<pid>``, ``<variant>/<shard>.old-<pid>`` and
    ``.textures-<shard>-<pid>`` of any process id (one job renders a shard at a time). Returns
    the removed paths.
    """
    out_dir = os.fspath(out_dir)
    wanted = [(out_dir, f".textures-{shard_name}-")]
    wanted += [(os.path.join(out_dir, v), f".{shard_name}.partial-") for v in variants]
    wanted += [(os.path.join(out_dir, v), f"{shard_name}.old-") for v in variants]
    removed = []
    for folder, prefix in wanted:
        if not os.path.isdir(folder):
            continue
        for name in os.listdir(folder):
            if name.startswith(prefix) and name[len(prefix) :].isdigit():
                path = os.path.join(folder, name)
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
    return removed


def read_rgb(folder: str, stem: str) -> np.ndarray:
    """(H, W, 3) uint8: an image's render as written (``<stem>.png``)."""
    rgb = read_image(os.path.join(folder, f"{stem}{IMAGE_SUFFIXES['image']}"), channels=3)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def read_truth(folder: str, stem: str) -> dict:
    """An image's ground truth as written (``<stem>_landmarks.json``)."""
    with open(os.path.join(folder, f"{stem}{IMAGE_SUFFIXES['landmarks']}"), encoding="utf-8") as fh:
        return json.load(fh)


def reuse_intact(reuse: dict, folders: dict, stems) -> dict:
    """Link the intact image files of an earlier render into the new shard folders.

    Parameters
    ----------
    reuse : dict
        variant -> ``(folder, {file name: sha256})``: an earlier render of the shard and what
        was written there (:func:`stages.records.salvaged`).
    folders : dict
        variant -> the new (partial) shard folder.
    stems : sequence of str
        The shard's image stems.

    Returns
    -------
    dict
        variant -> the stems whose every file (:data:`IMAGE_SUFFIXES`) has its written sha256
        and was linked (or copied) into the new folder; an image with any damaged or missing
        file is left out (rendered again).
    """
    kept = {}
    for v, (old, written) in reuse.items():
        if v not in folders:
            continue
        kept[v] = set()
        for stem in stems:
            names = [stem + suffix for suffix in IMAGE_SUFFIXES.values()]
            intact = all(
                n in written
                and os.path.isfile(os.path.join(old, n))
                and sha256(os.path.join(old, n)) == written[n]
                for n in names
            )
            if not intact:
                continue
            for n in names:
                try:
                    os.link(os.path.join(old, n), os.path.join(folders[v], n))
                except OSError:
                    shutil.copy2(os.path.join(old, n), os.path.join(folders[v], n))
            kept[v].add(stem)
    return kept


def replace_dir(tmp: str, final: str) -> None:
    """Move folder ``tmp`` to ``final``; an existing ``final`` is moved aside, then removed."""
    old = None
    if os.path.exists(final):
        old = f"{final}.old-{os.getpid()}"
        os.replace(final, old)
    os.replace(tmp, final)
    if old:
        shutil.rmtree(old, ignore_errors=True)
