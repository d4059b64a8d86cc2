include: "inputs/facemodel.smk"


rule build_face_model:
    """The face model (demo or ICT-FaceKit) as one archive (model/face_model.npz)."""
    input:
        model_inputs(),
    output:
        layout.MODEL,
    log:
        "logs/build_face_model/model.log",
    benchmark:
        "benchmarks/build_face_model/model.tsv"
    params:
        code=code_hash("build_face_model"),
        model=config["model"],
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500),
        runtime=runtime_request(10),
    script:
        "../scripts/build_face_model.py"
