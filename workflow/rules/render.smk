rule render_shard:
    input:
        model="results/model/face_model.npz",
        textures=render_textures,
        code=stage_modules("render", "tension", "facemodel", "mesh", "imageio"),
    output:
        [directory(f"results/renders/{variant}/{{scatteritem}}") for variant in VARIANTS],
    log:
        "logs/render_shard/{scatteritem}.log",
    benchmark:
        "benchmarks/render_shard/{scatteritem}.tsv"
    params:
        identities=IDENTITIES,
        clean_root=CLEAN_ROOT,
        tiles=TILES,
        variants=VARIANTS,
        images_per_shard=config["render_shards"]["images_per_shard"],
        seed=config["seed"],
        render=config["render"],
        tension=config["tension"],
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=mem_request(2000, 100),
        runtime=runtime_request(RENDER_MINUTES),
    # a render shard is long and writes many files: on a failure (a lost node, a job killed for
    # memory or time, a storage hiccup) it is retried twice, asking for more memory and time
    retries: 2
    script:
        "../scripts/render_shard.py"


rule render_showcase:
    """Base vs full renders of one identity in posed expressions (results/report/showcase.png)."""
    input:
        model="results/model/face_model.npz",
        textures=render_textures,
        code=stage_modules("render", "tension", "facemodel", "mesh", "imageio", "simulate"),
    output:
        report(
            "results/report/showcase.png",
            caption="../report/showcase.rst",
            category="Renders",
        ),
    log:
        "logs/render_showcase/showcase.log",
    benchmark:
        "benchmarks/render_showcase/showcase.tsv"
    params:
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
        mem_mb=mem_request(2000, 100),
        runtime=runtime_request(15),
    script:
        "../scripts/render_showcase.py"
