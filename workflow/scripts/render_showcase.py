"""Snakemake adapter: the base vs full showcase figure (stages.render.showcase)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

import stages.render.blender  # noqa: E402, F401, I001 - bpy first, before pymeshlab can load
from stages.logs import stage_run  # noqa: E402
from stages.render.showcase import render_showcase  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    result = render_showcase(
        sm.input.model,
        sm.input.textures,
        sm.output[0],
        identity=sm.params.identity,
        expressions=dict(sm.params.expressions),
        size=sm.params.size,
        samples=sm.params.samples,
        config=dict(sm.params.render, tension=dict(sm.params.tension), threads=sm.threads),
        progress=progress,
    )
    for name, st in result["stats"].items():
        progress(
            f"{name}: |full - base| over the face, mean {st['mean']:.2f}, p99 {st['p99']:.0f} "
            f"(8-bit); {st['compressed_pixels']} px with compression > 0.3"
        )
