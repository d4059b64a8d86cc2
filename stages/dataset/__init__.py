"""Render shards as training data: a torch Dataset and a FaceSynthetics / COCO exporter.

The shard layout is specified in ``docs/dataset.md``. Importing this package is cheap: torch
loads only with :class:`RenderShardDataset` (the ``eval`` extra), numpy, pandas and
OpenImageIO with the readers.

Public API
----------
* :class:`RenderShardDataset` -- ``torch.utils.data.Dataset`` of dicts of tensors.
* :func:`export_facesynthetics` -- ``NNNNNN.png``, ``_ldmks.txt``, ``_seg.png``,
  ``classes.json`` and a COCO keypoints ``annotations.json``.
* :func:`main` -- ``python -m stages.dataset export SHARD... --out DIR`` (console script
  ``tension-wrinkles-export``).
* :func:`find_shards`, :func:`read_shard`, :func:`read_sample`, :func:`class_table`,
  :func:`read_ldmks` -- the numpy readers behind both.
"""

from __future__ import annotations

from stages.lazy import lazy_exports

_EXPORTS = {
    "RenderShardDataset": ".loader",
    "export_facesynthetics": ".export",
    "main": ".export",
    "read_ldmks": ".export",
    "Shard": ".shards",
    "class_table": ".shards",
    "find_shards": ".shards",
    "read_sample": ".shards",
    "read_shard": ".shards",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
