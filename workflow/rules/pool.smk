rule list_render_pool:
    input:
        textures=lambda wildcards: render_pool_files(),
        code=stage_modules("pool"),
    output:
        "results/renders/texture_pool.json",
    log:
        "logs/list_render_pool/pool.log",
    benchmark:
        "benchmarks/list_render_pool/pool.tsv"
    params:
        identities=IDENTITIES,
        clean_root=CLEAN_ROOT,
        tiles=TILES,
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    localrule: True
    script:
        "../scripts/list_render_pool.py"
