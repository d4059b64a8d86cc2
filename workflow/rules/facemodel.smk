rule build_face_model:
    input:
        model_inputs(),
        code=stage_modules("mesh", "facemodel"),
    output:
        "results/model/face_model.npz",
    log:
        "logs/build_face_model/model.log",
    benchmark:
        "benchmarks/build_face_model/model.tsv"
    params:
        model=config["model"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(10),
    script:
        "../scripts/build_face_model.py"
