rule build_face_model:
    """The face model (demo or ICT-FaceKit) as one archive (results/model/face_model.npz)."""
    input:
        model_inputs(),
    output:
        "results/model/face_model.npz",
    log:
        "logs/build_face_model/model.log",
    benchmark:
        "benchmarks/build_face_model/model.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(10),
    params:
        code=code_hash("build_face_model"),
        model=config["model"],
    script:
        "../scripts/build_face_model.py"
