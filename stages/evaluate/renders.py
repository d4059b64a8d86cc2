"""Render shards as landmark sets: ``results/renders/{variant}/{i}-of-{n}/`` -> LandmarkSet.

A shard folder (written by :func:`stages.render.render_shard`) holds ``NNNNNN.png``,
``NNNNNN_landmarks.json`` (``landmarks`` (68, 2), ``eyelids`` {lid: {points, ...}}) and a
``metadata.csv`` whose ``expression_kind`` gives the eye state of every image
(:data:`EYE_STATE_OF_KIND`). The face box of a render is the box of its 68 ground-truth
landmarks (the synthetic protocol gives a box; the model crops around it with a margin).

The split of render shards into training and held-out test shards is :func:`split_shards`:
the last ``test_shards`` scatter items are held out (the same items for every variant, so
every model is tested on the same sampled faces).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stages.errors import InputError
from stages.evaluate.samples import LIDS, LandmarkSet

#: ``metadata.csv`` expression_kind -> LandmarkSet eye state. A ``random`` expression may mix
#: eye shapes at any weight, so its eye state is not known.
EYE_STATE_OF_KIND = {
    "blink": "blink",
    "wink": "wink",
    "squint": "squint",
    "neutral": "open",
    "random": "unknown",
}


def split_shards(items: Sequence[str], test_shards: int) -> tuple[list[str], list[str]]:
    """Split scatter items (``"1-of-4"``, ...) into (train, test): the last ``test_shards``.

    Raises
    ------
    InputError
        When fewer than ``test_shards + 1`` items exist (nothing would be left to train on).
    """
    items = sorted(items, key=lambda s: int(str(s).split("-of-")[0]))
    k = int(test_shards)
    if k < 1 or len(items) <= k:
        raise InputError(
            f"evaluate.test_shards = {k} needs at least {k + 1} render shards, there are "
            f"{len(items)} (raise render_shards.count or --set-scatter render=N)"
        )
    return items[:-k], items[-k:]


def _read_json(path: Path) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise InputError("landmark file is missing", path) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read landmark file: {exc}", path) from None


def _points(value, shape_tail, what: str, path: Path) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not a list of numbers", path) from None
    if a.ndim != 2 or a.shape[1] != 2 or (shape_tail and a.shape[0] != shape_tail):
        want = f"({shape_tail}, 2)" if shape_tail else "(P, 2)"
        raise InputError(f"{what} has shape {a.shape}, expected {want}", path)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} has non-finite coordinates", path)
    return a


def load_shard(folder, name: str | None = None) -> LandmarkSet:
    """One render shard folder as a :class:`LandmarkSet` (images in metadata order).

    Raises
    ------
    InputError
        Naming the file: no ``metadata.csv``, a missing image or landmark file, landmarks of
        the wrong shape, eyelids missing a lid or with a point count that differs between
        images.
    """
    import pandas as pd  # heavy: only when a shard is read (not at the DAG load)

    folder = Path(folder)
    meta_path = folder / "metadata.csv"
    if not meta_path.is_file():
        raise InputError("render shard has no metadata.csv", meta_path)
    meta = pd.read_csv(meta_path)
    for column in ("image", "expression_kind"):
        if column not in meta.columns:
            raise InputError(f"metadata.csv lacks the column {column!r}", meta_path)
    images, landmarks, lids = [], [], {k: [] for k in LIDS}
    for image in meta["image"].astype(str):  # one file pair per image
        png = folder / image
        if not png.is_file():
            raise InputError("image listed in metadata.csv is missing", png)
        lm_path = folder / f"{Path(image).stem}_landmarks.json"
        truth = _read_json(lm_path)
        landmarks.append(_points(truth.get("landmarks"), 68, "landmarks", lm_path))
        eyelids = truth.get("eyelids") or {}
        for k in LIDS:
            if k not in eyelids:
                raise InputError(f"eyelids lack {k!r}", lm_path)
            pts = _points(eyelids[k].get("points"), None, f"eyelid {k}", lm_path)
            if lids[k] and len(pts) != len(lids[k][0]):
                raise InputError(
                    f"eyelid {k} has {len(pts)} points, other images of the shard "
                    f"{len(lids[k][0])}",
                    lm_path,
                )
            lids[k].append(pts)
        images.append(png)
    kinds = meta["expression_kind"].astype(str).tolist()
    unknown = sorted(set(kinds) - set(EYE_STATE_OF_KIND))
    if unknown:
        raise InputError(f"unknown expression_kind {unknown}", meta_path)
    n = len(images)
    lm = np.stack(landmarks) if n else np.zeros((0, 68, 2))
    return LandmarkSet(
        name=name or folder.name,
        images=images,
        landmarks=lm,
        eye_state=[EYE_STATE_OF_KIND[k] for k in kinds],
        eyelids={k: (np.stack(v) if n else np.zeros((0, 1, 2))) for k, v in lids.items()},
        boxes=landmark_boxes(lm),
    )


def landmark_boxes(landmarks: np.ndarray) -> np.ndarray:
    """(N, 4) boxes ``x0, y0, x1, y1`` spanning (N, K, 2) landmarks."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape[0] == 0:
        return np.zeros((0, 4))
    return np.concatenate([lm.min(axis=1), lm.max(axis=1)], axis=1)


def concat(sets: Sequence[LandmarkSet], name: str) -> LandmarkSet:
    """Several sets as one (eyelids kept when every set has them with equal point counts)."""
    if not sets:
        raise InputError(f"{name}: no landmark sets to join")
    lids = None
    if all(s.eyelids is not None for s in sets):
        counts = {k: {s.eyelids[k].shape[1] for s in sets if len(s)} for k in LIDS}
        if all(len(c) <= 1 for c in counts.values()):
            lids = {k: np.concatenate([s.eyelids[k] for s in sets]) for k in LIDS}
    boxes = None
    if all(s.boxes is not None for s in sets):
        boxes = np.concatenate([s.boxes for s in sets])
    return LandmarkSet(
        name=name,
        images=[p for s in sets for p in s.images],
        landmarks=np.concatenate([s.landmarks for s in sets]),
        eye_state=[e for s in sets for e in s.eye_state],
        eyelids=lids,
        boxes=boxes,
    )


def load_shards(folders: Sequence[str | os.PathLike], name: str) -> LandmarkSet:
    """Several shard folders (e.g. the training shards of one variant) as one set."""
    return concat([load_shard(f, name) for f in folders], name)
