"""Snakemake adapter: the real-analog test set (stages.render.analog.render_analog)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

import stages.render.blender  # noqa: E402, F401, I001 - bpy first, before pymeshlab can load
from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.render.analog import render_analog

    config = dict(sm.params.render)
    config["threads"] = config.get("threads") or sm.threads
    if not config.get("tension"):  # render.tension left empty: the tension section
        config["tension"] = dict(sm.params.tension)
    result = render_analog(
        os.path.dirname(sm.input.scans[0]),
        sm.input.model,
        sm.output[0],
        views=int(sm.params.views),
        other_views=int(sm.params.other_views),
        identities=list(sm.params.identities),
        seed=int(sm.params.seed),
        config=config,
        progress=progress,
    )
    progress(f"real-analog set: {result['images']} images: {result['eye_states']}")
