# Evaluation and the ablation: a landmark CNN per render variant, every model on every test
# set, the tables and the figure panels of the HTML report (snakemake --report report.html).


include: "evaluate_common.smk"


report: "../report/workflow.rst"


rule render_analog:
    """The real-analog test set: renders of the simulated scans' true meshes, with true lid polylines (results/analog/real_analog/)."""
    input:
        model="results/model/face_model.npz",
        scans=expand("results/scans/{identity}", identity=ANALOG_IDENTITIES),
    output:
        # one folder: a test set in the shards' layout, read as a whole
        directory(ANALOG_DIR),
    log:
        "logs/render_analog/real_analog.log",
    benchmark:
        "benchmarks/render_analog/real_analog.tsv"
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=30,
        tmpdir=job_tmpdir("render_analog"),
    params:
        code=code_hash("render_analog"),
        identities=ANALOG_IDENTITIES,
        views=EVAL["analog_views"],
        other_views=EVAL["analog_other_views"],
        seed=config["seed"],
        render=config["render"],
        tension=config["tension"],
    script:
        "../scripts/render_analog.py"


rule train_landmarks:
    """Trains the landmark CNN on one render variant's training shards (results/landmarks/{variant}/)."""
    input:
        shards=train_shards,
    output:
        model="results/landmarks/{variant}/model.pt",
        summary="results/landmarks/{variant}/train.json",
    log:
        "logs/train_landmarks/{variant}.log",
    benchmark:
        "benchmarks/train_landmarks/{variant}.tsv"
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: EVAL["train"].get("threads", 1)
    resources:
        mem_mb=3000,
        runtime=30,
    params:
        code=code_hash("train_landmarks"),
        arch=EVAL["model"],
        train=EVAL["train"],
        seed=config["seed"],
    script:
        "../scripts/train_landmarks.py"


rule evaluate_landmarks:
    """Landmark and eyelid errors of one trained model or baseline on every test set (results/evaluation/models/)."""
    input:
        checkpoint=model_checkpoint,
        sets=test_set_inputs,
    output:
        metrics="results/evaluation/models/{model}.csv",
        errors="results/evaluation/models/{model}_nme.csv",
    log:
        "logs/evaluate_landmarks/{model}.log",
    benchmark:
        "benchmarks/evaluate_landmarks/{model}.tsv"
    wildcard_constraints:
        model=one_of(EVAL_MODELS),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=20,
    params:
        code=code_hash("evaluate_landmarks"),
        sets=TEST_SETS,
        arch=EVAL["model"],
        closed_eye_aperture=EVAL["closed_eye_aperture"],
        threads=EVAL["train"].get("threads", 1),
    script:
        "../scripts/evaluate_landmarks.py"


rule report:
    """The evaluation summary and tables (results/evaluation/) and the report figures (results/report/)."""
    input:
        metrics=expand("results/evaluation/models/{model}.csv", model=EVAL_MODELS),
        errors=expand("results/evaluation/models/{model}_nme.csv", model=EVAL_MODELS),
        training=expand("results/landmarks/{variant}/train.json", variant=VARIANTS),
        previews=[p for paths, _ in REPORT_PREVIEWS.values() for p in paths],
    output:
        summary=report(
            "results/evaluation/summary.md", category="Metrics", labels={"table": "all sets"}
        ),
        html=report(
            "results/evaluation/summary.html",
            caption="../report/tables.rst",
            category=GLANCE,
            labels={"table": "all sets, with paired differences to base"},
        ),
        tables=[
            report(f"results/evaluation/{s}.csv", category="Metrics", labels={"table": s})
            for s in TEST_SETS
        ],
        paired=[f"results/evaluation/{s}_paired.csv" for s in TEST_SETS],
        markdown=[f"results/evaluation/{s}.md" for s in TEST_SETS],
        ced=[
            report(
                f"results/evaluation/ced_{s}.png",
                caption="../report/ced.rst",
                category=GLANCE if s == HEADLINE_SET else "Metrics",
                labels={"figure": f"CED {s}"},
            )
            for s in TEST_SETS
        ],
        atlas=report(
            "results/report/atlas.png", caption="../report/atlas.rst", category="Tension atlas"
        ),
        wrinkles=report(
            "results/report/wrinkles.png",
            caption="../report/wrinkles.rst",
            category="Wrinkle maps",
        ),
        graft=report("results/report/graft.png", caption="../report/graft.rst", category="Grafting"),
        renders=report(
            "results/report/renders.png", caption="../report/renders.rst", category="Renders"
        ),
    log:
        "logs/report/report.log",
    benchmark:
        "benchmarks/report/report.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        code=code_hash("report"),
        sets=list(TEST_SETS),
        skipped=SKIPPED_SETS,
        previews={fig: len(paths) for fig, (paths, _) in REPORT_PREVIEWS.items()},
        train_items=TRAIN_ITEMS,
        test_items=TEST_ITEMS,
    script:
        "../scripts/report.py"


rule train_normals:
    """Trains the normals U-Net on one render variant's training shards (results/normals/{variant}/)."""
    input:
        shards=train_shards,
    output:
        model="results/normals/{variant}/model.pt",
        summary="results/normals/{variant}/train.json",
    log:
        "logs/train_normals/{variant}.log",
    benchmark:
        "benchmarks/train_normals/{variant}.tsv"
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: NORMALS["threads"]
    resources:
        mem_mb=3000,
        runtime=30,
    params:
        code=code_hash("train_normals"),
        normals=NORMALS,
        seed=config["seed"],
    script:
        "../scripts/train_normals.py"


rule evaluate_normals:
    """Angular errors of one variant's normals U-Net on every set with true normals (results/evaluation/normals/)."""
    input:
        checkpoint="results/normals/{variant}/model.pt",
        sets=normal_set_inputs,
    output:
        metrics="results/evaluation/normals/{variant}.csv",
        per_image="results/evaluation/normals/{variant}_per_image.csv",
    log:
        "logs/evaluate_normals/{variant}.log",
    benchmark:
        "benchmarks/evaluate_normals/{variant}.tsv"
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=20,
    params:
        code=code_hash("evaluate_normals"),
        sets=NORMAL_SETS,
        normals=NORMALS,
    script:
        "../scripts/evaluate_normals.py"


rule normals_report:
    """The normals tables with paired differences to base (results/evaluation/normals.*) and the base-vs-full figure (results/report/normals.png)."""
    input:
        metrics=expand("results/evaluation/normals/{variant}.csv", variant=VARIANTS),
        per_image=expand("results/evaluation/normals/{variant}_per_image.csv", variant=VARIANTS),
        checkpoints=[f"results/normals/{v}/model.pt" for v in ("base", "full") if v in VARIANTS],
        sets=normal_set_inputs,
    output:
        html=report(
            "results/evaluation/normals.html",
            caption="../report/normals_tables.rst",
            category="Normals",
            labels={"table": "angular errors, with paired differences to base"},
        ),
        markdown="results/evaluation/normals.md",
        figure=report(
            "results/report/normals.png",
            caption="../report/normals.rst",
            category="Normals",
            labels={"figure": "base vs full"},
        ),
    log:
        "logs/normals_report/normals.log",
    benchmark:
        "benchmarks/normals_report/normals.tsv"
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    params:
        code=code_hash("normals_report"),
        sets=NORMAL_SETS,
        figure_set=NORMALS_FIGURE_SET,
        normals=NORMALS,
    script:
        "../scripts/normals_report.py"
