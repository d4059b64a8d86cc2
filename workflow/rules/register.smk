def scan_files(identity, scan):
    """Input files of one scan: the simulated identity folder, or the real scan's files."""
    if IDENTITY[identity]["simulated"]:
        return [layout.scan_folder(identity)]
    folder = os.path.join(IDENTITY[identity]["root"], identity, scan)
    names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    wanted = ("scan.", "albedo.", "displacement.", "landmarks.", "edit_mask.")
    return [os.path.join(folder, n) for n in names if n.startswith(wanted)]


def scan_input(wildcards):
    """Input function: the files of the job's scan (:func:`scan_files`)."""
    return scan_files(wildcards.identity, wildcards.expression)


def neutral_registration(wildcards):
    """The identity's registered neutral, for expression scans (the identity is held)."""
    if wildcards.expression == "neutral":
        return []
    return layout.registration(wildcards.identity, "neutral")


def registration_outputs(ext="npz"):
    """Every scan's registered mesh (``ext`` ``json``: its report)."""
    return [
        layout.registration(row["identity"], scan, ext)
        for row in IDENTITY_TABLE
        for scan in ["neutral", *row["expressions"]]
    ]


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
