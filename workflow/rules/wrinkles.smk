include: "inputs/wrinkles.smk"


rule tension_maps:
    """Per-expression tension maps of an identity's registered expression scans, in model UV (tension_maps/{identity}/)."""
    input:
        model=layout.MODEL,
        neutral=layout.registration(layout.IDENTITY, "neutral"),
        expressions=expression_registrations,
        reference=CLEAN_NEUTRAL["albedo"].input,
    output:
        # one folder: its files are one per expression scan, and a real library's identities
        # have different expression sets, unknown to a static output pattern
        directory(layout.tension_maps(layout.IDENTITY)),
    log:
        "logs/tension_maps/{identity}.log",
    benchmark:
        "benchmarks/tension_maps/{identity}.tsv"
    params:
        code=code_hash("tension_maps"),
        expressions=identity_expressions,
        clean_albedo=CLEAN_NEUTRAL["albedo"].params,
        tension=config["tension"],
        pad=config["wrinkles"]["pad"],
    wildcard_constraints:
        identity=one_of(EXPRESSION_IDENTITIES),
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/tension_maps.py"


rule aggregate_wrinkles:
    """The identity's four wrinkle maps: cleaned expression textures blended by softmax tension weights (wrinkles/{identity}/)."""
    input:
        tension_maps=layout.tension_maps(layout.IDENTITY),
        cleaned=cleaned_textures,
        clean_albedo=CLEAN_NEUTRAL["albedo"].input,
        clean_displacement=CLEAN_NEUTRAL["displacement"].input,
    output:
        **WRINKLE_OUTPUTS,
    log:
        "logs/aggregate_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/aggregate_wrinkles/{identity}.tsv"
    params:
        code=code_hash("aggregate_wrinkles"),
        expressions=identity_expressions,
        cleaned=cleaned_paths,
        clean_albedo=CLEAN_NEUTRAL["albedo"].params,
        clean_displacement=CLEAN_NEUTRAL["displacement"].params,
        tension=config["tension"],
        wrinkles=config["wrinkles"],
    wildcard_constraints:
        identity=one_of(EXPRESSION_IDENTITIES),
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=mem_request(500, 150),
        runtime=runtime_request(5, 1),
    script:
        "../scripts/aggregate_wrinkles.py"


checkpoint select_graft_source:
    """Chooses the identity with wrinkle maps whose clean neutral albedo is nearest, for an identity without expression scans (graft/{identity}.json)."""
    input:
        target=CLEAN_NEUTRAL["albedo"].input,
        candidates=layout.GRAFT_CANDIDATES,
        coarse=per_tile(layout.coarse_mask(layout.TILE)),
    output:
        layout.graft_selection(layout.IDENTITY),
    log:
        "logs/select_graft_source/{identity}.log",
    benchmark:
        "benchmarks/select_graft_source/{identity}.tsv"
    params:
        code=code_hash("select_graft_source"),
        target_albedo=CLEAN_NEUTRAL["albedo"].params,
        tiles=TILES,
        k=config["graft"]["k"],
        seed=config["seed"],
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250, 50),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/select_graft_source.py"


rule graft_wrinkles:
    """Grafts the chosen source's wrinkle maps onto an identity without expression scans (wrinkles/{identity}/)."""
    input:
        unpack(graft_inputs),
        selection=layout.graft_selection(layout.IDENTITY),
        target_albedo=CLEAN_NEUTRAL["albedo"].input,
        target_displacement=CLEAN_NEUTRAL["displacement"].input,
    output:
        **WRINKLE_OUTPUTS,
    log:
        "logs/graft_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/graft_wrinkles/{identity}.tsv"
    params:
        code=code_hash("graft_wrinkles"),
        tiles=TILES,
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/graft_wrinkles.py"
