"""Snakemake adapter: build the face model (stages.facemodel.run)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.facemodel import run  # noqa: E402
from stages.logs import stage_run  # noqa: E402

with stage_run(snakemake.log[0], job=snakemake) as progress:  # noqa: F821
    run(snakemake.output[0], snakemake.params.model, progress=progress)  # noqa: F821
