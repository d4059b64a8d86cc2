include: "inputs/fidelity.smk"


rule fidelity:
    """Renders one simulated identity's scanned and novel expressions as base, full and truth at one framing (fidelity/{framing}/{identity}/)."""
    input:
        model=layout.MODEL,
        scans=layout.scan_folder(layout.IDENTITY),
        textures=layout.TEXTURE_POOL,
    output:
        directory(layout.fidelity(layout.FRAMING, layout.IDENTITY)),
    log:
        "logs/fidelity/{framing}/{identity}.log",
    benchmark:
        "benchmarks/fidelity/{framing}/{identity}.tsv"
    params:
        code=code_hash("fidelity"),
        novel=FIDELITY["novel"],
        seed=config["seed"],
        index=lambda wildcards: IDENTITY[wildcards.identity]["index"],
        render=lambda wildcards: fidelity_render(wildcards.framing),
        tension=config["tension"],
    wildcard_constraints:
        identity=one_of(FIDELITY_IDENTITIES),
        framing=one_of(FIDELITY_FRAMINGS),
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=fidelity_mem,
        runtime=runtime_request(RENDER_MINUTES),
        tmpdir=job_tmpdir("fidelity"),
    script:
        "../scripts/fidelity.py"


rule fidelity_table:
    """Joins every identity's fidelity rows into one table (fidelity/fidelity.csv)."""
    input:
        [layout.fidelity(f, i) for f, i in FIDELITY_FOLDERS],
    output:
        table=report(
            layout.FIDELITY_TABLE,
            category="Wrinkles in the pixels",
            labels={"table": "fidelity"},
        ),
        figures=[
            report(
                layout.fidelity_figure(f, i),
                caption="../report/fidelity.rst",
                category="Wrinkles in the pixels",
                labels={"framing": f, "figure": i},
            )
            for f, i in FIDELITY_FOLDERS
        ],
    log:
        "logs/fidelity_table/table.log",
    params:
        code=code_hash("fidelity_table"),
        folders=FIDELITY_FOLDERS,
    localrule: True
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    script:
        "../scripts/fidelity_table.py"
