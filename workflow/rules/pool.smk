rule list_render_pool:
    """Lists the render texture pool, every textured identity's clean neutral and wrinkle maps (results/renders/texture_pool.json)."""
    input:
        textures=lambda wildcards: render_pool_files(),
    output:
        "results/renders/texture_pool.json",
    log:
        "logs/list_render_pool/pool.log",
    benchmark:
        "benchmarks/list_render_pool/pool.tsv"
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    params:
        code=code_hash("list_render_pool"),
        identities=IDENTITIES,
        clean_root=CLEAN_ROOT,
        tiles=TILES,
    script:
        "../scripts/list_render_pool.py"
