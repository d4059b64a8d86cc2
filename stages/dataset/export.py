"""Render shards as a FaceSynthetics-style folder with a COCO keypoints file.

Output (``docs/dataset.md``)::

    <out_dir>/000000.png          the render (the shard's PNG, copied byte for byte)
    <out_dir>/000000_ldmks.txt    68 lines "x y": iBUG-68 pixels, as in the shard
    <out_dir>/000000_seg.png      uint8 class ids of classes.json
    <out_dir>/classes.json        {"0": "background", ...}: the shards' tables joined by name
    <out_dir>/annotations.json    COCO keypoints: images, annotations, categories

Images are numbered 0.. in shard order, then metadata.csv order; ``annotations.json`` names
each image's shard and file. The shards hold no pupil truth, so a ``_ldmks.txt`` has the 68
iBUG points and not FaceSynthetics' 69th and 70th (the pupils).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from stages.dataset.shards import (
    class_table,
    find_shards,
    iter_images,
    read_segmentation,
    read_truth,
)
from stages.errors import InputError
from stages.imageio import read_image, write_image
from stages.io import write_text
from stages.landmarks import IBUG_GROUPS

#: Groups drawn as closed loops in the skeleton.
_CLOSED = {"right_eye", "left_eye", "outer_lip", "inner_lip"}

KEYPOINT_NAMES = [f"{g}_{i - a + 1}" for g, a, b in IBUG_GROUPS for i in range(a, b)]


def ibug_skeleton() -> list[list[int]]:
    """COCO skeleton (1-based keypoint pairs) along the iBUG-68 contours."""
    out = []
    for g, a, b in IBUG_GROUPS:
        out += [[i + 1, i + 2] for i in range(a, b - 1)]
        if g in _CLOSED:
            out.append([b, a + 1])
    return out


def coco_category() -> dict:
    return {
        "id": 1,
        "name": "face",
        "supercategory": "face",
        "keypoints": list(KEYPOINT_NAMES),
        "skeleton": ibug_skeleton(),
    }


def ldmks_text(points: np.ndarray) -> str:
    """``_ldmks.txt`` text: one ``x y`` line per point (shortest exact float text)."""
    return "".join(f"{float(x)!r} {float(y)!r}\n" for x, y in np.asarray(points, np.float64))


def read_ldmks(path) -> np.ndarray:
    """(N, 2) float64 points of a ``_ldmks.txt``."""
    rows = [line.split() for line in Path(path).read_text(encoding="utf-8").splitlines()]
    try:
        a = np.array([[float(v) for v in r] for r in rows if r], np.float64)
    except ValueError:
        raise InputError("landmark file has a line that is not two numbers", path) from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"landmark file has shape {a.shape}, expected (N, 2)", path)
    return a


def _annotation(i: int, lm: np.ndarray, vis: np.ndarray, width: int, height: int) -> dict:
    flags = np.where(vis, 2, 1)  # every point is labelled; 1 = occluded, 2 = visible
    kp = np.concatenate([lm, flags[:, None]], axis=1)
    x0, y0 = np.clip(lm.min(axis=0), 0, [width, height])
    x1, y1 = np.clip(lm.max(axis=0), 0, [width, height])
    w, h = float(x1 - x0), float(y1 - y0)
    return {
        "id": i,
        "image_id": i,
        "category_id": 1,
        "keypoints": [float(v) if j % 3 < 2 else int(v) for j, v in enumerate(kp.ravel())],
        "num_keypoints": int(np.count_nonzero(flags)),
        "bbox": [float(x0), float(y0), w, h],
        "area": w * h,
        "iscrowd": 0,
    }


def _prepare_out(out_dir: Path) -> Path:
    """A fresh ``<out_dir>.partial-<pid>`` beside ``out_dir`` (which must be new, empty or an
    earlier export)."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError("export destination is a file", out_dir)
        if any(out_dir.iterdir()) and not (out_dir / "annotations.json").is_file():
            raise InputError(
                "export destination is not empty and holds no earlier export "
                "(annotations.json); choose a new folder",
                out_dir,
            )
    tmp = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def export_facesynthetics(folders, out_dir, *, variant: str | None = None, progress=None) -> dict:
    """Write render shards as a FaceSynthetics-style folder with ``annotations.json`` (COCO).

    Parameters
    ----------
    folders : path or sequence of paths
        Shard folders, folders of shards or of variants
        (:func:`stages.dataset.shards.find_shards`).
    out_dir : path
        Written atomically: built beside it, then put in its place. An existing ``out_dir``
        must be empty or an earlier export (it is replaced).
    variant : str, optional
        Only the shards of this render variant.
    progress : callable, optional
        Called with one line per shard.

    Returns
    -------
    dict
        ``dir``, ``images`` (count), ``classes`` (id -> name).

    Raises
    ------
    InputError
        As :func:`~stages.dataset.shards.find_shards` and
        :func:`~stages.dataset.shards.read_sample`; a destination that is neither new, empty
        nor an earlier export.
    """
    out_dir = Path(out_dir)
    shards = find_shards(folders, variant)
    classes, luts = class_table(shards)
    tmp = _prepare_out(out_dir)
    images, annotations = [], []
    try:
        for i, (s, shard, k) in enumerate(iter_images(shards)):
            image, annotation = _export_image(tmp, i, shard, k, luts[s])
            images.append(image)
            annotations.append(annotation)
            if progress is not None and k == len(shard) - 1:
                progress(f"export: {shard.folder}: {len(shard)} images")
        write_text(
            os.fspath(tmp / "classes.json"),
            json.dumps({str(k): n for k, n in classes.items()}, indent=1),
        )
        coco = {
            "info": {
                "description": "render shards in the FaceSynthetics layout, iBUG-68 keypoints",
                "keypoint_convention": "pixels (x, y), origin at the top-left corner of the "
                "top-left pixel; v = 2 visible, 1 occluded",
            },
            "images": images,
            "annotations": annotations,
            "categories": [coco_category()],
        }
        write_text(os.fspath(tmp / "annotations.json"), json.dumps(coco))
        _replace_folder(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"dir": os.fspath(out_dir), "images": len(images), "classes": classes}


