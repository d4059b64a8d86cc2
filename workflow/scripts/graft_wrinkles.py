"""Snakemake adapter: graft the chosen source's wrinkles onto one identity (stages.graft)."""

import json
import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.graft import run_graft  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.wrinkles import wrinkle_map_paths  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0]) as progress:
    tiles = list(sm.params.tiles)
    root = sm.params.clean_root
    with open(sm.input.selection) as fh:
        source = json.load(fh)["source"]

    def neutral(identity):
        return {
            kind: {t: os.path.join(root, identity, "neutral", f"{kind}.{t}.exr") for t in tiles}
            for kind in ("albedo", "displacement")
        }

    out_dir = os.path.dirname(sm.output.manifest)
    run_graft(
        sm.wildcards.identity,
        sm.input.selection,
        neutral(sm.wildcards.identity),
        neutral(source),
        wrinkle_map_paths(f"results/wrinkles/{source}", tiles),
        wrinkle_map_paths(out_dir, tiles),
        sm.output.manifest,
        sm.output.preview,
        source_manifest=f"results/wrinkles/{source}/manifest.json",
        progress=progress,
    )
