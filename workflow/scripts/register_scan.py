"""Snakemake adapter: register one raw scan to the face model (stages.register.run_register)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.register import RegistrationOutputs, run_register  # noqa: E402

sm = snakemake  # noqa: F821
neutral = sm.input.neutral  # one path for expression scans, an empty list for the neutral
neutral = neutral if isinstance(neutral, str) else (neutral[0] if neutral else None)
with stage_run(sm.log[0], job=sm) as progress:
    run_register(
        sm.input.model,
        sm.params.scan_dir,
        RegistrationOutputs(
            sm.output.npz,
            os.path.dirname(sm.output.albedo[0]),
            sm.output.report,
            sm.output.preview,
        ),
        neutral_npz=neutral,
        texture_size=sm.params.texture_size,
        params=sm.params.params,
        gate=dict(sm.params.gate),
        on_fail=sm.params.on_fail,
        progress=progress,
    )
