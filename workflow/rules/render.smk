include: "inputs/render.smk"


rule render_shard:
    """Renders one shard of sampled faces in every variant, with landmarks, segmentation, depth and normals (renders/{variant}/{shard}/)."""
    input:
        model=layout.MODEL,
        textures=render_textures,
    output:
        # one folder per variant: a shard is a dataset unit (images, truth, metadata, manifest)
        [directory(layout.render_shard(variant, layout.SHARD)) for variant in VARIANTS],
    log:
        "logs/render_shard/{scatteritem}.log",
    benchmark:
        "benchmarks/render_shard/{scatteritem}.tsv"
    params:
        code=code_hash("render_shard"),
        variants=VARIANTS,
        images_per_shard=config["render_shards"]["images_per_shard"],
        seed=config["seed"],
        render=config["render"],
        tension=config["tension"],
    # a render shard is long and writes many files: on a failure (a lost node, a job killed for
    # memory or time, a storage hiccup) it is retried twice, asking for more memory and time
    retries: 2
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=render_mem(config["render"]["resolution"]),
        runtime=runtime_request(RENDER_MINUTES),
        tmpdir=job_tmpdir("render_shard"),
    script:
        "../scripts/render_shard.py"


rule render_showcase:
    """Base vs full renders of one identity in posed expressions (report/showcase.png)."""
    input:
        model=layout.MODEL,
        textures=render_textures,
    output:
        report(
            layout.report("showcase.png"),
            caption="../report/showcase.rst",
            category=GLANCE,
        ),
    log:
        "logs/render_showcase/showcase.log",
    benchmark:
        "benchmarks/render_showcase/showcase.tsv"
    params:
        code=code_hash("render_showcase"),
        identity=SHOWCASE_IDENTITY,
        expressions=SHOWCASE_POSED,
        size=config["showcase"]["size"],
        samples=config["showcase"]["samples"],
        render=config["render"],
        tension=config["tension"],
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=render_mem(config["showcase"]["size"]),
        runtime=runtime_request(15),
        tmpdir=job_tmpdir("render_showcase"),
    script:
        "../scripts/render_showcase.py"
