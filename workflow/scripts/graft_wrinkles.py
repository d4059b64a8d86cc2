"""Snakemake adapter: graft the chosen source's wrinkles onto one identity (stages.graft)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.graft import GraftFiles, run_graft  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.wrinkles import wrinkle_map_paths  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    tiles = list(sm.params.tiles)

    def per_tile(files):
        return dict(zip(tiles, files, strict=True))

    files = GraftFiles(
        {
            "albedo": per_tile(sm.input.target_albedo),
            "displacement": per_tile(sm.input.target_displacement),
        },
        {
            "albedo": per_tile(sm.input.source_albedo),
            "displacement": per_tile(sm.input.source_displacement),
        },
        wrinkle_map_paths(os.path.dirname(sm.input.source_manifest), tiles),
        wrinkle_map_paths(os.path.dirname(sm.output.manifest), tiles),
        sm.output.manifest,
        sm.output.preview,
        source_manifest=sm.input.source_manifest,
    )
    run_graft(sm.wildcards.identity, sm.input.selection, files, progress=progress)
