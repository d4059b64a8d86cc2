"""Benchmark of the scan simulator (run by hand; prints figures, asserts nothing on time).

1. The demo default: 6 identities, 3 with 5 posed expressions, 1024 px, identities in 2
   processes (as Snakemake with --cores 2 would run them).
2. One 4096 px identity with 8 posed expressions, in its own process: wall time and peak RSS.

    .venv/bin/python tests/bench/bench_simulate.py [--out DIR] [--skip-4k] [--model demo|ict]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

DEMO_EXPRESSIONS = ["surprise", "smile", "frown", "squint", "disgust"]
BIG_EXPRESSIONS = ["surprise", "smile", "frown", "squint", "blink", "wink_L", "disgust", "pucker"]


def _model(name):
    if name == "ict":
        from stages.facemodel.ict import load_ict

        return load_ict(os.environ.get("ICT_FACEKIT", "../shared/ict-facekit"), progress=None)
    from stages.facemodel.demo import build_demo_model

    return build_demo_model()


def _job(args):
    model_name, name, index, exprs, size, out = args
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    t0 = time.perf_counter()
    model = _model(model_name)
    simulate_identity(
        model, name, out, seed=0, identity_index=index,
        expressions={e: DEFAULT_POSED_EXPRESSIONS[e] for e in exprs}, texture_size=size,
        progress=lambda *_: None,
    )  # fmt: skip
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return name, time.perf_counter() - t0, rss


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--skip-4k", action="store_true")
    ap.add_argument("--model", default="demo")
    args = ap.parse_args()
    out = args.out or tempfile.mkdtemp(prefix="bench_simulate_")
    from stages.simulate import identity_table

    jobs = [
        (args.model, name, i, DEMO_EXPRESSIONS if has else [], 1024, os.path.join(out, "demo"))
        for i, (name, has) in enumerate(identity_table(6, 3, DEMO_EXPRESSIONS))
    ]
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ctx.Pool(2, maxtasksperchild=1) as pool:
        results = pool.map(_job, jobs, chunksize=1)
    wall = time.perf_counter() - t0
    for name, secs, rss in results:
        print(f"  {name}: {secs:6.1f} s, peak RSS {rss:6.0f} MiB")
    print(f"demo default (6 identities, 3 x 5 expressions, 1024 px, 2 processes): {wall:.1f} s")

    if not args.skip_4k:
        t0 = time.perf_counter()
        with ctx.Pool(1) as pool:
            ((name, secs, rss),) = pool.map(
                _job, [(args.model, "id_big", 0, BIG_EXPRESSIONS, 4096, os.path.join(out, "big"))]
            )
        wall = time.perf_counter() - t0
        print(f"4096 px, 8 expressions: {wall:.1f} s wall ({secs:.1f} s in job), "
              f"peak RSS (ru_maxrss) {rss:.0f} MiB")  # fmt: skip
    du = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(out) for f in fs) / 2**20
    print(f"output {du:.0f} MiB in {out}")
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
