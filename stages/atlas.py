"""The tension atlas: how every expression of the model compresses and stretches the skin.

For each expression shape (weight 1, on the template identity) the raw tension against the
template, the compression/expansion weights of :func:`stages.tension.weights`, a UV-space
preview (compression red, expansion green, black at zero, as the paper's figures) and a row of
statistics. It is the first check a user makes of a face model and of tension parameters.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from stages.facemodel import FaceModel, load
from stages.facemodel.surface import rasterize_vertex_values
from stages.imageio import write_image
from stages.io import atomic_path, write_text
from stages.panels import colour_bar
from stages.tension import TensionParams, tension, weights
from stages.uvraster import tension_preview


def expression_tension(model: FaceModel, expression: str, params: TensionParams):
    """Raw tension and weights of one expression (weight 1) against the template.

    Returns
    -------
    t, compression, expansion : (V,) float64
    """
    deformed = model.vertices(expression={expression: 1.0})
    t = tension(model.template, deformed, model.edges)
    compression, expansion = weights(t, model.edges, params)
    return t, compression, expansion, deformed


def expression_stats(model: FaceModel, expression, t, compression, expansion, deformed) -> dict:
    """Summary numbers of one expression over the skin and the hockey-mask regions."""
    row = {"expression": expression}
    displacement = np.linalg.norm(deformed - model.template, axis=1)
    for region in ("skin", "hockey"):
        m = model.regions[region]
        row.update(
            {
                f"{region}_mean_tension": float(t[m].mean()),
                f"{region}_mean_compression": float(compression[m].mean()),
                f"{region}_mean_expansion": float(expansion[m].mean()),
                f"{region}_max_compression": float(compression[m].max()),
                f"{region}_max_expansion": float(expansion[m].max()),
                f"{region}_compressed_fraction": float((compression[m] > 0.05).mean()),
                f"{region}_expanded_fraction": float((expansion[m] > 0.05).mean()),
            }
        )
    row["max_displacement"] = float(displacement.max())
    row["moved_vertices"] = int((displacement > 1e-6).sum())
    return row


def preview_image(model: FaceModel, compression, expansion, size: int, gain: float = 1.0):
    """UV-space preview: skin tiles side by side, compression red, expansion green.

    ``gain`` multiplies the weights for display (clipped to 1): expression tension is often
    a few percent, which would otherwise be nearly black.
    """
    values = np.clip(gain * np.stack([compression, expansion], 1), 0.0, 1.0)
    tiles = rasterize_vertex_values(model, values, size)
    panels = np.concatenate(
        [tension_preview(img[..., 0], img[..., 1]) for img, _ in tiles.values()], axis=1
    )
    bar = colour_bar("tension", 1.0 / gain if gain > 0 else 1.0, width=panels.shape[1])
    return np.concatenate([panels, bar], axis=0)


def run_expression(
    model_path,
    expression: str,
    tension_out,
    preview_out,
    stats_out,
    tension_params: dict | None = None,
    preview_size: int = 512,
    preview_gain: float = 1.0,
    progress=print,
):
    """Compute and write the atlas entry of one expression."""
    model = load(model_path)
    params = TensionParams.from_dict(tension_params)
    model.expression_index(expression)  # unknown name -> one clear error
    t, compression, expansion, deformed = expression_tension(model, expression, params)
    progress(
        f"{expression}: mean skin tension {t[model.regions['skin']].mean():+.4f}, "
        f"max compression {compression.max():.3f}, max expansion {expansion.max():.3f}"
    )
    with atomic_path(tension_out) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                tension=t.astype(np.float32),
                compression=compression.astype(np.float32),
                expansion=expansion.astype(np.float32),
                params=json.dumps(params.as_dict()),
            )
    write_image(
        preview_out, preview_image(model, compression, expansion, preview_size, preview_gain)
    )
    stats = expression_stats(model, expression, t, compression, expansion, deformed)
    stats["params"] = params.as_dict()
    write_text(stats_out, json.dumps(stats, indent=2) + "\n")
    progress(f"wrote {tension_out}, {preview_out}, {stats_out}")
    return stats


def summarize(stats_paths, output, progress=print):
    """Gather per-expression statistics JSON files into one CSV (one row per expression)."""
    rows = []
    for path in stats_paths:  # one small JSON per expression
        with open(path) as fh:
            row = json.load(fh)
        row.pop("params", None)
        rows.append(row)
    table = pd.DataFrame(rows).sort_values("expression", kind="stable")
    with atomic_path(output) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    progress(f"wrote {output} ({len(table)} expressions)")
    return table
