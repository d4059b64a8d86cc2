"""Snakemake adapter: tables per test set, CED plots and the figure panels of the report."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.report.run import ReportInputs, preview_figures, write_report

    inputs = ReportInputs(
        metrics=list(sm.input.metrics),
        errors=list(sm.input.errors),
        training=list(sm.input.training),
        sets=list(sm.params.sets),
        skipped=dict(sm.params.skipped),
        previews=preview_figures(list(sm.input.previews), dict(sm.params.previews)),
        split=(list(sm.params.train_items), list(sm.params.test_items)),
    )
    write_report(
        inputs,
        out_tables=os.path.dirname(sm.output.summary),
        out_figures={k: sm.output[k] for k in ("atlas", "wrinkles", "graft", "renders")},
        progress=progress,
    )
