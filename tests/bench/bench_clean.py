"""Benchmark: fine mask plus cleaning of 8 expressions at 4096 px (one tile), files in and out.

Run by hand (not part of the test suite); prints the figures, asserts nothing:

    .venv/bin/python tests/bench/bench_clean.py [--size 4096] [--expressions 8] [--jobs 2]

Synthetic data: smooth clean neutral textures, a raw neutral with hair strands, speckles and
blobs, expression textures with furrows plus the same strands. Setup (writing the inputs) is
not timed; the timed part is :func:`run_fine_mask` once and :func:`run_clean_textures` per
expression, reading and writing EXR/PNG like the pipeline rules; the cleaning jobs run as
``--jobs`` concurrent processes, as ``snakemake --cores 2`` runs them. Peak memory is the process
``ru_maxrss`` (setup included, so an upper bound).
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from stages.clean import run_clean_textures, run_fine_mask  # noqa: E402
from stages.clean.core import fine_mask  # noqa: E402
from stages.imageio import write_image  # noqa: E402


def smooth(g, size, scale, channels=1):
    small = g.standard_normal((max(size // scale, 2), max(size // scale, 2), channels))
    big = cv2.resize(small.astype(np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
    return big.reshape(size, size, channels)


def make_inputs(root: Path, size: int, n_expr: int, progress=print):
    g = np.random.default_rng(0)
    yy, xx = np.mgrid[0:size, 0:size]
    coarse = ((yy - size / 2) / (0.4 * size)) ** 2 + ((xx - size / 2) / (0.3 * size)) ** 2 < 1
    coarse = cv2.GaussianBlur(coarse.astype(np.float32), (0, 0), size / 512)
    write_image(root / "coarse.1001.png", coarse)
    clean_a = np.clip(0.35 + 0.05 * smooth(g, size, 64, 3), 0, 1).astype(np.float32)
    clean_d = (0.01 * smooth(g, size, 16)[..., 0]).astype(np.float32)
    write_image(root / "clean_albedo.1001.exr", clean_a)
    write_image(root / "clean_displacement.1001.exr", clean_d)
    strands = np.zeros((size, size), np.uint8)
    w = max(1, size // 1024)
    for _ in range(400):
        p = g.integers(0, size, 2)
        pts = (p + np.cumsum(g.normal(0, size / 200, (8, 2)), 0)).astype(np.int32)
        cv2.polylines(strands, [pts], False, 255, thickness=w)
    art = strands > 0
    art |= g.uniform(size=(size, size)) < 3e-4
    raw_a, raw_d = clean_a.copy(), clean_d.copy()
    raw_a[art] = 0.05
    raw_d[art] += 0.02
    write_image(root / "raw_albedo.1001.exr", raw_a)
    write_image(root / "raw_displacement.1001.exr", raw_d)
    write_image(root / "coverage.1001.png", np.ones((size, size), np.float32))
    del raw_a, raw_d
    for e in range(n_expr):
        furrows = np.sin(yy * (2 * np.pi / (size / 64)) + 3 * smooth(g, size, 256)[..., 0])
        wr = (0.004 * furrows * (smooth(g, size, 512)[..., 0] > 0.5)).astype(np.float32)
        ea = clean_a * (1 - 10 * np.minimum(wr, 0))[..., None]
        ed = clean_d + wr
        ea[strands > 0] = 0.05
        ed[strands > 0] += 0.02
        write_image(root / f"e{e}" / "albedo.1001.exr", ea)
        write_image(root / f"e{e}" / "displacement.1001.exr", ed)
        progress(f"setup: wrote expression {e}")
    return clean_a, clean_d, art, coarse


def clean_one(root: Path, e: int) -> None:
    """One ``clean_textures`` job: the pipeline runs one per (identity, expression)."""
    cv2.setNumThreads(1 if multiprocessing.parent_process() else 2)
    d = root / f"e{e}"
    run_clean_textures(
        [d / "albedo.1001.exr"], [d / "displacement.1001.exr"],
        [root / "coverage.1001.png"],
        [root / "clean_albedo.1001.exr"], [root / "clean_displacement.1001.exr"],
        [root / "coarse.1001.png"], [root / "fine.1001.png"],
        [root / "out" / f"e{e}" / "albedo.1001.exr"],
        [root / "out" / f"e{e}" / "displacement.1001.exr"],
        preview_png=root / "out" / f"e{e}" / "preview.png", progress=lambda *_: None,
    )  # fmt: skip
    return vm_hwm_mib()


def vm_hwm_mib() -> float:
    """This process's own peak RSS (VmHWM), MiB. Unlike ``ru_maxrss`` of children, which
    carries the forking parent's peak across ``exec``, it counts only the job itself."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--expressions", type=int, default=8)
    ap.add_argument(
        "--jobs",
        type=int,
        default=2,
        help="concurrent cleaning jobs, as `snakemake --cores 2` runs them (1: one process)",
    )
    args = ap.parse_args()
    cv2.setNumThreads(2)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        make_inputs(root, args.size, args.expressions, progress=lambda *_: None)
        rss_setup = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"setup {time.perf_counter() - t0:.1f} s (not timed), rss {rss_setup:.0f} MiB")
        quiet = {"progress": lambda *_: None}
        t0 = time.perf_counter()
        run_fine_mask(
            [root / "clean_albedo.1001.exr"], [root / "clean_displacement.1001.exr"],
            [root / "raw_albedo.1001.exr"], [root / "raw_displacement.1001.exr"],
            [root / "coarse.1001.png"], [root / "fine.1001.png"],
            preview_png=root / "fine_preview.png", **quiet,
        )  # fmt: skip
        t_fine = time.perf_counter() - t0
        t1 = time.perf_counter()
        if args.jobs > 1:
            ctx = multiprocessing.get_context("spawn")
            # one fresh process per job, as Snakemake starts one per job
            with ProcessPoolExecutor(args.jobs, mp_context=ctx, max_tasks_per_child=1) as pool:
                job_peaks = list(
                    pool.map(clean_one, [root] * args.expressions, range(args.expressions))
                )
        else:
            job_peaks = [clean_one(root, e) for e in range(args.expressions)]
        t_clean = time.perf_counter() - t1
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if args.jobs > 1:
            top = max(job_peaks)
            print(
                f"cleaning jobs: {args.jobs} concurrent processes, largest job peak (VmHWM) "
                f"{top:.0f} MiB (all jobs together at most {args.jobs * top:.0f} MiB)"
            )
        print(
            f"{args.size} px, {args.expressions} expressions: fine mask {t_fine:.2f} s, "
            f"cleaning {t_clean:.2f} s ({t_clean / args.expressions:.2f} s each), "
            f"total {t_fine + t_clean:.2f} s; peak rss {rss:.0f} MiB"
        )
        # compute-only split (no file I/O) for one expression
        from stages.clean.core import clean_textures
        from stages.imageio import read_image

        ca = read_image(root / "clean_albedo.1001.exr")
        cd = read_image(root / "clean_displacement.1001.exr")[..., 0]
        ra = read_image(root / "raw_albedo.1001.exr")
        rd = read_image(root / "raw_displacement.1001.exr")[..., 0]
        co = read_image(root / "coarse.1001.png")[..., 0]
        t0 = time.perf_counter()
        f = fine_mask(ca, cd, ra, rd, co)
        t_fm = time.perf_counter() - t0
        t0 = time.perf_counter()
        clean_textures(ra, rd, None, ca, cd, co, f, 2.0)
        t_ct = time.perf_counter() - t0
        print(f"compute only: fine_mask {t_fm:.2f} s, clean_textures {t_ct:.2f} s per expression")


if __name__ == "__main__":
    main()
