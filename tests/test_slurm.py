"""A small DAG through a real SLURM (sbatch, the slurm executor plugin) equals a local run.

Needs a running cluster: `.ci/slurm-up` (root) starts a single-node one on this machine. The
test skips when sbatch/sinfo/sacct are not usable, and fails instead when REQUIRE_SLURM=1 (set
by .ci/run).
"""

from __future__ import annotations

import getpass
import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import copy_workflow, run_snakemake

#: Two atlas expressions (one `atlas` group job with the summary), one simulated identity.
CONFIG = """\
model:
  expressions: [eyeBlink_L, jawOpen]
atlas:
  preview_size: 128
scans:
  identities: 1
  expression_identities: 0
  expressions: [open]
  posed: {open: {jawOpen: 1.0}}
  texture_size: 128
"""
TARGETS = ["results/atlas/stats.csv", "results/scans/id000"]
#: The sbatch jobs this DAG needs (comments the plugin gives them): the atlas jobs and their
#: summary travel as one group job.
SUBMISSIONS = {
    "rule_build_face_model",
    "rule_atlas_summarize_atlas_tension_atlas",  # the group job: its rules, sorted
    "rule_simulate_scans_wildcards_id000",
}


def slurm_problem() -> str | None:
    """Why the SLURM commands cannot run jobs here (None when they can)."""
    for tool in ("sbatch", "sinfo", "sacct", "squeue"):
        if shutil.which(tool) is None:
            return f"{tool} is not on PATH"
    try:
        sinfo = subprocess.run(
            ["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, timeout=30
        )
        if sinfo.returncode != 0:
            return f"sinfo failed: {sinfo.stderr.strip()}"
        if not set(sinfo.stdout.split()) & {"idle", "mixed", "allocated"}:
            return f"no node is up (sinfo states: {sinfo.stdout.split()})"
        # the plugin polls job states with sacct, so accounting must answer
        sacct = subprocess.run(
            ["sacct", "-X", "-n", "--starttime", "now-1minutes"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        if sacct.returncode != 0:
            return f"sacct failed (job accounting is needed): {sacct.stderr.strip()}"
    except subprocess.TimeoutExpired as exc:
        return f"{exc.cmd[0]} did not answer in 30 s"
    return None


@pytest.fixture(scope="module")
def slurm_cluster():
    problem = slurm_problem()
    if problem:
        if os.environ.get("REQUIRE_SLURM") == "1":
            pytest.fail(f"SLURM is not usable and REQUIRE_SLURM=1: {problem}")
        pytest.skip(f"SLURM is not usable ({problem}); start one with .ci/slurm-up (as root)")


def result_digests(workdir: Path) -> dict:
    """{path: digest} of every result file: bytes, or the arrays of an .npz (whose zip entries
    carry write times)."""
    digests = {}
    for path in sorted((workdir / "results").rglob("*")):
        if not path.is_file():
            continue
        if path.suffix == ".npz":
            with np.load(path) as npz:
                h = hashlib.sha256()
                for name in sorted(npz.files):
                    h.update(name.encode() + npz[name].tobytes() + str(npz[name].dtype).encode())
                digest = "arrays:" + h.hexdigest()
        else:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        digests[str(path.relative_to(workdir))] = digest
    return digests


def sacct_jobs(run_id: str) -> list[dict]:
    """The SLURM jobs of one snakemake run (the plugin names every job by the run id)."""
    out = subprocess.run(
        ["sacct", "-X", "-n", "-P", "--name", run_id, "--starttime", "now-1days",
         "--format", "JobIDRaw,State,Comment,ReqCPUS,ReqMem"],
        capture_output=True, text=True, check=True, timeout=30,
    ).stdout  # fmt: skip
    keys = ["id", "state", "comment", "cpus", "mem"]
    return [dict(zip(keys, line.split("|"), strict=True)) for line in out.splitlines() if line]


def megabytes(size: str) -> float:
    """A SLURM memory size (``2000M``, ``22899``, ``4G``, ``1.5Gn``) in MB."""
    match = re.fullmatch(r"([\d.]+)([KMGT]?)[nc+]?", size.strip())
    assert match, f"not a SLURM memory size: {size!r}"
    return (
        float(match.group(1))
        * {"K": 1 / 1024, "": 1, "M": 1, "G": 1024, "T": 1024**2}[match.group(2)]
    )


@pytest.mark.slow
@pytest.mark.slurm
def test_slurm_run_equals_local_run(tmp_path, slurm_cluster, monkeypatch):
    # the plugin reads $USER (unset in some CI shells) to look up a default account
    monkeypatch.setenv("USER", os.environ.get("USER") or getpass.getuser())
    runs = {}
    for name in ("local", "slurm"):
        work = copy_workflow(tmp_path / name)
        (work / "config" / "slurm_test.yaml").write_text(CONFIG)
        runs[name] = work
    run_snakemake(runs["local"], *TARGETS, "--configfile", "config/slurm_test.yaml")
    proc = run_snakemake(
        runs["slurm"], *TARGETS, "--configfile", "config/slurm_test.yaml",
        "--workflow-profile", "workflow/profiles/slurm", "--slurm-keep-successful-logs",
    )  # fmt: skip
    out = proc.stdout + proc.stderr

    # every job went through sbatch and SLURM ran it to completion
    run_id = re.search(r"SLURM run ID: (\S+)", out).group(1)
    submitted = re.findall(r"has been submitted with SLURM jobid (\d+)", out)
    jobs = sacct_jobs(run_id)
    assert sorted(j["id"] for j in jobs) == sorted(submitted)
    assert {j["comment"] for j in jobs} == SUBMISSIONS, jobs
    assert all(j["state"] == "COMPLETED" for j in jobs), jobs
    # each job asked for its rule's memory (without --mem SLURM gives a job the whole node) and
    # the group job for two CPUs: its two atlas jobs side by side (--cores 2)
    node = subprocess.run(["sinfo", "-h", "-o", "%m"], capture_output=True, text=True, timeout=30)
    assert all(megabytes(j["mem"]) < megabytes(node.stdout.split()[0]) for j in jobs), jobs
    cpus = {j["comment"]: int(j["cpus"]) for j in jobs}
    assert cpus["rule_atlas_summarize_atlas_tension_atlas"] == 2, jobs
    assert cpus["rule_build_face_model"] == 1, jobs
    logs = {p.stem for p in (runs["slurm"] / ".snakemake" / "slurm_logs").rglob("*.log")}
    assert logs == set(submitted)

    # the same files, byte for byte (arrays for .npz)
    local, cluster = result_digests(runs["local"]), result_digests(runs["slurm"])
    assert len(local) > 20
    assert cluster == local
