rule tension_maps:
    """Per-expression tension maps of an identity's registered expression scans, in model UV (results/tension_maps/{identity}/)."""
    input:
        model="results/model/face_model.npz",
        neutral="results/registered/{identity}/neutral.npz",
        expressions=expression_registrations,
        reference=clean_neutral("albedo"),
    output:
        # one folder: its files are one per expression scan, and a real library's identities
        # have different expression sets, unknown to a static output pattern
        directory("results/tension_maps/{identity}"),
    log:
        "logs/tension_maps/{identity}.log",
    benchmark:
        "benchmarks/tension_maps/{identity}.tsv"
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
    params:
        code=code_hash("tension_maps"),
        expressions=identity_expressions,
        clean_albedo=clean_albedo_paths,
        tension=config["tension"],
        pad=config["wrinkles"]["pad"],
    script:
        "../scripts/tension_maps.py"


rule aggregate_wrinkles:
    """The identity's four wrinkle maps: cleaned expression textures blended by softmax tension weights (results/wrinkles/{identity}/)."""
    input:
        tension_maps="results/tension_maps/{identity}",
        cleaned=cleaned_textures,
        clean_albedo=clean_neutral("albedo"),
        clean_displacement=clean_neutral("displacement"),
    output:
        maps=expand("results/wrinkles/{{identity}}/{map}.{tile}.exr", map=MAP_NAMES, tile=TILES),
        manifest="results/wrinkles/{identity}/manifest.json",
        preview="results/wrinkles/{identity}/preview.png",
    log:
        "logs/aggregate_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/aggregate_wrinkles/{identity}.tsv"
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
    params:
        code=code_hash("aggregate_wrinkles"),
        expressions=identity_expressions,
        cleaned=cleaned_paths,
        clean_albedo=clean_albedo_paths,
        clean_displacement=clean_displacement_paths,
        tension=config["tension"],
        wrinkles=config["wrinkles"],
    script:
        "../scripts/aggregate_wrinkles.py"


checkpoint select_graft_source:
    """Chooses the identity with wrinkle maps whose clean neutral albedo is nearest, for an identity without expression scans (results/graft/{identity}.json)."""
    input:
        target=clean_neutral("albedo"),
        candidates=GRAFT_CANDIDATES,
        coarse=per_tile("results/masks/coarse.{tile}.png"),
    output:
        "results/graft/{identity}.json",
    log:
        "logs/select_graft_source/{identity}.log",
    benchmark:
        "benchmarks/select_graft_source/{identity}.tsv"
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250, 50),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("select_graft_source"),
        target_albedo=clean_albedo_paths,
        tiles=TILES,
        k=config["graft"]["k"],
        seed=config["seed"],
    script:
        "../scripts/select_graft_source.py"


rule graft_wrinkles:
    """Grafts the chosen source's wrinkle maps onto an identity without expression scans (results/wrinkles/{identity}/)."""
    input:
        unpack(graft_inputs),
        selection="results/graft/{identity}.json",
        target_albedo=clean_neutral("albedo"),
        target_displacement=clean_neutral("displacement"),
    output:
        maps=expand("results/wrinkles/{{identity}}/{map}.{tile}.exr", map=MAP_NAMES, tile=TILES),
        manifest="results/wrinkles/{identity}/manifest.json",
        preview="results/wrinkles/{identity}/preview.png",
    log:
        "logs/graft_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/graft_wrinkles/{identity}.tsv"
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("graft_wrinkles"),
        tiles=TILES,
    script:
        "../scripts/graft_wrinkles.py"
