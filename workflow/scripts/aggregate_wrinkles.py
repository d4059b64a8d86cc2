"""Snakemake adapter: aggregate one identity's wrinkle maps (stages.wrinkles.run_aggregate)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.wrinkles import (  # noqa: E402
    TENSION_LISTING,
    AggregateFiles,
    AggregateSettings,
    mapped_expressions,
    run_aggregate,
    tension_map_paths,
    wrinkle_map_paths,
)

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    identity = sm.wildcards.identity
    # an expression the quality gate flagged (registration.on_fail: warn) has no tension map
    listing = os.path.join(sm.input.tension_maps, TENSION_LISTING)
    expressions = mapped_expressions(listing, sm.params.expressions)
    tiles = sorted(sm.params.clean_albedo)
    cleaned = {k: {e: sm.params.cleaned[k][e] for e in expressions} for k in sm.params.cleaned}
    wr = sm.params.wrinkles
    files = AggregateFiles(
        tension_map_paths(sm.input.tension_maps, expressions, tiles),
        cleaned["albedo"],
        cleaned["displacement"],
        sm.params.clean_albedo,
        sm.params.clean_displacement,
        wrinkle_map_paths(os.path.dirname(sm.output.manifest), tiles),
        sm.output.manifest,
        sm.output.preview,
    )
    settings = AggregateSettings(
        temperature=wr["temperature"],
        identity=identity,
        tension_params=sm.params.tension,
        block_rows=wr["block_rows"],
        threads=sm.threads,
        preview_size=wr["preview_size"],
    )
    run_aggregate(files, settings, progress=progress)
