"""Snakemake adapter: choose the graft source of one identity (stages.graft.run_select_source)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.graft import run_select_source  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.pool import read_candidates  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    tiles = list(sm.params.tiles)
    run_select_source(
        sm.wildcards.identity,
        sm.params.target_albedo,
        read_candidates(sm.input.candidates),
        dict(zip(tiles, sm.input.coarse, strict=True)),
        sm.output[0],
        k=sm.params.k,
        seed=sm.params.seed,
        progress=progress,
    )
