include: "inputs/fidelity.smk"


rule fidelity:
    """Renders one simulated identity's scanned and novel expressions as base, full and truth, and measures full against truth (fidelity/{identity}/)."""
    input:
        model=layout.MODEL,
        scans=layout.scan_folder(layout.IDENTITY),
        textures=layout.TEXTURE_POOL,
    output:
        directory(layout.fidelity(layout.IDENTITY)),
    log:
        "logs/fidelity/{identity}.log",
    benchmark:
        "benchmarks/fidelity/{identity}.tsv"
    params:
        code=code_hash("fidelity"),
        novel=FIDELITY["novel"],
        seed=config["seed"],
        index=lambda wildcards: IDENTITY[wildcards.identity]["index"],
        render=config["render"],
        tension=config["tension"],
    wildcard_constraints:
        identity=one_of(FIDELITY_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=render_mem(config["render"]["resolution"]),
        runtime=runtime_request(RENDER_MINUTES),
        tmpdir=job_tmpdir("fidelity"),
    script:
        "../scripts/fidelity.py"


rule fidelity_table:
    """Joins every identity's fidelity rows into one table (fidelity/fidelity.csv)."""
    input:
        [layout.fidelity(i) for i in FIDELITY_IDENTITIES],
    output:
        table=report(
            layout.FIDELITY_TABLE,
            category="Wrinkles in the pixels",
            labels={"table": "fidelity"},
        ),
        figures=[
            report(
                layout.fidelity_figure(i),
                caption="../report/fidelity.rst",
                category="Wrinkles in the pixels",
                labels={"figure": i},
            )
            for i in FIDELITY_IDENTITIES
        ],
    log:
        "logs/fidelity_table/table.log",
    params:
        code=code_hash("fidelity_table"),
        identities=FIDELITY_IDENTITIES,
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    script:
        "../scripts/fidelity_table.py"
