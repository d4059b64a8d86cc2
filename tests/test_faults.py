"""Faults and selective reruns: the real snakemake CLI on one tiny workflow copy.

Faults: a render shard and a wrinkle aggregation are killed (SIGKILL of the whole snakemake
process group) while they write; the rerun (``--unlock``, then ``--rerun-incomplete``) runs
only the broken jobs, leaves no temporary file behind, and ends with outputs byte-equal to an
uninterrupted run's.

Selective reruns: with everything built, adding an identity or changing one parameter plans
only the jobs that depend on it (``--rerun-triggers`` behaviour).

Temporaries: what the killed render job and Snakemake leave in temporary folders (Blender's
``blender_*``, the renderer's frames, Snakemake's ``snakemake*``) lies in the job's own folder
under ``.snakemake/tmp`` or is labelled with its dead process, and the rerun removes it.

Every test shares one built workflow copy (the session's, shared with tests/test_heal.py); each
test brings it back to "everything built" before it returns, so the tests do not depend on
their order.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import TINY, run_snakemake
from tests.test_workflow import planned_jobs, planned_outputs

CONFIG = TINY
WRINKLE_TARGETS = ("results/wrinkles/id000/manifest.json", "results/wrinkles/id001/manifest.json")

#: Names of temporaries the stages write before renaming into place (stages.io, render shards,
#: simulated identities).
TEMPORARY = re.compile(r"(\.partial|\.old-\d+$|^\.textures-)")


@pytest.fixture(scope="module")
def work(tiny_workflow):
    """The shared tiny workflow copy (tests/conftest.py), built at least up to the wrinkle maps."""
    return tiny_workflow


def build_all(work: Path):
    run_snakemake(work, "all", *CONFIG)


def plan(work: Path, *args, overlay: str | None = None) -> tuple[dict, list]:
    """Job counts and planned outputs of a dry run (``overlay``: YAML layered on the config)."""
    config = CONFIG
    if overlay is not None:
        (work / "config" / "overlay.yaml").write_text(overlay)
        config = (*CONFIG, "config/overlay.yaml")
    proc = run_snakemake(work, *args, "-n", *config)
    out = proc.stdout + proc.stderr
    return planned_jobs(out), planned_outputs(out)


def digests(work: Path, folder: str) -> dict:
    files = sorted(p for p in (work / folder).rglob("*") if p.is_file())
    return {str(p.relative_to(work)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def temporaries(work: Path) -> list:
    return sorted(
        str(p.relative_to(work)) for p in (work / "results").rglob("*") if TEMPORARY.search(p.name)
    )


def kill_when(work: Path, args, ready, timeout: float = 300.0, env=None):
    """Start snakemake in its own process group, SIGKILL the group once ``ready(log)`` is true.

    ``ready`` gets the run's output so far. Returns (what ``ready`` returned, the run's
    output). Fails if the run ended first. ``env``: variables set for the run.
    """
    log = work / "killed-run.log"
    env = None if env is None else {**os.environ, **env}
    with open(log, "w") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "snakemake", "--cores", "1", *args, *CONFIG],
            cwd=work, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, env=env,
        )  # fmt: skip
        deadline = time.monotonic() + timeout
        hit = None
        try:
            while proc.poll() is None and time.monotonic() < deadline:
                hit = ready(log.read_text())
                if hit:
                    os.killpg(proc.pid, signal.SIGKILL)
                    break
                time.sleep(0.005)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out = log.read_text()
    assert hit, f"the run ended (rc {proc.returncode}) before the kill point:\n{out[-3000:]}"
    assert proc.returncode == -signal.SIGKILL
    return hit, out


def rerun_incomplete(work: Path, *targets, env=None) -> str:
    """What a user does after a crash: remove the stale lock, rerun the incomplete jobs."""
    run_snakemake(work, "--unlock", *CONFIG, env=env)
    proc = run_snakemake(work, *targets, "--rerun-incomplete", *CONFIG, env=env)
    return proc.stdout + proc.stderr


def finished_rules(output: str) -> list:
    return re.findall(r"Finished jobid: \d+ \(Rule: (\w+)\)", output)


# ------------------------------------------------------------------------------------ faults
def test_killed_wrinkle_aggregation_reruns_alone_and_matches(work):
    folder = work / "results" / "wrinkles" / "id000"
    shutil.rmtree(work / "results" / "wrinkles", ignore_errors=True)  # as before the maps
    before_jobs, _ = plan(work, *WRINKLE_TARGETS)
    assert before_jobs == {"aggregate_wrinkles": 1, "graft_wrinkles": 1}

    def writing(_):  # the stage's staged temporaries exist: it is writing the maps
        names = os.listdir(folder) if folder.is_dir() else []
        return [n for n in names if ".partial" in n]

    partials, out = kill_when(work, WRINKLE_TARGETS, writing)
    assert "aggregate_wrinkles" not in finished_rules(out)
    # mid-write: temporaries exist, no map under its final name (nothing to trust)
    assert partials and all(n.startswith(".") for n in partials)
    assert [n for n in os.listdir(folder) if not n.startswith(".")] == []

    # only the broken job (and the graft waiting on it) is planned; nothing upstream
    after_jobs, outputs = plan(work, *WRINKLE_TARGETS, "--rerun-incomplete")
    assert after_jobs == before_jobs
    assert any("results/wrinkles/id000/manifest.json" in o for o in outputs)

    out = rerun_incomplete(work, *WRINKLE_TARGETS)
    assert sorted(finished_rules(out)) == ["aggregate_wrinkles", "graft_wrinkles"]
    assert temporaries(work) == []  # the killed writer's temporaries were removed
    interrupted = digests(work, "results/wrinkles")
    assert len(interrupted) == 12  # 2 identities x (4 maps, manifest, preview)

    # an uninterrupted run of the same jobs writes the same bytes
    run_snakemake(work, *WRINKLE_TARGETS, "--forcerun", "aggregate_wrinkles", *CONFIG)
    assert digests(work, "results/wrinkles") == interrupted
    build_all(work)


def test_killed_render_shard_reruns_alone_and_matches(work, tmp_path):
    build_all(work)
    renders = work / "results" / "renders"
    variants = ("base", "full")

    def second_shard_writing(log):  # one shard finished, the other has written an image
        if finished_rules(log).count("render_shard") != 1:
            return None
        done = [s for s in ("1-of-2", "2-of-2") if (renders / "full" / s).is_dir()]
        images = list((renders / "full").glob(".*-of-2.partial-*/*.png"))
        return len(done) == 1 and images and {"done": done[0], "image": images[0]}

    # rerender every shard (one at a time); kill the second mid-shard. The system's temporary
    # folder is one of the test's own, to see what the killed processes leave there.
    system_tmp = {"TMPDIR": str(tmp_path)}
    hit, out = kill_when(
        work, ("all", "--forcerun", "render_shard"), second_shard_writing, env=system_tmp
    )
    done, killed = hit["done"], ({"1-of-2", "2-of-2"} - {hit["done"]}).pop()
    assert finished_rules(out) == ["render_shard"]
    # the killed shard has temporaries but no final folder in any variant
    assert temporaries(work)
    assert not any((renders / v / killed).exists() for v in variants)
    # Blender's and the renderer's temporaries are in the killed job's own folder; the
    # system's holds only Snakemake's, labelled with its (dead) process
    left = sorted(p.name[:7] for p in (work / ".snakemake" / "tmp").glob("render_shard/*/*"))
    assert left == ["blender", "render-"], left
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith("snakemake")] == []
    assert all((p / "tension-wrinkles-owner.json").exists() for p in tmp_path.iterdir())

    jobs, outputs = plan(work, "all", "--rerun-incomplete")
    assert jobs == {"render_shard": 1, "all": 1}
    assert outputs == [", ".join(f"results/renders/{v}/{killed}" for v in variants)]

    out = rerun_incomplete(work, "all", env=system_tmp)
    assert finished_rules(out).count("render_shard") == 1
    assert temporaries(work) == []
    assert "heal: removed " in out and "temporary file(s) or folder(s) that killed runs left" in out
    assert list(tmp_path.iterdir()) == []  # the dead run's folder removed, the rerun's cleaned
    assert list((work / ".snakemake" / "tmp").glob("*/*/*")) == []
    interrupted = digests(work, "results/renders")
    assert len(interrupted) > 40 and all(
        any(k.startswith(f"results/renders/{v}/{s}/") for k in interrupted)
        for v in variants
        for s in (done, killed)
    )
    run_snakemake(work, "all", "--forcerun", "render_shard", *CONFIG)  # uninterrupted
    assert digests(work, "results/renders") == interrupted


def test_stale_temporaries_are_removed_by_the_next_write(tmp_path):
    """What SIGKILL leaves (no cleanup ran) is removed by the next write of the same file."""
    from stages.imageio import write_image
    from stages.io import partial_path, remove_stale_partials

    target = tmp_path / "albedo.exr"
    stale = partial_path(target)
    other = partial_path(tmp_path / "albedo.1001.exr")  # another file's temporary: kept
    nested = partial_path(stale)  # a staged temporary written through atomic_path
    Path(stale).write_bytes(b"half")
    Path(nested).write_bytes(b"half")
    assert Path(stale).name.startswith(".albedo.") and stale.endswith(".partial.exr")
    assert Path(nested).name.startswith("..albedo.")
    write_image(target, [[[0.5, 0.5, 0.5]]])
    assert not os.path.exists(stale) and not os.path.exists(nested)
    assert os.path.exists(other) and target.exists()
    assert remove_stale_partials(tmp_path / "albedo.1001.exr") == [Path(other).name]


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    """mkstemp makes private (0600) files; an output gets the mode of any new file (umask)."""
    from stages.io import write_text

    umask = os.umask(0o022)
    os.umask(umask)
    assert umask & 0o044 == 0, "the test needs a umask that lets group/others read"
    write_text(tmp_path / "a.txt", "x")
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o666 & ~umask


def test_stale_render_folders_are_removed(tmp_path):
    from stages.render.resume import remove_stale_partials

    stale = [
        tmp_path / "full" / ".1-of-2.partial-123",
        tmp_path / "full" / "1-of-2.old-9",
        tmp_path / ".textures-1-of-2-77",
    ]
    kept = [tmp_path / "full" / ".11-of-20.partial-5", tmp_path / "full" / "1-of-2"]
    for d in stale + kept:
        d.mkdir(parents=True)
    removed = remove_stale_partials(tmp_path, "1-of-2", ["full", "base"])
    assert sorted(removed) == sorted(map(str, stale))
    assert all(d.exists() for d in kept) and not any(d.exists() for d in stale)


# --------------------------------------------------------------------------- selective reruns
def test_adding_an_identity_runs_only_its_jobs_and_the_renders(work):
    build_all(work)
    assert "Nothing to be done" in run_snakemake(work, "all", "-n", *CONFIG).stdout
    jobs, outputs = plan(work, "all", overlay="scans:\n  identities: 3\n")
    # the new identity id002 (no expression scans: grafted), the renders whose texture pool
    # is the identity list and the registration QA table of every scan; no job of id000 or
    # id001, no model, atlas or masks
    assert jobs == {
        "simulate_scans": 1,
        "register_scan": 1,
        "registration_qa": 1,
        "repair_neutral": 1,
        "select_graft_source": 1,
        "graft_wrinkles": 1,
        "list_render_pool": 1,
        "render_shard": 2,
        "all": 1,
    }
    per_identity = [o for o in outputs if "results/renders/" not in o and "registration." not in o]
    assert per_identity and all("id002" in o for o in per_identity)


@pytest.mark.parametrize(
    "override, expected",
    [
        # the aggregation reads the temperature; the graft of id001 and the renders read maps
        (
            "wrinkles:\n  temperature: 0.1\n",
            {
                "aggregate_wrinkles": 1,
                "graft_wrinkles": 1,
                "list_render_pool": 1,
                "render_shard": 2,
                "all": 1,
            },
        ),
        ("render:\n  resolution: 32\n  samples: 2\n", {"render_shard": 2, "all": 1}),
    ],
    ids=["wrinkles.temperature", "render.samples"],
)
def test_changing_one_parameter_reruns_only_dependent_jobs(work, override, expected):
    build_all(work)
    jobs, _ = plan(work, "all", overlay=override)
    assert jobs == expected
    # with params left out of the rerun triggers, the same change plans nothing
    proc = run_snakemake(
        work, "all", "-n", "--rerun-triggers", "mtime", "input", *CONFIG, "config/overlay.yaml"
    )
    assert "Nothing to be done" in proc.stdout + proc.stderr
