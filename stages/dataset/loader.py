"""A torch ``Dataset`` over render shards (imports torch: the ``eval`` extra)."""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from stages.dataset.shards import class_table, find_shards, iter_images, read_sample


class RenderShardDataset(Dataset):
    """Every image of some render shards, one dict of tensors per item.

    Parameters
    ----------
    folders : path or sequence of paths
        Shard folders, folders of shards or folders of variants of shards
        (:func:`stages.dataset.shards.find_shards`).
    variant : str, optional
        Only the shards of this render variant (``base``, ``full``, ...).
    transform : callable, optional
        ``transform(item) -> item``, applied to every item.

    Attributes
    ----------
    shards : list of Shard
    classes : dict int -> str
        The segmentation class table of every item: the shards' tables joined by class name
        (:func:`stages.dataset.shards.class_table`); each shard's ids are mapped into it.

    Items
    -----
    ``image`` (3, H, W) float32 sRGB in [0, 1]; ``landmarks`` (68, 2) float32 pixels, origin
    at the top-left corner of the top-left pixel; ``visibility`` (68,) bool; ``eyelids``
    {lid: (P, 2) float32}; ``segmentation`` (H, W) int64 ids of :attr:`classes`; ``depth``
    (H, W) float32 camera z (0 = background); ``normals`` (3, H, W) float32 OpenCV camera
    space (0 = background); ``meta`` the image's metadata.csv row (dict). The default
    collate batches shards whose metadata.csv has the same columns.
    """

    def __init__(self, folders, variant: str | None = None, transform=None):
        self.shards = find_shards(folders, variant)
        self.classes, self._luts = class_table(self.shards)
        self._items = [(s, k) for s, _, k in iter_images(self.shards)]
        self.transform = transform

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i: int) -> dict:
        n = len(self._items)
        if not -n <= int(i) < n:
            raise IndexError(f"item {i} of a dataset of {n} images")
        s, k = self._items[int(i)]
        a = read_sample(self.shards[s], k, self._luts[s])
        item = {
            "image": torch.from_numpy(a["image"]),
            "landmarks": torch.from_numpy(a["landmarks"]).float(),
            "visibility": torch.from_numpy(a["visibility"]),
            "eyelids": {lid: torch.from_numpy(p).float() for lid, p in a["eyelids"].items()},
            "segmentation": torch.from_numpy(a["segmentation"]),
            "depth": torch.from_numpy(a["depth"]),
            "normals": torch.from_numpy(a["normals"]),
            "meta": a["meta"],
        }
        return self.transform(item) if self.transform is not None else item
