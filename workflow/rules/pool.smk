rule list_render_pool:
    """Lists the render texture pool, every textured identity's clean neutral and wrinkle maps (results/renders/texture_pool.json)."""
    input:
        textures=lambda wildcards: render_pool_files(),
        reports=lambda wildcards: report_files(IDENTITIES),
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
        reports=registration_reports(IDENTITIES),
    script:
        "../scripts/list_render_pool.py"


rule list_graft_candidates:
    """Lists the graft candidates, the clean neutral albedos of the identities with wrinkle maps whose registration passed the quality gate (results/graft/_candidates.json)."""
    input:
        albedo=lambda wildcards: candidate_neutrals(wildcards),
        reports=lambda wildcards: report_files(EXPRESSION_IDENTITIES),
    output:
        GRAFT_CANDIDATES,
    log:
        "logs/list_graft_candidates/candidates.log",
    benchmark:
        "benchmarks/list_graft_candidates/candidates.tsv"
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    params:
        code=code_hash("list_graft_candidates"),
        candidates=EXPRESSION_IDENTITIES,
        clean_root=CLEAN_ROOT,
        tiles=TILES,
        reports=registration_reports(EXPRESSION_IDENTITIES),
    script:
        "../scripts/list_graft_candidates.py"
