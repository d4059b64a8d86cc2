"""Snakemake adapter: one variant's normals U-Net on every set with true normals."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.evaluate.normals import evaluate_normals
    from stages.report.normals import write_normal_results

    cfg = {k: v for k, v in dict(sm.params.normals).items() if k != "enabled"}
    sets = {k: list(v) for k, v in dict(sm.params.sets).items()}
    rows, per_image = evaluate_normals(str(sm.input.checkpoint), sets, cfg, progress=progress)
    write_normal_results(
        sm.wildcards.variant, rows, per_image, sm.output.metrics, sm.output.per_image
    )
