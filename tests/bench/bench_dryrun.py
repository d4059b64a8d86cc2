"""Benchmark: the dry run (DAG build) at the paper's scale, and as the identities grow.

Run by hand (not part of the test suite); prints the figures:

    .venv/bin/python tests/bench/bench_dryrun.py [--configfile config/paper.yaml]
        [--shards N] [--repeat 1] [--profile] [--reference PATH] [--identities N ...]

Copies the workflow into a temporary folder (no ``results/`` there: nothing to read), runs
``snakemake -n --cores 2 all --configfile <config>`` in a subprocess and prints its wall time,
peak resident memory (``ru_maxrss`` of the child) and the planned job counts. ``--shards``
overrides the render shard count (``--set-scatter render=N``); ``--profile`` writes a cProfile
of the dry run and prints its top entries. ``--reference`` names another checkout of the
repository (``git worktree add ../ref <commit>``): its workflow is timed in the same run,
alternating with this one, and the ratio printed. ``--identities`` times the dry run with
``scans.identities`` set to each count (a quarter of them with expression scans) over the
config, and prints the time per identity.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.conftest import copy_workflow  # noqa: E402
from tests.test_workflow import planned_jobs  # noqa: E402


def dry_run(work: Path, configfile: str, shards: int | None, profile: Path | None) -> dict:
    cmd = [sys.executable]
    if profile is not None:
        cmd += ["-m", "cProfile", "-o", str(profile)]
    cmd += ["-m", "snakemake", "-n", "--cores", "2", "all", "--configfile", *configfile.split()]
    if shards:
        cmd += ["--set-scatter", f"render={shards}"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if proc.returncode != 0:
        raise SystemExit(f"dry run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    jobs = planned_jobs(proc.stdout + proc.stderr)
    # ru_maxrss of children is the largest child so far; report it only when it grew
    return {"seconds": seconds, "maxrss_mb": max(peak, before) / 1024.0, "jobs": jobs}


def _line(label, r) -> str:
    total = sum(r["jobs"].values())
    return f"{label}: {r['seconds']:.1f} s wall, peak RSS {r['maxrss_mb']:.0f} MB, {total} jobs"


def compare(a, tmp: Path) -> None:
    """This workflow against the one of ``a.reference``, alternating, best of ``a.repeat``."""
    works = {
        "this checkout": copy_workflow(tmp / "this"),
        "reference": copy_workflow(tmp / "reference", Path(a.reference).resolve()),
    }
    best = {}
    for i in range(a.repeat):
        for label, work in works.items():
            r = dry_run(work, a.configfile, a.shards, None)
            print(_line(f"{label}, run {i + 1}/{a.repeat}", r), flush=True)
            if label not in best or r["seconds"] < best[label]["seconds"]:
                best[label] = r
    ratio = best["reference"]["seconds"] / best["this checkout"]["seconds"]
    print(
        f"best: this checkout {best['this checkout']['seconds']:.1f} s, reference "
        f"{best['reference']['seconds']:.1f} s: {ratio:.2f}x faster"
    )


def identities(a, tmp: Path) -> None:
    """The dry run as ``scans.identities`` grows (near-linear is the goal)."""
    work = copy_workflow(tmp / "work")
    previous = None
    for n in a.identities:
        overlay = work / "config" / f"identities_{n}.yaml"
        overlay.write_text(
            f"scans:\n  identities: {n}\n  expression_identities: {max(1, n // 4)}\n"
        )
        cmd_config = f"{a.configfile} config/identities_{n}.yaml"
        r = dry_run(work, cmd_config, a.shards, None)
        per = 1000 * r["seconds"] / n
        growth = "" if previous is None else f", {r['seconds'] / previous:.1f}x the previous"
        print(_line(f"{n} identities", r) + f", {per:.1f} ms per identity{growth}", flush=True)
        previous = r["seconds"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", default="config/paper.yaml")
    ap.add_argument("--shards", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--reference", help="another checkout whose workflow is timed alongside")
    ap.add_argument("--identities", type=int, nargs="+", help="scans.identities to time")
    a = ap.parse_args(argv)
    if a.reference or a.identities:
        with tempfile.TemporaryDirectory(prefix="bench-dryrun-") as tmp:
            if a.reference:
                compare(a, Path(tmp))
            if a.identities:
                identities(a, Path(tmp))
        return
    with tempfile.TemporaryDirectory(prefix="bench-dryrun-") as tmp:
        work = copy_workflow(Path(tmp) / "work")
        for i in range(a.repeat):
            prof = Path(tmp) / "dryrun.prof" if a.profile else None
            r = dry_run(work, a.configfile, a.shards, prof)
            total = sum(n for k, n in r["jobs"].items())
            print(
                f"dry run {i + 1}/{a.repeat} ({a.configfile}"
                f"{f', {a.shards} shards' if a.shards else ''}): {r['seconds']:.1f} s wall, "
                f"peak RSS {r['maxrss_mb']:.0f} MB, {total} jobs, {os.cpu_count()} CPUs"
            )
        print("jobs:", ", ".join(f"{k} {n}" for k, n in r["jobs"].items()))
        if a.profile:
            import pstats

            pstats.Stats(str(prof)).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
