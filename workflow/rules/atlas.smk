rule tension_atlas:
    """Per-vertex mesh tension of one model expression and its UV preview (results/atlas/{expression}/)."""
    input:
        model="results/model/face_model.npz",
    output:
        tension="results/atlas/{expression}/tension.npz",
        preview="results/atlas/{expression}/preview.png",
        stats="results/atlas/{expression}/stats.json",
    log:
        "logs/tension_atlas/{expression}.log",
    benchmark:
        "benchmarks/tension_atlas/{expression}.tsv"
    group:
        "atlas"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(5),
    params:
        code=code_hash("tension_atlas"),
        tension=config["tension"],
        preview_size=config["atlas"]["preview_size"],
        preview_gain=config["atlas"]["preview_gain"],
    script:
        "../scripts/tension_atlas.py"


rule summarize_atlas:
    """One table of the tension atlas over every expression (results/atlas/stats.csv)."""
    input:
        stats=expand("results/atlas/{expression}/stats.json", expression=ATLAS_EXPRESSIONS),
    output:
        "results/atlas/stats.csv",
    log:
        "logs/summarize_atlas/stats.log",
    benchmark:
        "benchmarks/summarize_atlas/stats.tsv"
    group:
        "atlas"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250),
        runtime=runtime_request(5),
    params:
        code=code_hash("summarize_atlas"),
    script:
        "../scripts/summarize_atlas.py"
