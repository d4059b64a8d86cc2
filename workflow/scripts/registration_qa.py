"""Snakemake adapter: the registration QA table (stages.report.registration)."""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(snakemake.scriptdir, "..", "..")))  # noqa: F821

from stages.logs import stage_run  # noqa: E402
from stages.report.registration import write_registration_qa  # noqa: E402

sm = snakemake  # noqa: F821
with stage_run(sm.log[0], job=sm) as progress:
    table = write_registration_qa(list(sm.input.reports), sm.output.csv, sm.output.html)
    flagged = int((table["gate"] != "passed").sum())
    progress(f"registration QA: {len(table)} scans, {flagged} flagged -> {sm.output.html}")