def _export_image(tmp: Path, i: int, shard, k: int, lut) -> tuple[dict, dict]:
    """Write image ``k`` of ``shard`` as export number ``i`` into ``tmp``: its COCO image and
    annotation records."""
    stem = f"{i:06d}"
    png = shard.path(k, "image")
    for kind in ("image", "landmarks", "segmentation"):
        if not shard.path(k, kind).is_file():
            raise InputError("render shard file is missing", shard.path(k, kind))
    height, width = read_image(png).shape[:2]
    truth = read_truth(shard.path(k, "landmarks"))
    seg = read_segmentation(shard.path(k, "segmentation"), shard.classes, lut)
    if seg.shape != (height, width):
        raise InputError(
            f"size {seg.shape} differs from the image's {(height, width)}",
            shard.path(k, "segmentation"),
        )
    shutil.copyfile(png, tmp / f"{stem}.png")
    write_text(os.fspath(tmp / f"{stem}_ldmks.txt"), ldmks_text(truth["landmarks"]))
    write_image(tmp / f"{stem}_seg.png", seg.astype(np.float64) / 255.0)
    image = {
        "id": i,
        "file_name": f"{stem}.png",
        "width": int(width),
        "height": int(height),
        "shard": os.fspath(shard.folder),
        "source_image": str(shard.rows[k]["image"]),
        "variant": shard.variant,
    }
    annotation = _annotation(i, truth["landmarks"], truth["visibility"], width, height)
    return image, annotation


def _replace_folder(tmp: Path, out_dir: Path) -> None:
    """Put the finished folder ``tmp`` in ``out_dir``'s place (an earlier export is removed)."""
    old = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------- command line
COMMANDS = ("export",)


def parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The command line (``prog`` defaults to the program's file name)."""
    ap = argparse.ArgumentParser(
        prog=prog,
        description="Render shards as training data. 'export' writes them in the "
        "FaceSynthetics layout (NNNNNN.png, NNNNNN_ldmks.txt, NNNNNN_seg.png, classes.json) "
        "with a COCO keypoints file (annotations.json). The word 'export' may be left out.",
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="{export}")
    ex = sub.add_parser(
        "export",
        help="write shards as a FaceSynthetics-style folder with COCO keypoints",
        description="Write render shards as a FaceSynthetics-style folder with COCO "
        "keypoints (annotations.json).",
    )
    ex.add_argument(
        "shards",
        nargs="+",
        help="shard folders (results/renders/full/1-of-4), folders of shards "
        "(results/renders/full) or of variants (results/renders)",
    )
    ex.add_argument("--out", required=True, help="output folder (new, empty or an earlier export)")
    ex.add_argument("--variant", default=None, help="only the shards of this render variant")
    return ap


def main(argv=None, prog: str | None = None) -> int:
    """``python -m stages.dataset export SHARD... --out DIR`` (``tension-wrinkles-export``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in COMMANDS and not argv[0].startswith("-"):
        argv.insert(0, "export")
    ap = parser(prog)
    args = ap.parse_args(argv)
    try:
        res = export_facesynthetics(args.shards, args.out, variant=args.variant, progress=print)
    except InputError as exc:
        ap.exit(2, f"error: {exc}\n")
    print(f"exported {res['images']} images ({len(res['classes'])} classes) to {res['dir']}")
    return 0
