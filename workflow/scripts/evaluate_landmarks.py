"""Snakemake adapter: one landmark model (a variant's CNN, or dlib) on every test set."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.evaluate.evaluate import evaluate_model, write_results

    checkpoint = sm.input.checkpoint if len(sm.input.checkpoint) else None
    rows, errors = evaluate_model(
        sm.wildcards.model,
        checkpoint if checkpoint is None else str(checkpoint),
        dict(sm.params.sets),
        arch=dict(sm.params.arch),
        closed_aperture=float(sm.params.closed_eye_aperture),
        threads=int(sm.params.threads),
        progress=progress,
    )
    write_results(rows, errors, sm.output.metrics, sm.output.errors)
