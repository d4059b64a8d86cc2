"""Snakemake adapter: the fidelity table and figures (stages.evaluate.fidelity)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.evaluate.fidelity import fidelity_figure, score_folder, write_table  # noqa: E402
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    rows = []
    for (framing, identity), folder, figure in zip(
        sm.params.folders, sm.input, sm.output.figures, strict=True
    ):
        rows += score_folder(folder, identity, framing=framing)
        fidelity_figure(folder, figure)
        progress(f"fidelity {framing}/{identity}: figure -> {figure}")
    write_table(rows, sm.output.table)
    progress(f"fidelity: {len(rows)} rows -> {sm.output.table}")
