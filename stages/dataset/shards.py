"""Render shards on disk: finding them, their class tables and one image's arrays (numpy only).

A render shard is a folder with ``metadata.csv`` (one row per image), ``manifest.json`` (its
``"classes"`` table among others) and, per image, the files of :data:`IMAGE_FILES` (see
``docs/dataset.md``). Nothing here imports torch.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.errors import InputError
from stages.imageio import read_image

#: Per-image file of a shard -> suffix after the image stem (``000123`` + suffix).
IMAGE_FILES = {
    "image": ".png",
    "landmarks": "_landmarks.json",
    "segmentation": "_seg.png",
    "depth": "_depth.exr",
    "normals": "_normal.exr",
    "weights": "_weights.npz",
}

#: metadata.csv columns always read as text (an identity named ``0`` stays ``"0"``).
TEXT_COLUMNS = ("variant", "image", "identity", "expression_kind", "hdri", "scan", "eye_state")

N_LANDMARKS = 68

_SCATTER = re.compile(r"^(\d+)(?:-of-(\d+))?$")


@dataclass
class Shard:
    """One render shard folder: its manifest, class table and metadata rows."""

    folder: Path
    manifest: dict
    classes: dict[int, str]  #: segmentation id -> class name (manifest ``"classes"``)
    rows: list[dict] = field(repr=False)  #: metadata.csv rows, python scalars

    @property
    def variant(self) -> str | None:
        return self.manifest.get("variant")

    def __len__(self) -> int:
        return len(self.rows)

    def path(self, k: int, kind: str) -> Path:
        """File ``kind`` (a key of :data:`IMAGE_FILES`) of the ``k``-th image."""
        stem = Path(str(self.rows[k]["image"])).stem
        return self.folder / f"{stem}{IMAGE_FILES[kind]}"


def _read_json(path: Path, what: str) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{what} is missing", path) from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {what}: {exc}", path) from None
    if not isinstance(data, dict):
        raise InputError(f"{what} is not a JSON object", path)
    return data


def parse_classes(table, path) -> dict[int, str]:
    """``{"0": "background", ...}`` -> ``{0: "background", ...}`` (ids 0..255, unique names)."""
    if not isinstance(table, dict) or not table:
        raise InputError(
            'manifest.json has no "classes" table (id -> name); is this a render shard?', path
        )
    out = {}
    for key, name in table.items():
        try:
            k = int(key)
        except (TypeError, ValueError):
            raise InputError(f"class id {key!r} is not an integer", path) from None
        if not 0 <= k <= 255 or not isinstance(name, str) or not name:
            raise InputError(f"class {key!r}: {name!r} is not an id 0..255 with a name", path)
        out[k] = name
    names = list(out.values())
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"class names {dupes} appear under several ids", path)
    return dict(sorted(out.items()))


def read_shard(folder) -> Shard:
    """Read one shard's ``manifest.json`` and ``metadata.csv``.

    Raises
    ------
    InputError
        Naming the file: no metadata.csv or manifest.json, a manifest without a class
        table, a metadata.csv without an ``image`` column.
    """
    import pandas as pd  # heavy: only when a shard is read (not at the DAG load)

    folder = Path(folder)
    meta_path = folder / "metadata.csv"
    if not meta_path.is_file():
        raise InputError("render shard has no metadata.csv", meta_path)
    manifest = _read_json(folder / "manifest.json", "shard manifest")
    classes = parse_classes(manifest.get("classes"), folder / "manifest.json")
    try:
        table = pd.read_csv(meta_path, dtype={c: str for c in TEXT_COLUMNS})
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read metadata.csv: {exc}", meta_path) from None
    if "image" not in table.columns:
        raise InputError("metadata.csv lacks the column 'image'", meta_path)
    return Shard(folder, manifest, classes, table.to_dict("records"))


def _scatter_key(path: Path):
    m = _SCATTER.match(path.name)
    return (0, int(m.group(1)), path.name) if m else (1, 0, path.name)


def _child_shards(folder: Path) -> list[Path]:
    """Sub-folders holding a metadata.csv (not hidden, not a replaced ``.old-<pid>`` one)."""
    out = [
        p
        for p in folder.iterdir()
        if p.is_dir()
        and not p.name.startswith(".")
        and ".old-" not in p.name
        and (p / "metadata.csv").is_file()
    ]
    return sorted(out, key=_scatter_key)


def find_shards(folders, variant: str | None = None) -> list[Shard]:
    """The render shards under ``folders``, in the order given (scatter order within a folder).

    Parameters
    ----------
    folders : path or sequence of paths
        Each is a shard folder (holds ``metadata.csv``), a folder of shards
        (``results/renders/full``) or a folder of variants of shards (``results/renders``).
    variant : str, optional
        Keep only the shards whose manifest ``"variant"`` is this one. A shard folder named
        directly must then be of that variant.

    Raises
    ------
    InputError
        A folder that holds no shard, a named shard of another variant, nothing left.
    """
    if isinstance(folders, (str, os.PathLike)):
        folders = [folders]
    shards, seen = [], set()
    for given in folders:
        root = Path(given)
        if not root.is_dir():
            raise InputError("render shard folder does not exist", root)
        if (root / "metadata.csv").is_file():
            candidates, named = [root], True
        else:
            candidates, named = _child_shards(root), False
            if not candidates:
                for sub in sorted(p for p in root.iterdir() if p.is_dir()):
                    if not sub.name.startswith("."):
                        candidates += _child_shards(sub)
        if not candidates:
            raise InputError("no render shard (a folder with metadata.csv) found here", root)
        for path in candidates:
            key = path.resolve()
            if key in seen:
                continue
            shard = read_shard(path)
            if variant is not None and shard.variant != variant:
                if named:
                    raise InputError(
                        f"shard is of variant {shard.variant!r}, not {variant!r}", path
                    )
                continue
            seen.add(key)
            shards.append(shard)
    if not shards:
        raise InputError(f"no render shard of variant {variant!r} in {[str(f) for f in folders]}")
    return shards


def class_table(shards: Sequence[Shard]) -> tuple[dict[int, str], list[np.ndarray]]:
    """One class table for several shards, and per shard the lookup of its ids into it.

    Classes are matched by name. The first shard's ids are kept; a name another shard adds
    keeps its own id when that id is free, else takes the next free one.

    Returns
    -------
    classes : dict int -> str
    luts : list of (256,) int64
        Per shard: its id -> the common id (-1 for ids its table does not have).
    """
    table: dict[int, str] = {}
    by_name: dict[str, int] = {}
    for shard in shards:
        for k, name in shard.classes.items():
            if name in by_name:
                continue
            new = k if k not in table else max(table) + 1
            if new > 255:
                raise InputError(
                    f"the shards' class tables together need more than 256 ids ({name!r})",
                    shard.folder / "manifest.json",
                )
            table[new], by_name[name] = name, new
    luts = []
    for shard in shards:
        lut = np.full(256, -1, np.int64)
        for k, name in shard.classes.items():
            lut[k] = by_name[name]
        luts.append(lut)
    return dict(sorted(table.items())), luts


def _points(value, n, what: str, path: Path) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not a list of numbers", path) from None
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        raise InputError(f"{what} has shape {a.shape}, expected ({n or 'P'}, 2)", path)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} has non-finite coordinates", path)
    return a


def read_truth(path) -> dict:
    """An image's ``_landmarks.json`` as arrays.

    Returns
    -------
    dict
        ``landmarks`` (68, 2) float64 pixels, ``visibility`` (68,) bool, ``eyelids``
        {lid: (P, 2) float64} in the file's lid order.
    """
    path = Path(path)
    truth = _read_json(path, "landmark file")
    lm = _points(truth.get("landmarks"), N_LANDMARKS, "landmarks", path)
    vis = np.asarray(truth.get("landmarks_visible", []), dtype=bool)
    if vis.shape != (N_LANDMARKS,):
        raise InputError(f"landmarks_visible has shape {vis.shape}, expected (68,)", path)
    eyelids = truth.get("eyelids") or {}
    if not isinstance(eyelids, dict):
        raise InputError("eyelids is not an object of lids", path)
    lids = {}
    for name, lid in eyelids.items():
        pts = lid.get("points") if isinstance(lid, dict) else None
        lids[str(name)] = _points(pts, None, f"eyelid {name}", path)
    return {"landmarks": lm, "visibility": vis, "eyelids": lids}


def read_segmentation(path, classes: dict[int, str], lut: np.ndarray | None = None):
    """(H, W) int64 class ids of a ``_seg.png`` (checked against ``classes``, then ``lut``)."""
    seg = np.rint(read_image(path)[..., 0] * 255.0).astype(np.int64)
    unknown = sorted(set(np.unique(seg).tolist()) - set(classes))
    if unknown:
        raise InputError(f"segmentation ids {unknown} are not in the manifest's classes", path)
    return seg if lut is None else lut[seg]


def read_sample(shard: Shard, k: int, lut: np.ndarray | None = None) -> dict:
    """The arrays of the ``k``-th image of a shard (the layout of a dataset item).

    Parameters
    ----------
    shard : Shard
    k : int
        Row of ``metadata.csv``.
    lut : (256,) int64, optional
        Segmentation id lookup (:func:`class_table`); the shard's own ids without it.

    Returns
    -------
    dict
        ``image`` (3, H, W) float32 sRGB in [0, 1]; ``landmarks`` (68, 2) float64;
        ``visibility`` (68,) bool; ``eyelids`` {lid: (P, 2) float64}; ``segmentation`` (H, W)
        int64; ``depth`` (H, W) float32 (EXR channel 0); ``normals`` (3, H, W) float32 (EXR
        channels 0-2); ``meta`` (the metadata.csv row).

    Raises
    ------
    InputError
        Naming the file: a missing or unreadable file, wrong shapes, a size that differs
        from the image's, segmentation ids outside the class table.
    """
    paths = {kind: shard.path(k, kind) for kind in IMAGE_FILES if kind != "weights"}
    for p in paths.values():
        if not p.is_file():
            raise InputError("render shard file is missing", p)
    rgb = read_image(paths["image"])
    if rgb.shape[2] < 3:
        raise InputError(f"image has {rgb.shape[2]} channel(s), expected RGB", paths["image"])
    hw = rgb.shape[:2]
    truth = read_truth(paths["landmarks"])
    seg = read_segmentation(paths["segmentation"], shard.classes, lut)
    depth = read_image(paths["depth"])[..., 0]
    normals = read_image(paths["normals"])
    if normals.shape[2] < 3:
        raise InputError(
            f"normal map has {normals.shape[2]} channel(s), expected 3", paths["normals"]
        )
    for kind, a in (("segmentation", seg), ("depth", depth), ("normals", normals)):
        if a.shape[:2] != hw:
            raise InputError(f"size {a.shape[:2]} differs from the image's {hw}", paths[kind])
    return {
        "image": np.ascontiguousarray(rgb[..., :3].transpose(2, 0, 1), np.float32),
        "landmarks": truth["landmarks"],
        "visibility": truth["visibility"],
        "eyelids": truth["eyelids"],
        "segmentation": seg,
        "depth": np.ascontiguousarray(depth, np.float32),
        "normals": np.ascontiguousarray(normals[..., :3].transpose(2, 0, 1), np.float32),
        "meta": dict(shard.rows[k]),
    }


def iter_images(shards: Iterable[Shard]):
    """``(shard_number, shard, k)`` of every image, in shard then metadata order."""
    for s, shard in enumerate(shards):
        for k in range(len(shard)):
            yield s, shard, k
