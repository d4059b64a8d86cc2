# Evaluation and the ablation: a landmark CNN per render variant, every model on every test
# set, the tables and the figure panels of the HTML report (snakemake --report report.html).


include: "inputs/evaluate.smk"


report: "../report/workflow.rst"


rule render_analog:
    """The real-analog test set: renders of the simulated scans' true meshes, with true lid polylines (analog/real_analog/)."""
    input:
        model=layout.MODEL,
        scans=[layout.scan_folder(i) for i in ANALOG_IDENTITIES],
    output:
        # one folder: a test set in the shards' layout, read as a whole
        directory(ANALOG_DIR),
    log:
        "logs/render_analog/real_analog.log",
    benchmark:
        "benchmarks/render_analog/real_analog.tsv"
    params:
        code=code_hash("render_analog"),
        identities=ANALOG_IDENTITIES,
        views=EVAL["analog_views"],
        other_views=EVAL["analog_other_views"],
        seed=config["seed"],
        render=config["render"],
        tension=config["tension"],
    conda:
        "../../environment.yml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=30,
        tmpdir=job_tmpdir("render_analog"),
    script:
        "../scripts/render_analog.py"


rule train_landmarks:
    """Trains the landmark CNN on one render variant's training shards (landmarks/{variant}/)."""
    input:
        shards=train_shards,
    output:
        model=layout.landmark_model(layout.VARIANT),
        summary=layout.landmark_model(layout.VARIANT, "train.json"),
    log:
        "logs/train_landmarks/{variant}.log",
    benchmark:
        "benchmarks/train_landmarks/{variant}.tsv"
    params:
        code=code_hash("train_landmarks"),
        arch=EVAL["model"],
        train=EVAL["train"],
        seed=config["seed"],
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: EVAL["train"].get("threads", 1)
    resources:
        mem_mb=3000,
        runtime=30,
    script:
        "../scripts/train_landmarks.py"


rule evaluate_landmarks:
    """Landmark and eyelid errors of one trained model or baseline on every test set (evaluation/models/)."""
    input:
        checkpoint=model_checkpoint,
        sets=test_set_inputs,
    output:
        metrics=layout.evaluation("models/{model}.csv"),
        errors=layout.evaluation("models/{model}_nme.csv"),
    log:
        "logs/evaluate_landmarks/{model}.log",
    benchmark:
        "benchmarks/evaluate_landmarks/{model}.tsv"
    params:
        code=code_hash("evaluate_landmarks"),
        sets=TEST_SETS,
        arch=EVAL["model"],
        closed_eye_aperture=EVAL["closed_eye_aperture"],
        threads=EVAL["train"].get("threads", 1),
    wildcard_constraints:
        model=one_of(EVAL_MODELS),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=20,
    script:
        "../scripts/evaluate_landmarks.py"


rule report:
    """The evaluation summary and tables (evaluation/) and the report figures (report/)."""
    input:
        metrics=[layout.evaluation(f"models/{m}.csv") for m in EVAL_MODELS],
        errors=[layout.evaluation(f"models/{m}_nme.csv") for m in EVAL_MODELS],
        training=[layout.landmark_model(v, "train.json") for v in VARIANTS],
        previews=[p for paths, _ in REPORT_PREVIEWS.values() for p in paths],
    output:
        summary=report(
            layout.evaluation("summary.md"), category="Metrics", labels={"table": "all sets"}
        ),
        html=report(
            layout.evaluation("summary.html"),
            caption="../report/tables.rst",
            category=GLANCE,
            labels={"table": "all sets, with paired differences to base"},
        ),
        tables=[
            report(layout.evaluation(f"{s}.csv"), category="Metrics", labels={"table": s})
            for s in TEST_SETS
        ],
        paired=[layout.evaluation(f"{s}_paired.csv") for s in TEST_SETS],
        markdown=[layout.evaluation(f"{s}.md") for s in TEST_SETS],
        ced=[
            report(
                layout.evaluation(f"ced_{s}.png"),
                caption="../report/ced.rst",
                category=GLANCE if s == HEADLINE_SET else "Metrics",
                labels={"figure": f"CED {s}"},
            )
            for s in TEST_SETS
        ],
        atlas=report(
            layout.report("atlas.png"), caption="../report/atlas.rst", category="Tension atlas"
        ),
        wrinkles=report(
            layout.report("wrinkles.png"),
            caption="../report/wrinkles.rst",
            category="Wrinkle maps",
        ),
        graft=report(layout.report("graft.png"), caption="../report/graft.rst", category="Grafting"),
        renders=report(
            layout.report("renders.png"), caption="../report/renders.rst", category="Renders"
        ),
    log:
        "logs/report/report.log",
    benchmark:
        "benchmarks/report/report.tsv"
    params:
        code=code_hash("report"),
        sets=list(TEST_SETS),
        skipped=SKIPPED_SETS,
        previews={fig: len(paths) for fig, (paths, _) in REPORT_PREVIEWS.items()},
        train_items=TRAIN_ITEMS,
        test_items=TEST_ITEMS,
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/report.py"


rule train_normals:
    """Trains the normals U-Net on one render variant's training shards (normals/{variant}/)."""
    input:
        shards=train_shards,
    output:
        model=layout.normals_model(layout.VARIANT),
        summary=layout.normals_model(layout.VARIANT, "train.json"),
    log:
        "logs/train_normals/{variant}.log",
    benchmark:
        "benchmarks/train_normals/{variant}.tsv"
    params:
        code=code_hash("train_normals"),
        normals=NORMALS,
        seed=config["seed"],
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: NORMALS["threads"]
    resources:
        mem_mb=3000,
        runtime=30,
    script:
        "../scripts/train_normals.py"


rule evaluate_normals:
    """Angular errors of one variant's normals U-Net on every set with true normals (evaluation/normals/)."""
    input:
        checkpoint=layout.normals_model(layout.VARIANT),
        sets=normal_set_inputs,
    output:
        metrics=layout.evaluation("normals/{variant}.csv"),
        per_image=layout.evaluation("normals/{variant}_per_image.csv"),
    log:
        "logs/evaluate_normals/{variant}.log",
    benchmark:
        "benchmarks/evaluate_normals/{variant}.tsv"
    params:
        code=code_hash("evaluate_normals"),
        sets=NORMAL_SETS,
        normals=NORMALS,
    wildcard_constraints:
        variant=one_of(VARIANTS),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=20,
    script:
        "../scripts/evaluate_normals.py"


rule normals_report:
    """The normals tables with paired differences to base (evaluation/normals.*) and the base-vs-full figure (report/normals.png)."""
    input:
        metrics=[layout.evaluation(f"normals/{v}.csv") for v in VARIANTS],
        per_image=[layout.evaluation(f"normals/{v}_per_image.csv") for v in VARIANTS],
        checkpoints=[layout.normals_model(v) for v in ("base", "full") if v in VARIANTS],
        sets=normal_set_inputs,
    output:
        html=report(
            layout.evaluation("normals.html"),
            caption="../report/normals_tables.rst",
            category="Normals",
            labels={"table": "angular errors, with paired differences to base"},
        ),
        markdown=layout.evaluation("normals.md"),
        figure=report(
            layout.report("normals.png"),
            caption="../report/normals.rst",
            category="Normals",
            labels={"figure": "base vs full"},
        ),
    log:
        "logs/normals_report/normals.log",
    benchmark:
        "benchmarks/normals_report/normals.tsv"
    params:
        code=code_hash("normals_report"),
        sets=NORMAL_SETS,
        figure_set=NORMALS_FIGURE_SET,
        normals=NORMALS,
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    script:
        "../scripts/normals_report.py"
