"""Snakemake adapter: one identity's render-space truth (stages.render.fidelity)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

import stages.render.blender  # noqa: E402, F401, I001 - bpy first, before pymeshlab can load
from stages.facemodel import load  # noqa: E402
from stages.facemodel.expressions import novel_expressions  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.pool import read_pool  # noqa: E402
from stages.render.config import resolve_config  # noqa: E402
from stages.render.fidelity import FidelityPlan, render_fidelity_views  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    identity = sm.wildcards.identity
    config = dict(sm.params.render)
    config["threads"] = config.get("threads") or sm.threads
    if not config.get("tension"):  # render.tension left empty: the tension section
        config["tension"] = dict(sm.params.tension)
    novel = novel_expressions(sm.params.seed, sm.params.index)
    plan = FidelityPlan(
        identity,
        sm.input.scans,
        novel=dict(list(novel.items())[: int(sm.params.novel)]),
        seed=int(sm.params.seed),
    )
    rows = render_fidelity_views(
        load(sm.input.model),
        read_pool(sm.input.textures)[identity],
        plan,
        sm.output[0],
        config=resolve_config(config),
        progress=progress,
    )
    progress(
        f"fidelity {sm.wildcards.framing}/{identity}: {len(rows)} expressions rendered -> "
        f"{sm.output[0]}"
    )
