"""Benchmark: per-stage cost as the work grows (texture size, expressions, images).

Run by hand (not part of the test suite); prints Markdown tables (docs/scaling.md holds one
run's output):

    .venv/bin/python tests/bench/bench_scaling.py [--sizes 1024 2048 4096]
        [--expressions 2 5 10 20] [--images 10] [--shards 10 100 1000] [--skip CASE ...]

Every measurement runs in its own subprocess (peak RSS is its own, ``ru_maxrss``); inputs are
synthetic and written before the timed part. Cases, each one job of the pipeline:

* ``register``: :func:`stages.register.register_scan` of a demo-model scan (about 35k
  vertices) with baking at the texture size (fit and refine do not depend on it);
* ``clean``: :func:`run_fine_mask` once plus :func:`run_clean_textures` of one expression
  (a ``clean_textures`` job per expression: the cost per identity is linear in expressions);
* ``tension_maps``: :func:`stages.wrinkles.tension_maps` of the demo model (one job per
  identity, all its expressions);
* ``aggregate``: :func:`stages.wrinkles.run_aggregate` on EXR files, checksums included (one
  job per identity, all its expressions);
* ``render``: one shard of ``--images`` images (demo model, 128 px, 8 samples, variant full),
  split into setup and per-image time; 100 and 1,000 images are extrapolated as
  ``shards * setup + images * per_image`` at 100 images per shard (printed as such);
* ``dag``: the paper-scale dry run (``config/paper.yaml``) with ``--set-scatter render=N``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

QUIET = {"progress": lambda *_: None}


def _rss() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ------------------------------------------------------------------------------- cases
def case_register(size: int, n_expr: int, tmp: Path) -> dict:
    from stages.facemodel.demo import build_demo_model
    from stages.register import register_scan
    from tests.test_register import make_scan

    model = build_demo_model()
    rng = np.random.default_rng(0)
    v = model.vertices(identity=np.clip(rng.standard_normal(len(model.identity_names)), -2, 2))
    info = make_scan(model, tmp, v, rng, size=size, levels=1)
    t0 = time.perf_counter()
    res = register_scan(model, tmp, texture_size=size, **QUIET)
    sec = res.report["seconds"]
    return {"seconds": time.perf_counter() - t0, "bake": sec["bake"], "n_scan": info["n_scan"]}


def case_clean(size: int, n_expr: int, tmp: Path) -> dict:
    from stages.clean import run_clean_textures, run_fine_mask
    from tests.bench.bench_clean import make_inputs

    make_inputs(tmp, size, 1, progress=lambda *_: None)
    t0 = time.perf_counter()
    run_fine_mask(
        [tmp / "clean_albedo.1001.exr"], [tmp / "clean_displacement.1001.exr"],
        [tmp / "raw_albedo.1001.exr"], [tmp / "raw_displacement.1001.exr"],
        [tmp / "coarse.1001.png"], [tmp / "fine.1001.png"],
        preview_png=tmp / "fine_preview.png", **QUIET,
    )  # fmt: skip
    t1 = time.perf_counter()
    d = tmp / "e0"
    run_clean_textures(
        [d / "albedo.1001.exr"], [d / "displacement.1001.exr"], [tmp / "coverage.1001.png"],
        [tmp / "clean_albedo.1001.exr"], [tmp / "clean_displacement.1001.exr"],
        [tmp / "coarse.1001.png"], [tmp / "fine.1001.png"],
        [tmp / "out" / "albedo.1001.exr"], [tmp / "out" / "displacement.1001.exr"],
        preview_png=tmp / "out" / "preview.png", **QUIET,
    )  # fmt: skip
    t2 = time.perf_counter()
    return {"seconds": t2 - t0, "fine_mask": t1 - t0, "clean_one": t2 - t1}


def case_tension_maps(size: int, n_expr: int, tmp: Path) -> dict:
    from stages.facemodel.demo import build_demo_model
    from stages.tension import TensionParams
    from stages.wrinkles import tension_maps

    model = build_demo_model()
    names = model.expression_names[:n_expr]
    exprs = {n: model.vertices(expression={n: 1.0}) for n in names}
    t0 = time.perf_counter()
    tension_maps(model, model.template, exprs, TensionParams(strength=8.0), size)
    return {"seconds": time.perf_counter() - t0, "vertices": model.n_vertices}


def case_aggregate(size: int, n_expr: int, tmp: Path) -> dict:
    from tests.bench.bench_wrinkles import _write_inputs, aggregate_from_paths

    paths = _write_inputs(str(tmp), n_expr, size)

    t0 = time.perf_counter()
    aggregate_from_paths(paths, tmp / "out", threads=2)
    return {"seconds": time.perf_counter() - t0}


def case_render(size: int, n_images: int, tmp: Path) -> dict:
    import stages.render as R
    from stages.facemodel.demo import build_demo_model
    from tests.test_render import make_textures

    model = build_demo_model()
    tex = make_textures(tmp / "tex", model.skin_tiles, size=size)
    cfg = {"resolution": 128, "samples": 8, "threads": 2}
    t0 = time.perf_counter()
    res = R.render_shard(
        None, {"id000": tex}, tmp / "renders", shard=0, n_shards=1,
        images_per_shard=n_images, variants=["full"], seed=1, config=cfg, model=model,
        **QUIET,
    )  # fmt: skip
    total = time.perf_counter() - t0
    per_image = total - res["setup_seconds"]
    return {"seconds": total, "setup": res["setup_seconds"], "per_image": per_image / n_images}


def case_dag(shards: int, _n: int, tmp: Path) -> dict:
    from tests.conftest import copy_workflow
    from tests.test_workflow import planned_jobs

    work = copy_workflow(tmp / "work")
    cmd = [sys.executable, "-m", "snakemake", "-n", "--cores", "2", "all",
           "--configfile", "config/paper.yaml", "--set-scatter", f"render={shards}"]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=True)
    seconds = time.perf_counter() - t0
    jobs = planned_jobs(proc.stdout + proc.stderr)
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return {"seconds": seconds, "jobs": sum(jobs.values()), "child_rss_mb": rss}


CASES = {
    "register": case_register,
    "clean": case_clean,
    "tension_maps": case_tension_maps,
    "aggregate": case_aggregate,
    "render": case_render,
    "dag": case_dag,
}


def measure(case: str, size: int, n: int) -> dict:
    cmd = [sys.executable, __file__, "--case", case, str(size), str(n)]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    r["wall_with_setup"] = time.perf_counter() - t0
    return r


# -------------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", nargs=3, metavar=("CASE", "SIZE", "N"))
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048, 4096])
    ap.add_argument("--expressions", type=int, nargs="+", default=[2, 5, 10, 20])
    ap.add_argument("--fixed-size", type=int, default=1024, help="size of the expression axis")
    ap.add_argument("--fixed-expressions", type=int, default=5, help="expressions, size axis")
    ap.add_argument("--images", type=int, default=10)
    ap.add_argument("--shards", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--skip", nargs="*", default=[], choices=list(CASES))
    a = ap.parse_args(argv)
    if a.case:
        case, size, n = a.case[0], int(a.case[1]), int(a.case[2])
        with tempfile.TemporaryDirectory(prefix=f"bench-scaling-{case}-") as tmp:
            r = CASES[case](size, n, Path(tmp))
        r["maxrss_mb"] = _rss()
        print(json.dumps(r))
        return

    t_start = time.perf_counter()
    print(f"# bench_scaling ({os.cpu_count()} CPUs)\n")
    X = a.fixed_expressions
    print(f"## Texture size (one tile; {X} expressions where a job takes several)\n")
    print("| stage (one job) | " + " | ".join(f"{s} px" for s in a.sizes) + " | note |")
    print("|---|" + "---|" * len(a.sizes) + "---|")
    for case, note in (
        ("register", "total s (bake s); peak MB"),
        ("clean", "fine mask + one expression's cleanup, s; peak MB"),
        ("tension_maps", f"{X} expressions, s; peak MB"),
        ("aggregate", f"{X} expressions, EXR in/out + sha256, s; peak MB"),
    ):
        if case in a.skip:
            continue
        cells = []
        for s in a.sizes:
            r = measure(case, s, X)
            extra = f" ({r['bake']:.1f})" if case == "register" else ""
            cells.append(f"{r['seconds']:.1f}{extra}; {r['maxrss_mb']:.0f}")
        print(f"| {case} | " + " | ".join(cells) + f" | {note} |", flush=True)

    S = a.fixed_size
    print(f"\n## Expressions per identity ({S} px, one tile)\n")
    print("| stage (jobs per identity) | " + " | ".join(f"{x}" for x in a.expressions) + " |")
    print("|---|" + "---|" * len(a.expressions))
    if "tension_maps" not in a.skip:
        cells = [measure("tension_maps", S, x) for x in a.expressions]
        print("| tension_maps (1 job), s; peak MB | "
              + " | ".join(f"{r['seconds']:.1f}; {r['maxrss_mb']:.0f}" for r in cells) + " |")  # fmt: skip
    if "aggregate" not in a.skip:
        cells = [measure("aggregate", S, x) for x in a.expressions]
        print("| aggregate_wrinkles (1 job), s; peak MB | "
              + " | ".join(f"{r['seconds']:.1f}; {r['maxrss_mb']:.0f}" for r in cells) + " |")  # fmt: skip
    if "clean" not in a.skip:
        r = measure("clean", S, 1)
        print("| fine_mask (1 job) + clean_textures (x jobs), s, from one measured expression | "
              + " | ".join(f"{r['fine_mask'] + x * r['clean_one']:.1f}" for x in a.expressions)
              + " |")  # fmt: skip

    if "render" not in a.skip:
        n = a.images
        r = measure("render", 512, n)
        print("\n## Images (render, demo model, 128 px, 8 samples, variant full; 512 px maps)\n")
        print(f"Measured: one shard of {n} images, setup {r['setup']:.1f} s, "
              f"{r['per_image']:.2f} s per image, peak {r['maxrss_mb']:.0f} MB.\n")  # fmt: skip
        print("| images | shards (100 per shard) | wall s (2 threads) | how |")
        print("|---|---|---|---|")
        for images in (n, 100, 1000, 100_000):
            shards = max(1, -(-images // 100))
            cost = shards * r["setup"] + images * r["per_image"]
            how = "measured" if images == n else "extrapolated (linear)"
            if images == n:
                cost, shards = r["seconds"], 1
            print(f"| {images:,} | {shards:,} | {cost:,.0f} | {how} |")

    if "dag" not in a.skip:
        print("\n## DAG (paper config dry run, `--set-scatter render=N`)\n")
        print("| shards | jobs | dry run, s | peak MB |")
        print("|---|---|---|---|")
        for shards in a.shards:
            r = measure("dag", shards, 0)
            print(f"| {shards:,} | {r['jobs']:,} | {r['seconds']:.1f} | {r['child_rss_mb']:.0f} |",
                  flush=True)  # fmt: skip
    print(f"\n(total {time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
