include: "inputs/register.smk"


rule register_scan:
    """Registers one scan to the face model and bakes its textures into model UV (registered/, textures/)."""
    input:
        model=layout.MODEL,
        scan=scan_input,
        neutral=neutral_registration,
    output:
        npz=layout.registration(layout.IDENTITY, layout.SCAN),
        report=layout.registration(layout.IDENTITY, layout.SCAN, "json"),
        preview=layout.registration(layout.IDENTITY, layout.SCAN, "png"),
        albedo=baked("albedo"),
        displacement=baked("displacement"),
        coverage=baked("coverage"),
        edit=baked("edit"),
    log:
        "logs/register_scan/{identity}/{expression}.log",
    benchmark:
        "benchmarks/register_scan/{identity}/{expression}.tsv"
    params:
        code=code_hash("register_scan"),
        scan_dir=scan_dir,
        texture_size=TEXTURE_SIZE,
        params=config["registration"]["params"],
        gate=config["registration"]["gate"],
        on_fail=config["registration"]["on_fail"],
    group:
        "register"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=register_mem,
        runtime=runtime_request(15, 2),
    script:
        "../scripts/register_scan.py"


rule registration_qa:
    """One row per registered scan: landmark residuals, coverage, residuals, far vertices and the quality gate's verdict (evaluation/registration.csv, the report's Registration page)."""
    input:
        reports=registration_outputs("json"),
    output:
        csv=layout.evaluation("registration.csv"),
        html=report(
            layout.report("registration.html"),
            caption="../report/registration.rst",
            category="Registration",
            labels={"table": "registration QA"},
        ),
    log:
        "logs/registration_qa/registration_qa.log",
    benchmark:
        "benchmarks/registration_qa/registration_qa.tsv"
    params:
        code=code_hash("registration_qa"),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300),
        runtime=runtime_request(5),
    script:
        "../scripts/registration_qa.py"
