"""Snakemake adapter: train the normals U-Net on one variant's training shards."""

import json
import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.evaluate.normals import train_normals
    from stages.io import write_text

    cfg = {k: v for k, v in dict(sm.params.normals).items() if k != "enabled"}
    summary = train_normals(
        list(sm.input.shards), sm.output.model, cfg, seed=int(sm.params.seed), progress=progress
    )
    summary["variant"] = sm.wildcards.variant
    summary["shards"] = [os.path.basename(p) for p in sm.input.shards]
    write_text(sm.output.summary, json.dumps(summary, indent=1))
