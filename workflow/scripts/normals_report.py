"""Snakemake adapter: the normals tables (paired differences to base) and the figure."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.evaluate.normals_bound import wrinkle_signal
    from stages.report.normals import write_normals_figure, write_normals_tables

    cfg = {k: v for k, v in dict(sm.params.normals).items() if k != "enabled"}
    sets = {k: list(v) for k, v in dict(sm.params.sets).items()}
    checkpoints = dict(zip(("base", "full"), list(sm.input.checkpoints), strict=True))
    signal = None
    if {"renders_base", "renders_full"} <= set(sets):  # paired held-out renders
        signal = wrinkle_signal(
            sets["renders_base"], sets["renders_full"], checkpoints["base"], cfg
        )["sentence"]
    write_normals_tables(
        list(sm.input.metrics), list(sm.input.per_image), sm.output.html, sm.output.markdown,
        progress=progress, signal=signal,
    )  # fmt: skip
    write_normals_figure(
        checkpoints, sets[sm.params.figure_set], cfg, sm.output.figure, progress=progress
    )
