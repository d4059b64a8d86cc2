"""The real snakemake CLI on a temporary copy of the workflow."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from tests.conftest import copy_workflow, run_snakemake

TEST_CONFIG = """\
atlas:
  preview_size: 128
scans:
  identities: 3
  expression_identities: 1
  expressions: [smile]
  texture_size: 128
"""


def snakemake(workdir: Path, *args, check=True):
    return run_snakemake(workdir, *args, check=check, timeout=600)


@pytest.fixture
def workdir(tmp_path):
    copy_workflow(tmp_path)
    (tmp_path / "config" / "test.yaml").write_text(TEST_CONFIG)
    return tmp_path


def planned_jobs(output: str) -> dict:
    """Job counts from the 'Job stats' table that a (dry) run prints."""
    jobs = {}
    lines = iter(output.splitlines())
    for line in lines:
        if line.split()[:2] == ["job", "count"]:
            break
    for line in lines:
        parts = line.split()
        if not parts or parts[0] == "total":
            break
        if len(parts) == 2 and parts[1].isdigit():
            jobs[parts[0]] = int(parts[1])
    return jobs


def summary(workdir: Path) -> list:
    out = snakemake(workdir, "--configfile", "config/test.yaml", "--summary").stdout
    return list(csv.DictReader(io.StringIO(out), delimiter="\t"))


def test_dry_run_lists_every_job(workdir):
    from stages.facemodel.demo import EXPRESSION_NAMES

    proc = snakemake(workdir, "-n", "--configfile", "config/test.yaml")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    assert jobs["build_face_model"] == 1
    assert jobs["tension_atlas"] == len(EXPRESSION_NAMES)
    assert jobs["summarize_atlas"] == 1
    assert jobs["simulate_scans"] == 3
    assert jobs["all"] == 1


def test_dag_prints_dot(workdir):
    proc = snakemake(workdir, "--dag", "--configfile", "config/test.yaml")
    assert "digraph" in proc.stdout and "tension_atlas" in proc.stdout


def test_run_one_target_then_edit_a_stage(workdir):
    target = "results/atlas/eyeBlink_L/preview.png"
    snakemake(workdir, target, "--configfile", "config/test.yaml")
    assert (workdir / target).stat().st_size > 0
    assert (workdir / "results/atlas/eyeBlink_L/tension.npz").exists()
    assert (workdir / "results/model/face_model.npz").exists()
    assert not (workdir / "results/atlas/jawOpen/preview.png").exists()

    # nothing to do for the same target
    proc = snakemake(workdir, target, "-n", "--configfile", "config/test.yaml")
    assert "Nothing to be done" in proc.stdout + proc.stderr

    # a bare touch of a stage module reruns nothing (checksums of small inputs)
    (workdir / "stages" / "tension.py").touch()
    proc = snakemake(workdir, target, "-n", "--configfile", "config/test.yaml")
    assert "Nothing to be done" in proc.stdout + proc.stderr

    # editing the tension module reruns the atlas job but not the face model
    with open(workdir / "stages" / "tension.py", "a") as fh:
        fh.write("\n# edited\n")
    proc = snakemake(workdir, target, "-n", "--configfile", "config/test.yaml")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    assert jobs.get("tension_atlas") == 1
    assert "build_face_model" not in jobs

    # editing the face model module reruns both
    with open(workdir / "stages" / "facemodel" / "model.py", "a") as fh:
        fh.write("\n# edited\n")
    proc = snakemake(workdir, target, "-n", "--configfile", "config/test.yaml")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    assert jobs.get("build_face_model") == 1 and jobs.get("tension_atlas") == 1


def test_summary_is_a_tsv_plan(workdir):
    rows = summary(workdir)
    outputs = {r["output_file"]: r for r in rows}
    assert "results/model/face_model.npz" in outputs
    assert outputs["results/atlas/stats.csv"]["rule"] == "summarize_atlas"


@pytest.mark.parametrize(
    "config, message",
    [
        ("tension:\n  strenght: 2\n", "strenght"),
        ("model:\n  source: blender\n", "blender"),
        ("tension:\n  compression_iterations: 1.5\n", "compression_iterations"),
        ("model:\n  expressions: [eyeBlink_L, notAShape]\n", "notAShape"),
        ("atlas:\n  preview_size: 300\n", "300"),
    ],
)
def test_config_errors_are_clear(workdir, config, message):
    (workdir / "config" / "bad.yaml").write_text(config)
    proc = snakemake(workdir, "-n", "--configfile", "config/bad.yaml", check=False)
    assert proc.returncode != 0
    assert message in proc.stdout + proc.stderr
    assert not (workdir / "results").exists()


@pytest.mark.ict
def test_ict_config_runs_one_atlas_target(workdir, ict_path):
    (workdir / "config" / "ict_test.yaml").write_text(
        f"model:\n  source: ict\n  path: {ict_path}\natlas:\n  preview_size: 128\n"
    )
    proc = snakemake(workdir, "-n", "--configfile", "config/ict.yaml", "config/ict_test.yaml")
    assert planned_jobs(proc.stdout + proc.stderr)["tension_atlas"] == 53
    target = "results/atlas/browInnerUp_L/stats.json"
    snakemake(workdir, target, "--configfile", "config/ict.yaml", "config/ict_test.yaml")
    import json

    stats = json.loads((workdir / target).read_text())
    assert stats["hockey_max_compression"] > 0.05
    assert not (workdir / "results" / "model" / "FaceXModel").exists()  # read in place


def test_same_outputs_at_any_core_count(tmp_path):
    """The same config gives byte-identical scan libraries with 1 and 2 cores."""
    import hashlib

    digests = []
    for cores in ("1", "2"):
        work = copy_workflow(tmp_path / f"cores{cores}")
        (work / "config" / "test.yaml").write_text(TEST_CONFIG)
        run_snakemake(
            work, "results/scans/id000", "results/scans/id001",
            "--configfile", "config/test.yaml", cores=cores,
        )  # fmt: skip
        files = sorted(p for p in (work / "results" / "scans").rglob("*") if p.is_file())
        digests.append(
            {str(p.relative_to(work)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
        )
    assert len(digests[0]) > 20
    assert digests[0] == digests[1]


def planned_outputs(output: str) -> list:
    """The ``output:`` lines of the jobs a dry run plans."""
    return [
        line.split("output:", 1)[1].strip() for line in output.splitlines() if "output:" in line
    ]


def test_forcerun_one_identity_reruns_only_that_identity(workdir):
    targets = ["results/scans/id000", "results/scans/id001"]
    snakemake(workdir, *targets, "--configfile", "config/test.yaml")
    proc = snakemake(
        workdir, *targets, "-n", "--configfile", "config/test.yaml", "--forcerun", targets[0]
    )
    out = proc.stdout + proc.stderr
    assert planned_jobs(out)["simulate_scans"] == 1
    assert planned_outputs(out) == ["results/scans/id000"]


def test_ablation_config_plans_both_experiments(workdir):
    """The shipped ablation config validates and plans the landmark and normals experiments."""
    proc = snakemake(workdir, "all", "-n", "--configfile", "config/ablation.yaml")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    assert jobs.get("render_shard") == 6, jobs
    for rule in ("train_landmarks", "train_normals", "render_analog", "normals_report", "report"):
        assert rule in jobs, (rule, jobs)
    assert jobs["train_landmarks"] == jobs["train_normals"] == 4
