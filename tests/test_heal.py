"""Intermediates that heal: a damaged pipeline output is found when the workflow loads, made again.

First the output records (stages.records) and the load-time healing (stages.heal) on small
files. Then the real snakemake CLI on the tiny workflow copy that tests/test_faults.py also
uses (tests/conftest.py): a truncated wrinkle map, a wrinkle map damaged without a change of
size or time (found by the graft that reads it), and a truncated render inside a shard. Each
ends with ``results/`` byte-equal to what it was before the damage.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from stages import heal, records
from stages.errors import InputError
from tests.conftest import TINY, run_snakemake
from tests.test_faults import digests, finished_rules

HOUR_NS = 3600 * 10**9


@pytest.fixture
def here(tmp_path, monkeypatch):
    """``tmp_path`` as the working directory (records live in ``.snakemake/records``)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def make_outputs() -> list:
    """``out/a.bin`` and the folder ``out/d`` with ``x.bin`` and ``y.bin``."""
    os.makedirs("out/d")
    Path("out/a.bin").write_bytes(b"a" * 100)
    Path("out/d/x.bin").write_bytes(b"x" * 50)
    Path("out/d/y.bin").write_bytes(b"y" * 50)
    Path("out/d/.snakemake_timestamp").write_bytes(b"")  # Snakemake's, not the job's
    return ["out/a.bin", "out/d"]


def later(path, ns: int) -> None:
    """Move a file's modification time ``ns`` later."""
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + ns))


def states(record) -> dict:
    damaged, touched = records.damaged_entries(record)
    return {
        **{e.path: f"damaged: {detail}" for e, detail in damaged},
        **{e.path: "touched" for e, _ in touched},
    }


# ------------------------------------------------------------------------------ records
def test_a_record_lists_every_file_and_tells_what_changed(here):
    outputs = make_outputs()
    path = records.write_record("make_a", outputs, {"id": "x"})
    assert path == os.path.join(".snakemake", "records", "make_a", "id=x.json")
    record = records.read_record(path)
    assert record.rule == "make_a" and record.wildcards == {"id": "x"}
    assert [(e.path, e.size) for e in record.entries] == [
        ("out/a.bin", 100),
        ("out/d/x.bin", 50),
        ("out/d/y.bin", 50),
    ]
    assert states(record) == {}

    Path("out/a.bin").write_bytes(b"a" * 40)  # truncated
    Path("out/d/x.bin").write_bytes(b"X" * 50)  # same size, other bytes, a later time
    later("out/d/x.bin", HOUR_NS)
    later("out/d/y.bin", HOUR_NS)  # touched: same bytes
    assert states(record) == {
        "out/a.bin": "damaged: 40 bytes, 100 written",
        "out/d/x.bin": "damaged: same size, other bytes than written (sha256)",
        "out/d/y.bin": "touched",
    }
    os.remove("out/d/y.bin")
    assert states(record)["out/d/y.bin"] == "damaged: missing from its folder"
    os.remove("out/a.bin")  # a missing declared file is Snakemake's to make again
    assert "out/a.bin" not in states(record)


def test_a_file_touched_soon_after_its_record_is_not_hashed(here, monkeypatch):
    """Snakemake touches a job's outputs once it sees the job finish, after the record."""
    outputs = make_outputs()
    record = records.read_record(records.write_record("make_a", outputs, {}))
    Path("out/a.bin").write_bytes(b"b" * 100)  # same size, other bytes, within the grace
    assert states(record) == {"out/a.bin": "touched"}
    monkeypatch.setattr(records, "TOUCH_GRACE_NS", 0)
    assert states(record) == {"out/a.bin": "damaged: same size, other bytes than written (sha256)"}


def test_healing_removes_damaged_outputs_and_a_dry_run_changes_nothing(here):
    outputs = make_outputs()
    records.write_record("make_a", outputs, {"id": "x"})
    Path("out/a.bin").write_bytes(b"a" * 40)
    Path("out/d/x.bin").write_bytes(b"x" * 10)

    for mode in ("dry-run", "locked"):
        lines, healed, rules = heal.heal_outputs(mode)
        assert rules == ["make_a"] and healed == []
        assert lines[0].startswith("out/a.bin: damaged since rule make_a wrote it (40 bytes, 100")
        assert os.path.exists("out/a.bin") and os.path.exists("out/d/y.bin")
    assert (
        "a run without --dry-run removes it and reruns rule make_a"
        in heal.heal_outputs("dry-run")[0][0]
    )

    lines, healed, _ = heal.heal_outputs("act")
    assert lines == [
        "out/a.bin: damaged since rule make_a wrote it (40 bytes, 100 written): removed, rule "
        "make_a makes it again",
        "out/d/x.bin: damaged since rule make_a wrote it (10 bytes, 50 written): removed, rule "
        "make_a makes it again",
    ]
    assert healed == [heal.Healed(o, "make_a", {"id": "x"}) for o in outputs]
    assert not os.path.exists("out/a.bin") and not os.path.exists("out/d")  # folder: whole
    assert heal.heal_outputs("act") == ([], [], [])


