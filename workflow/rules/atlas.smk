rule tension_atlas:
    input:
        model="results/model/face_model.npz",
        code=stage_modules("mesh", "tension", "uvraster", "imageio", "atlas"),
    output:
        tension="results/atlas/{expression}/tension.npz",
        preview="results/atlas/{expression}/preview.png",
        stats="results/atlas/{expression}/stats.json",
    log:
        "logs/tension_atlas/{expression}.log",
    benchmark:
        "benchmarks/tension_atlas/{expression}.tsv"
    params:
        tension=config["tension"],
        preview_size=config["atlas"]["preview_size"],
        preview_gain=config["atlas"]["preview_gain"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(5),
    group:
        "atlas"
    script:
        "../scripts/tension_atlas.py"


rule summarize_atlas:
    input:
        stats=expand("results/atlas/{expression}/stats.json", expression=ATLAS_EXPRESSIONS),
        code=stage_modules("atlas"),
    output:
        "results/atlas/stats.csv",
    log:
        "logs/summarize_atlas/stats.log",
    benchmark:
        "benchmarks/summarize_atlas/stats.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250),
        runtime=runtime_request(5),
    group:
        "atlas"
    script:
        "../scripts/summarize_atlas.py"
