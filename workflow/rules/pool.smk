include: "inputs/pool.smk"


rule list_render_pool:
    """Lists the render texture pool, every textured identity's clean neutral and wrinkle maps (renders/texture_pool.json)."""
    input:
        textures=lambda wildcards: render_pool_files(),
        reports=lambda wildcards: report_files(IDENTITIES),
    output:
        layout.TEXTURE_POOL,
    log:
        "logs/list_render_pool/pool.log",
    benchmark:
        "benchmarks/list_render_pool/pool.tsv"
    params:
        code=code_hash("list_render_pool"),
        identities=IDENTITIES,
        clean_root=layout.CLEAN,
        tiles=TILES,
        reports=registration_reports(IDENTITIES),
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    script:
        "../scripts/list_render_pool.py"


rule list_graft_candidates:
    """Lists the graft candidates, the clean neutral albedos of the identities with wrinkle maps whose registration passed the quality gate (graft/_candidates.json)."""
    input:
        albedo=candidate_neutrals,
        reports=lambda wildcards: report_files(EXPRESSION_IDENTITIES),
    output:
        layout.GRAFT_CANDIDATES,
    log:
        "logs/list_graft_candidates/candidates.log",
    benchmark:
        "benchmarks/list_graft_candidates/candidates.tsv"
    params:
        code=code_hash("list_graft_candidates"),
        candidates=EXPRESSION_IDENTITIES,
        clean_root=layout.CLEAN,
        tiles=TILES,
        reports=registration_reports(EXPRESSION_IDENTITIES),
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    script:
        "../scripts/list_graft_candidates.py"
