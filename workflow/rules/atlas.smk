include: "inputs/atlas.smk"


rule tension_atlas:
    """Per-vertex mesh tension of one model expression and its UV preview (atlas/{expression}/)."""
    input:
        model=layout.MODEL,
    output:
        tension=layout.atlas(layout.SCAN, "tension.npz"),
        preview=layout.atlas(layout.SCAN, "preview.png"),
        stats=layout.atlas(layout.SCAN, "stats.json"),
    log:
        "logs/tension_atlas/{expression}.log",
    benchmark:
        "benchmarks/tension_atlas/{expression}.tsv"
    params:
        code=code_hash("tension_atlas"),
        tension=config["tension"],
        preview_size=config["atlas"]["preview_size"],
        preview_gain=config["atlas"]["preview_gain"],
    group:
        "atlas"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(5),
    script:
        "../scripts/tension_atlas.py"


rule summarize_atlas:
    """One table of the tension atlas over every expression (atlas/stats.csv)."""
    input:
        stats=[layout.atlas(e, "stats.json") for e in ATLAS_EXPRESSIONS],
    output:
        layout.ATLAS_STATS,
    log:
        "logs/summarize_atlas/stats.log",
    benchmark:
        "benchmarks/summarize_atlas/stats.tsv"
    params:
        code=code_hash("summarize_atlas"),
    group:
        "atlas"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250),
        runtime=runtime_request(5),
    script:
        "../scripts/summarize_atlas.py"
