rule tension_maps:
    input:
        model="results/model/face_model.npz",
        neutral="results/registered/{identity}/neutral.npz",
        expressions=expression_registrations,
        reference=clean_neutral("albedo"),
        code=stage_modules("mesh", "facemodel", "wrinkles", "tension", "uvraster", "imageio", "atlas"),
    output:
        directory("results/tension_maps/{identity}"),
    log:
        "logs/tension_maps/{identity}.log",
    benchmark:
        "benchmarks/tension_maps/{identity}.tsv"
    params:
        expressions=identity_expressions,
        clean_albedo=clean_albedo_paths,
        tension=config["tension"],
        pad=config["wrinkles"]["pad"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    group:
        "wrinkles"
    wildcard_constraints:
        identity=one_of(EXPRESSION_IDENTITIES),
    script:
        "../scripts/tension_maps.py"


rule aggregate_wrinkles:
    input:
        tension_maps="results/tension_maps/{identity}",
        cleaned=cleaned_textures,
        clean_albedo=clean_neutral("albedo"),
        clean_displacement=clean_neutral("displacement"),
        code=stage_modules("wrinkles", "imageio"),
    output:
        maps=expand("results/wrinkles/{{identity}}/{map}.{tile}.exr", map=MAP_NAMES, tile=TILES),
        manifest="results/wrinkles/{identity}/manifest.json",
        preview="results/wrinkles/{identity}/preview.png",
    log:
        "logs/aggregate_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/aggregate_wrinkles/{identity}.tsv"
    params:
        expressions=identity_expressions,
        clean_albedo=clean_albedo_paths,
        clean_displacement=clean_displacement_paths,
        tension=config["tension"],
        wrinkles=config["wrinkles"],
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=mem_request(500, 150),
        runtime=runtime_request(5, 1),
    group:
        "wrinkles"
    wildcard_constraints:
        identity=one_of(EXPRESSION_IDENTITIES),
    script:
        "../scripts/aggregate_wrinkles.py"


checkpoint select_graft_source:
    input:
        target=clean_neutral("albedo"),
        candidates=candidate_neutrals,
        coarse=per_tile("results/masks/coarse.{tile}.png"),
        code=stage_modules("graft", "imageio"),
    output:
        "results/graft/{identity}.json",
    log:
        "logs/select_graft_source/{identity}.log",
    benchmark:
        "benchmarks/select_graft_source/{identity}.tsv"
    params:
        target_albedo=clean_albedo_paths,
        candidates=EXPRESSION_IDENTITIES,
        clean_root=CLEAN_ROOT,
        tiles=TILES,
        k=config["graft"]["k"],
        seed=config["seed"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(250, 50),
        runtime=runtime_request(5, 0.5),
    group:
        "graft_select"
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    script:
        "../scripts/select_graft_source.py"


rule graft_wrinkles:
    input:
        selection="results/graft/{identity}.json",
        source=graft_inputs,
        target=clean_neutral("albedo"),
        code=stage_modules("graft", "wrinkles", "imageio"),
    output:
        maps=expand("results/wrinkles/{{identity}}/{map}.{tile}.exr", map=MAP_NAMES, tile=TILES),
        manifest="results/wrinkles/{identity}/manifest.json",
        preview="results/wrinkles/{identity}/preview.png",
    log:
        "logs/graft_wrinkles/{identity}.log",
    benchmark:
        "benchmarks/graft_wrinkles/{identity}.tsv"
    params:
        clean_root=CLEAN_ROOT,
        tiles=TILES,
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    group:
        "graft"
    wildcard_constraints:
        identity=one_of(GRAFTED_IDENTITIES),
    script:
        "../scripts/graft_wrinkles.py"
