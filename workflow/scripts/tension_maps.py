"""Snakemake adapter: UV tension maps of one identity's expressions (stages.wrinkles)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.facemodel import load  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.wrinkles import (  # noqa: E402
    TENSION_LISTING,
    TensionMapSettings,
    run_tension_maps,
    tension_map_paths,
)

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    model = load(sm.input.model)
    identity = sm.wildcards.identity
    expressions = list(sm.params.expressions)
    run_tension_maps(
        model,
        sm.input.neutral,
        dict(zip(expressions, sm.input.expressions, strict=True)),
        tension_map_paths(sm.output[0], expressions, model.skin_tiles),
        TensionMapSettings(
            tension_params=sm.params.tension,
            reference_texture=sm.params.clean_albedo[model.skin_tiles[0]],
            pad=sm.params.pad,
        ),
        listing=os.path.join(sm.output[0], TENSION_LISTING),
        progress=progress,
    )
