# The render rules' input functions and output lists (included by ../render.smk).


def render_textures(wildcards):
    """A render shard's texture input: the pool listing, which depends on every pool texture.

    One file per shard instead of the whole pool keeps the DAG small (paper scale: 1,000
    shards x 1,040 textures were a million file nodes); reruns are the same, since a changed
    texture or identity list rewrites the listing.
    """
    return layout.TEXTURE_POOL


def render_outputs():
    """Every variant's render shards and the showcase, when renders are made."""
    if not (config["render_shards"]["enabled"] and EXPRESSION_IDENTITIES):
        return []
    showcase = [layout.report("showcase.png")] if SHOWCASE_IDENTITY else []
    items = gather.render("{scatteritem}")
    return [layout.render_shard(v, item) for v in VARIANTS for item in items] + showcase
