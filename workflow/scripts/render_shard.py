"""Snakemake adapter: render one shard of every variant (stages.render.render_shard)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

import stages.render.blender  # noqa: E402, F401, I001 - bpy first, before pymeshlab can load
from stages.logs import stage_run  # noqa: E402
from stages.pool import pool_paths, read_pool  # noqa: E402
from stages.records import fingerprint, salvaged  # noqa: E402
from stages.render.shard import render_shard  # noqa: E402

sm = snakemake  # noqa: F821
wildcards = dict(sm.wildcards.items())
# the shard's inputs (with the pooled textures) and parameters: an earlier render of the shard
# with the same fingerprint, moved aside because a file of it was damaged, is reused
inputs = fingerprint(
    [*sm.input, *pool_paths(sm.input.textures)], {"params": dict(sm.params.items()), **wildcards}
)
with stage_run(sm.log[0], job=sm, salvage=True, fingerprint=inputs) as progress:
    item = sm.wildcards.scatteritem  # "3-of-8"
    index, count = (int(x) for x in item.split("-of-"))
    textures = read_pool(sm.input.textures)
    config = dict(sm.params.render)
    if not config.get("tension"):  # render.tension left empty: the tension section
        config["tension"] = dict(sm.params.tension)
    config["threads"] = config.get("threads") or sm.threads
    earlier = salvaged(sm.rule, wildcards, sm.output, inputs)
    render_shard(
        sm.input.model,
        textures,
        os.path.dirname(os.path.dirname(sm.output[0])),  # results/renders/<variant>/<item>
        shard=index - 1,
        n_shards=count,
        images_per_shard=sm.params.images_per_shard,
        variants=list(sm.params.variants),
        seed=sm.params.seed,
        config=config,
        shard_name=item,
        reuse={os.path.basename(os.path.dirname(o)): r for o, r in earlier.items()},
        progress=progress,
    )
