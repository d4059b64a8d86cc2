"""Benchmark: the dry run (DAG build) at the paper's scale.

Run by hand (not part of the test suite); prints the figures:

    .venv/bin/python tests/bench/bench_dryrun.py [--configfile config/paper.yaml]
        [--shards N] [--repeat 1] [--profile]

Copies the workflow into a temporary folder (no ``results/`` there: nothing to read), runs
``snakemake -n --cores 2 all --configfile <config>`` in a subprocess and prints its wall time,
peak resident memory (``ru_maxrss`` of the child) and the planned job counts. ``--shards``
overrides the render shard count (``--set-scatter render=N``); ``--profile`` writes a cProfile
of the dry run and prints its top entries.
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
    cmd += ["-m", "snakemake", "-n", "--cores", "2", "all", "--configfile", configfile]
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", default="config/paper.yaml")
    ap.add_argument("--shards", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args(argv)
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