def test_a_dry_run_does_not_remove_temporaries_and_a_locked_directory_keeps_outputs(
    here, monkeypatch
):
    (here / "system-tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(here / "system-tmp"))
    outputs = make_outputs()
    records.write_record("make_a", outputs, {})
    Path("out/a.bin").write_bytes(b"")
    os.makedirs(".snakemake/tmp/make_a/job/blender_x")
    lines, _ = heal.heal_workflow(dry_run=True)
    assert lines[-1].startswith("1 damaged file(s): a run without --dry-run reruns rule(s) make_a")
    assert os.path.isdir(".snakemake/tmp/make_a/job/blender_x")
    os.makedirs(".snakemake/locks")
    Path(".snakemake/locks/0.input.lock").write_text("")
    lines, healed = heal.heal_workflow(dry_run=False)
    assert "left in place while the working directory is locked" in lines[0] and healed == []
    assert os.path.exists("out/a.bin") and os.path.isdir(".snakemake/tmp/make_a/job")
    os.remove(".snakemake/locks/0.input.lock")
    lines, healed = heal.heal_workflow(dry_run=False)
    assert lines[-1] == "removed 1 temporary file(s) or folder(s) that killed runs left"
    assert not os.path.exists("out/a.bin") and not os.path.exists(".snakemake/tmp/make_a/job")


def test_a_salvage_job_has_its_folders_moved_aside_for_the_same_inputs(here):
    os.makedirs("r/base/1-of-2")
    os.makedirs("r/full/1-of-2")
    for v in ("base", "full"):
        Path(f"r/{v}/1-of-2/000000.png").write_bytes(v.encode() * 10)
    outputs = ["r/base/1-of-2", "r/full/1-of-2"]
    wildcards = {"scatteritem": "1-of-2"}
    records.write_record("render", outputs, wildcards, salvage=True, fingerprint="f1")
    Path("r/full/1-of-2/000000.png").write_bytes(b"")

    lines, healed, _ = heal.heal_outputs("act")
    assert "its job's folders were moved aside" in lines[0] and len(healed) == 2
    assert sorted(os.listdir("r/base")) == [".1-of-2.salvage"]  # the intact variant too
    found = records.salvaged("render", wildcards, outputs, "f1")
    sha_base = records.sha256("r/base/.1-of-2.salvage/000000.png")
    written_full = hashlib.sha256(b"full" * 10).hexdigest()  # as written, not as damaged
    assert found == {
        "r/base/1-of-2": ("r/base/.1-of-2.salvage", {"000000.png": sha_base}),
        "r/full/1-of-2": ("r/full/.1-of-2.salvage", {"000000.png": written_full}),
    }
    # other inputs or parameters: the moved folders are not reused, and removed
    assert records.salvaged("render", wildcards, outputs, "f2") == {}
    assert os.listdir("r/base") == [] and os.listdir("r/full") == []


def test_a_failed_job_names_its_damaged_input_and_the_rule_that_made_it(here, capsys):
    from stages.logs import stage_run

    class Job:  # what stage_run reads of a script's ``snakemake`` object
        def __init__(self, rule, inputs, outputs, wildcards):
            self.rule, self.input, self.output, self.wildcards = rule, inputs, outputs, wildcards

    Path("map.exr").write_bytes(b"m" * 64)
    with stage_run(None, job=Job("make_map", [], ["map.exr"], {"identity": "a"})):
        pass  # the producer succeeds: its record is written
    record_path = records.record_path("make_map", {"identity": "a"})
    assert records.read_record(record_path).entries[0].size == 64

    st = os.stat("map.exr")  # damage that keeps the size and the time
    Path("map.exr").write_bytes(b"\0" * 64)
    os.utime("map.exr", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert states(records.read_record(record_path)) == {}

    consumer = Job("graft", ["map.exr"], ["out.exr"], {"identity": "b"})
    with pytest.raises(SystemExit), stage_run(None, job=consumer):
        raise InputError("cannot read image: bad EXR", "map.exr")
    err = capsys.readouterr().err
    assert (
        "error: map.exr: cannot read image: bad EXR; the file is damaged since rule make_map "
        "wrote it (same size, other bytes than written (sha256)): run the workflow again "
        "(snakemake all): it removes the damaged file(s) and reruns rule make_map"
    ) in err
    assert not os.path.exists(records.record_path("graft", {"identity": "b"}))
    # marked: the next load-time check hashes it
    assert list(states(records.read_record(record_path))) == ["map.exr"]

    unrelated = Job("other", ["other.exr"], [], {})  # not a pipeline file: as before
    with pytest.raises(SystemExit), stage_run(None, job=unrelated):
        raise InputError("not what I expected", "other.exr")
    assert capsys.readouterr().err.rstrip().endswith("error: other.exr: not what I expected")


def test_temporaries_of_dead_processes_are_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    for name, pid in (("snakemakeAAAAAAAA", int(dead.stdout)), ("snakemakeBBBBBBBB", os.getpid())):
        (tmp_path / name).mkdir()
        heal.claim(tmp_path / name)
        label = json.loads((tmp_path / name / heal.OWNER).read_text())
        (tmp_path / name / heal.OWNER).write_text(json.dumps({**label, "pid": pid}))
    (tmp_path / "snakemakeCCCCCCCC").mkdir()  # not labelled: another program's
    assert heal.remove_dead(tmp_path) == [str(tmp_path / "snakemakeAAAAAAAA")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snakemakeBBBBBBBB", "snakemakeCCCCCCCC"]


def test_a_shard_reuses_only_its_intact_images(tmp_path):
    from stages.render.outputs import IMAGE_SUFFIXES
    from stages.render.resume import reuse_intact

    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir()
    new.mkdir()
    for stem in ("000000", "000001"):
        for suffix in IMAGE_SUFFIXES.values():
            (old / f"{stem}{suffix}").write_bytes(f"{stem}{suffix}".encode())
    written = {p.name: records.sha256(p) for p in old.iterdir()}
    (old / "000001_seg.png").write_bytes(b"cut")
    kept = reuse_intact({"full": (str(old), written)}, {"full": str(new)}, ["000000", "000001"])
    assert kept == {"full": {"000000"}}
    assert sorted(p.name for p in new.iterdir()) == sorted(
        f"000000{s}" for s in IMAGE_SUFFIXES.values()
    )


# ------------------------------------------------------------------------- the workflow
@pytest.fixture
def built(tiny_workflow) -> Path:
    """The shared tiny workflow copy, fully built."""
    run_snakemake(tiny_workflow, "all", *TINY)
    return tiny_workflow


def output(proc) -> str:
    return proc.stdout + proc.stderr


def test_a_truncated_wrinkle_map_is_made_again(built):
    before = digests(built, "results")
    rel = "results/wrinkles/id000/compressed_albedo.1001.exr"
    size = (built / rel).stat().st_size
    os.truncate(built / rel, size // 3)
    damaged = f"heal: {rel}: damaged since rule aggregate_wrinkles wrote it ({size // 3} bytes"

    dry = output(run_snakemake(built, "all", "-n", *TINY))
    assert damaged in dry
    assert "a run without --dry-run removes it and reruns rule aggregate_wrinkles" in dry
    assert (built / rel).stat().st_size == size // 3  # a dry run changes nothing

    out = output(run_snakemake(built, "all", *TINY))
    assert damaged in out and "removed, rule aggregate_wrinkles makes it again" in out
    assert "aggregate_wrinkles" in finished_rules(out)
    assert digests(built, "results") == before


@pytest.mark.parametrize("options", [("--summary",), ("--dag",), ("--lint",)],
                         ids=["summary", "dag", "lint"])  # fmt: skip
def test_read_only_runs_never_remove_a_damaged_output(built, options):
    """``--summary``, ``--dag`` and ``--lint`` look, never heal (a dry run: the test above)."""
    rel = "results/wrinkles/id000/compressed_albedo.1001.exr"
    data = (built / rel).read_bytes()
    st = (built / rel).stat()
    try:
        os.truncate(built / rel, len(data) // 3)
        run_snakemake(built, "all", *TINY, *options, check=False)
        assert (built / rel).exists(), f"{' '.join(options)} removed {rel}"
        assert (built / rel).stat().st_size == len(data) // 3
    finally:
        (built / rel).write_bytes(data)
        os.utime(built / rel, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_a_damaged_map_read_by_the_graft_names_the_file_and_its_rule(built):
    before = digests(built, "results")
    rel = "results/wrinkles/id000/expanded_albedo.1001.exr"
    st = (built / rel).stat()  # zero the file's second half, keep its size and time
    data = bytearray((built / rel).read_bytes())
    data[len(data) // 2 :] = bytes(len(data) - len(data) // 2)
    (built / rel).write_bytes(bytes(data))
    os.utime(built / rel, ns=(st.st_atime_ns, st.st_mtime_ns))

    # the load-time check trusts the recorded size and time; the graft reads the file
    proc = run_snakemake(
        built, "results/wrinkles/id001/manifest.json", "--forcerun", "graft_wrinkles", *TINY,
        check=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert f"error: {rel}: cannot read image" in output(proc)
    assert "the file is damaged since rule aggregate_wrinkles wrote it" in output(proc)

    out = output(run_snakemake(built, "all", *TINY))  # the next run makes it again
    assert f"heal: {rel}: damaged since rule aggregate_wrinkles wrote it (same size" in out
    assert digests(built, "results") == before


def test_a_truncated_render_is_rendered_again_alone(built):
    before = digests(built, "results")
    rel = "results/renders/full/2-of-2/000003.png"
    os.truncate(built / rel, 100)

    out = output(run_snakemake(built, "all", *TINY))
    assert f"heal: {rel}: damaged since rule render_shard wrote it (100 bytes" in out
    assert sorted(finished_rules(out)) == ["all", "render_shard"]
    log = (built / "logs" / "render_shard" / "2-of-2.log").read_text()
    assert "3 of 4 renders kept from the earlier render" in log
    assert log.count(": image ") == 1 and "image 2/2 full (index 3," in log
    assert digests(built, "results") == before
    assert list((built / "results" / "renders").glob("*/.*.salvage")) == []
