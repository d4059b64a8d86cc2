"""Snakemake adapter: train the landmark CNN on one variant's training shards."""

import json
import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    from stages.evaluate.renders import load_shards
    from stages.evaluate.train import train_landmarks
    from stages.io import write_text

    variant = sm.wildcards.variant
    data = load_shards(list(sm.input.shards), f"renders_{variant}")
    summary = train_landmarks(
        data,
        sm.output.model,
        arch=dict(sm.params.arch),
        train_cfg=dict(sm.params.train),
        seed=int(sm.params.seed),
        progress=progress,
    )
    summary["variant"] = variant
    summary["shards"] = [os.path.basename(p) for p in sm.input.shards]
    write_text(sm.output.summary, json.dumps(summary, indent=1))
