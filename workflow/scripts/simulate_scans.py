"""Snakemake adapter: simulate one identity's scans (stages.simulate.simulate_identity)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.facemodel import load  # noqa: E402
from stages.logs import stage_run  # noqa: E402
from stages.simulate import ScanCapture, simulate_identity  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    out = sm.output[0]
    simulate_identity(
        load(sm.input.model),
        os.path.basename(out),
        os.path.dirname(out),
        seed=sm.params.seed,
        identity_index=sm.params.index,
        expressions=sm.params.expressions,
        texture_size=sm.params.texture_size,
        capture=ScanCapture(
            scan_texel_ratio=sm.params.scan_texel_ratio,
            mesh_format=sm.params.mesh_format,
            write_landmarks=sm.params.landmarks,
            subdivisions=sm.params.subdivisions,
        ),
        progress=progress,
    )
