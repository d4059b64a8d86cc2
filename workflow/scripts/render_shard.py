"""Snakemake adapter: render one shard of every variant (stages.render.render_shard)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.pool import texture_pool  # noqa: E402
from stages.render import render_shard  # noqa: E402  (imports bpy first)

sm = snakemake  # noqa: F821
with stage_run(sm.log[0]) as progress:
    item = sm.wildcards.scatteritem  # "3-of-8"
    index, count = (int(x) for x in item.split("-of-"))
    textures = texture_pool(sm.params.identities, sm.params.clean_root, list(sm.params.tiles))
    config = dict(sm.params.render)
    config.setdefault("tension", dict(sm.params.tension))
    config["threads"] = config.get("threads") or sm.threads
    render_shard(
        sm.input.model,
        textures,
        "results/renders",
        shard=index - 1,
        n_shards=count,
        images_per_shard=sm.params.images_per_shard,
        variants=list(sm.params.variants),
        seed=sm.params.seed,
        config=config,
        shard_name=item,
        progress=progress,
    )
