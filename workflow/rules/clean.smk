rule coarse_mask:
    """The identity-agnostic coarse mask, hockey mask plus neck, per skin tile (results/masks/coarse.{tile}.png)."""
    input:
        model="results/model/face_model.npz",
    output:
        per_tile("results/masks/coarse.{tile}.png"),
    log:
        "logs/coarse_mask/coarse.log",
    benchmark:
        "benchmarks/coarse_mask/coarse.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("coarse_mask"),
        size=TEXTURE_SIZE,
        feather_px=config["clean"]["coarse_feather_px"],
        regions=config["clean"]["coarse_regions"],
        user_mask=config["clean"]["coarse_user_mask"],
    script:
        "../scripts/coarse_mask.py"


rule fine_mask:
    """The identity's fine mask: MOG2 of the raw neutral against its clean neutral (results/masks/{identity}/)."""
    input:
        clean_albedo=clean_neutral("albedo"),
        clean_displacement=clean_neutral("displacement"),
        raw_albedo=per_tile("results/textures/{identity}/neutral/albedo.{tile}.exr"),
        raw_displacement=per_tile("results/textures/{identity}/neutral/displacement.{tile}.exr"),
        coverage=per_tile("results/textures/{identity}/neutral/coverage.{tile}.png"),
        coarse=per_tile("results/masks/coarse.{tile}.png"),
    output:
        masks=per_tile("results/masks/{identity}/fine.{tile}.png"),
        preview="results/masks/{identity}/fine_preview.png",
    log:
        "logs/fine_mask/{identity}.log",
    benchmark:
        "benchmarks/fine_mask/{identity}.tsv"
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(400, 100),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("fine_mask"),
        clean_albedo=clean_albedo_paths,
        clean_displacement=clean_displacement_paths,
        clean=config["clean"]["params"],
    script:
        "../scripts/fine_mask.py"


rule clean_textures:
    """One expression's textures with masked texels replaced by the clean neutral (results/textures_clean/{identity}/{expression}/)."""
    input:
        albedo=per_tile("results/textures/{identity}/{expression}/albedo.{tile}.exr"),
        displacement=per_tile("results/textures/{identity}/{expression}/displacement.{tile}.exr"),
        coverage=per_tile("results/textures/{identity}/{expression}/coverage.{tile}.png"),
        clean_albedo=clean_neutral("albedo"),
        clean_displacement=clean_neutral("displacement"),
        coarse=per_tile("results/masks/coarse.{tile}.png"),
        fine=per_tile("results/masks/{identity}/fine.{tile}.png"),
    output:
        albedo=per_tile("results/textures_clean/{identity}/{expression}/albedo.{tile}.exr"),
        displacement=per_tile(
            "results/textures_clean/{identity}/{expression}/displacement.{tile}.exr"
        ),
        preview="results/textures_clean/{identity}/{expression}/preview.png",
    log:
        "logs/clean_textures/{identity}/{expression}.log",
    benchmark:
        "benchmarks/clean_textures/{identity}/{expression}.tsv"
    wildcard_constraints:
        expression=POSED_NAME,
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(400, 100),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("clean_textures"),
        clean_albedo=clean_albedo_paths,
        clean_displacement=clean_displacement_paths,
        clean=config["clean"]["params"],
    script:
        "../scripts/clean_textures.py"


rule repair_neutral:
    """The clean neutral: the baked neutral with the artist's edit layer (or, without one, the automatic artefact mask) inpainted, or a supplied clean neutral (results/textures_clean/{identity}/neutral/)."""
    input:
        model="results/model/face_model.npz",
        albedo=per_tile("results/textures/{identity}/neutral/albedo.{tile}.exr"),
        displacement=per_tile("results/textures/{identity}/neutral/displacement.{tile}.exr"),
        edit=per_tile("results/textures/{identity}/neutral/edit.{tile}.png"),
        coverage=per_tile("results/textures/{identity}/neutral/coverage.{tile}.png"),
        override_albedo=neutral_override("albedo"),
        override_displacement=neutral_override("displacement"),
    output:
        albedo=per_tile("results/textures_clean/{identity}/neutral/albedo.{tile}.exr"),
        displacement=per_tile("results/textures_clean/{identity}/neutral/displacement.{tile}.exr"),
        report="results/textures_clean/{identity}/neutral/repair.json",
        preview="results/textures_clean/{identity}/neutral/preview.png",
    log:
        "logs/repair_neutral/{identity}.log",
    benchmark:
        "benchmarks/repair_neutral/{identity}.tsv"
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(400, 100),
        runtime=runtime_request(5, 0.5),
    params:
        code=code_hash("repair_neutral"),
        auto_mask=config["clean"]["auto_mask"],
    script:
        "../scripts/repair_neutral.py"
