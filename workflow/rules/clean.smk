include: "inputs/clean.smk"


rule coarse_mask:
    """The identity-agnostic coarse mask, hockey mask plus neck, per skin tile (masks/coarse.{tile}.png)."""
    input:
        model=layout.MODEL,
    output:
        COARSE_MASKS,
    log:
        "logs/coarse_mask/coarse.log",
    benchmark:
        "benchmarks/coarse_mask/coarse.tsv"
    params:
        code=code_hash("coarse_mask"),
        size=TEXTURE_SIZE,
        feather_px=config["clean"]["coarse_feather_px"],
        regions=config["clean"]["coarse_regions"],
        user_mask=config["clean"]["coarse_user_mask"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(300, 100),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/coarse_mask.py"


rule fine_mask:
    """The identity's fine mask: MOG2 of the raw neutral against its clean neutral (masks/{identity}/)."""
    input:
        clean_albedo=CLEAN_NEUTRAL["albedo"].input,
        clean_displacement=CLEAN_NEUTRAL["displacement"].input,
        raw_albedo=baked("albedo", "neutral"),
        raw_displacement=baked("displacement", "neutral"),
        coverage=baked("coverage", "neutral"),
        coarse=COARSE_MASKS,
    output:
        masks=per_tile(layout.fine_mask(layout.IDENTITY, layout.TILE)),
        preview=layout.fine_preview(layout.IDENTITY),
    log:
        "logs/fine_mask/{identity}.log",
    benchmark:
        "benchmarks/fine_mask/{identity}.tsv"
    params:
        code=code_hash("fine_mask"),
        clean_albedo=CLEAN_NEUTRAL["albedo"].params,
        clean_displacement=CLEAN_NEUTRAL["displacement"].params,
        clean=config["clean"]["params"],
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(400, 100),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/fine_mask.py"


rule clean_textures:
    """One expression's textures with masked texels replaced by the clean neutral (textures_clean/{identity}/{expression}/)."""
    input:
        albedo=baked("albedo"),
        displacement=baked("displacement"),
        coverage=baked("coverage"),
        clean_albedo=CLEAN_NEUTRAL["albedo"].input,
        clean_displacement=CLEAN_NEUTRAL["displacement"].input,
        coarse=COARSE_MASKS,
        fine=per_tile(layout.fine_mask(layout.IDENTITY, layout.TILE)),
    output:
        albedo=baked("albedo", clean=True),
        displacement=baked("displacement", clean=True),
        preview=layout.clean_file(layout.IDENTITY, layout.SCAN, "preview.png"),
    log:
        "logs/clean_textures/{identity}/{expression}.log",
    benchmark:
        "benchmarks/clean_textures/{identity}/{expression}.tsv"
    params:
        code=code_hash("clean_textures"),
        clean_albedo=CLEAN_NEUTRAL["albedo"].params,
        clean_displacement=CLEAN_NEUTRAL["displacement"].params,
        clean=config["clean"]["params"],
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
    script:
        "../scripts/clean_textures.py"


rule repair_neutral:
    """The clean neutral: the baked neutral with the artist's edit layer (or, without one, the automatic artefact mask) inpainted, or a supplied clean neutral (textures_clean/{identity}/neutral/)."""
    input:
        model=layout.MODEL,
        albedo=baked("albedo", "neutral"),
        displacement=baked("displacement", "neutral"),
        edit=baked("edit", "neutral"),
        coverage=baked("coverage", "neutral"),
        override_albedo=neutral_override("albedo"),
        override_displacement=neutral_override("displacement"),
    output:
        albedo=baked("albedo", "neutral", clean=True),
        displacement=baked("displacement", "neutral", clean=True),
        report=layout.clean_file(layout.IDENTITY, "neutral", "repair.json"),
        preview=layout.clean_file(layout.IDENTITY, "neutral", "preview.png"),
    log:
        "logs/repair_neutral/{identity}.log",
    benchmark:
        "benchmarks/repair_neutral/{identity}.tsv"
    params:
        code=code_hash("repair_neutral"),
        auto_mask=config["clean"]["auto_mask"],
    group:
        "wrinkles"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(400, 100),
        runtime=runtime_request(5, 0.5),
    script:
        "../scripts/repair_neutral.py"
