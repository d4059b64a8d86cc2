rule register_scan:
    """Registers one scan to the face model and bakes its textures into model UV (results/registered/, results/textures/)."""
    input:
        model="results/model/face_model.npz",
        scan=scan_input,
        neutral=neutral_registration,
    output:
        npz="results/registered/{identity}/{expression}.npz",
        report="results/registered/{identity}/{expression}.json",
        preview="results/registered/{identity}/{expression}.png",
        albedo=per_tile("results/textures/{identity}/{expression}/albedo.{tile}.exr"),
        displacement=per_tile("results/textures/{identity}/{expression}/displacement.{tile}.exr"),
        coverage=per_tile("results/textures/{identity}/{expression}/coverage.{tile}.png"),
        edit=per_tile("results/textures/{identity}/{expression}/edit.{tile}.png"),
    log:
        "logs/register_scan/{identity}/{expression}.log",
    benchmark:
        "benchmarks/register_scan/{identity}/{expression}.tsv"
    group:
        "register"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=register_mem,
        runtime=runtime_request(15, 2),
    params:
        code=code_hash("register_scan"),
        scan_dir=scan_dir,
        texture_size=TEXTURE_SIZE,
        params=config["registration"]["params"],
        gate=config["registration"]["gate"],
        on_fail=config["registration"]["on_fail"],
    script:
        "../scripts/register_scan.py"


rule registration_qa:
    """One row per registered scan: landmark residuals, coverage, residuals, far vertices and the quality gate's verdict (results/evaluation/registration.csv, the report's Registration page)."""
    input:
        reports=[p.replace(".npz", ".json") for p in registration_outputs()],
    output:
        csv="results/evaluation/registration.csv",
        html=report(
            "results/report/registration.html",
            caption="../report/registration.rst",
            category="Registration",
            labels={"table": "registration QA"},
        ),
    log:
        "logs/registration_qa/registration_qa.log",
    benchmark:
        "benchmarks/registration_qa/registration_qa.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300),
        runtime=runtime_request(5),
    params:
        code=code_hash("registration_qa"),
    script:
        "../scripts/registration_qa.py"
