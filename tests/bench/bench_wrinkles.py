"""Benchmark: wrinkle-map aggregation at 4096 px and UV rasterisation of tension fields.

Run by hand (not part of the test suite); prints the figures:

    .venv/bin/python tests/bench/bench_wrinkles.py [--size 4096] [--expressions 10]
        [--threads 2] [--skip-io] [--ict PATH] [--reference PATH]

``--reference`` names another checkout (``git worktree add ../ref <commit>``): the ``io`` case
also runs on its ``stages`` package, on the same files in the same run, and the ratio is
printed.

Each case runs in its own subprocess so that its peak resident memory (``ru_maxrss``) is its
own:

* ``compute``: both maps (compressed, expanded) of albedo and displacement from synthetic row
  sources that hand out pre-made blocks (no file IO, inputs never held whole);
* ``io``: :func:`stages.wrinkles.run_aggregate` on real EXR files (half, zip) written once
  beforehand: reading by scanline blocks, writing the four maps, sha256 of every input and
  output, the preview;
* ``raster``: :func:`stages.wrinkles.tension_maps` rasterisation of the ICT mesh's
  (26,719 vertices) tension field to 4096 px, one expression and ten at once (demo model if
  ICT-FaceKit is missing).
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
#: The checkout whose stages a case runs (``--reference`` runs the io case on another one).
STAGES_ROOT = os.environ.get("BENCH_STAGES_ROOT", str(ROOT))
sys.path.insert(0, STAGES_ROOT)


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _Synthetic:
    """Row source handing out the same pre-made block for every row range (no IO cost)."""

    def __init__(self, X, S, C, rows, rng, sparse=False):
        self.shape = (X, S, S, C)
        block = rng.random((X, rows, S, C), dtype=np.float32)
        if sparse:
            block *= rng.random((X, rows, S, 1)) < 0.3
        self.block = block

    def rows(self, r0, r1):
        return self.block[:, : r1 - r0]


def case_compute(a):
    from stages.wrinkles import aggregate_rows

    rng = np.random.default_rng(0)
    X, S, rows = a.expressions, a.size, a.block_rows
    tension = _Synthetic(X, S, 2, rows, rng, sparse=True)
    textures = [_Synthetic(X, S, 3, rows, rng), _Synthetic(X, S, 1, rows, rng)]
    neutrals = [_Synthetic(1, S, 3, rows, rng), _Synthetic(1, S, 1, rows, rng)]
    base = _maxrss_mb()
    t0 = time.perf_counter()
    aggregate_rows(tension, textures, neutrals, 0.05, block_rows=rows, threads=a.threads)
    dt = time.perf_counter() - t0
    return {"seconds": dt, "maxrss_mb": _maxrss_mb(), "maxrss_before_mb": base}


def _write_inputs(folder, X, S):
    from stages.imageio import write_image

    rng = np.random.default_rng(1)
    paths = {"tension": {}, "albedo": {}, "displacement": {}}
    for j in range(X):  # one synthetic expression after another
        t = rng.random((S, S, 2), dtype=np.float32) * (rng.random((S, S, 1)) < 0.3)
        for key, img in (
            ("tension", t),
            ("albedo", rng.random((S, S, 3), dtype=np.float32)),
            ("displacement", rng.normal(0, 0.02, (S, S, 1)).astype(np.float32)),
        ):
            p = os.path.join(folder, f"{key}_{j}.1001.exr")
            write_image(p, img)
            paths[key][f"e{j}"] = {1001: p}
    na = os.path.join(folder, "clean_albedo.1001.exr")
    nd = os.path.join(folder, "clean_displacement.1001.exr")
    write_image(na, rng.random((S, S, 3), dtype=np.float32))
    write_image(nd, rng.normal(0, 0.02, (S, S, 1)).astype(np.float32))
    paths["neutral"] = {"albedo": {1001: na}, "displacement": {1001: nd}}
    return paths


def case_io(a):
    with open(os.path.join(a.folder, "paths.json")) as fh:
        paths = json.load(fh)

    out = os.path.join(a.folder, "out")
    t0 = time.perf_counter()
    aggregate_from_paths(
        paths, out, block_rows=a.block_rows, threads=a.threads, checksums=not a.no_checksums
    )
    return {"seconds": time.perf_counter() - t0, "maxrss_mb": _maxrss_mb()}


def aggregate_from_paths(paths: dict, out, **kwargs) -> None:
    """``run_aggregate`` on the files of :func:`_write_inputs`, outputs under ``out``."""
    from stages.wrinkles import AggregateFiles, AggregateSettings, run_aggregate, wrinkle_map_paths

    def tiles(d):
        return {int(k): v for k, v in d.items()}

    files = AggregateFiles(
        {e: tiles(v) for e, v in paths["tension"].items()},
        {e: tiles(v) for e, v in paths["albedo"].items()},
        {e: tiles(v) for e, v in paths["displacement"].items()},
        tiles(paths["neutral"]["albedo"]),
        tiles(paths["neutral"]["displacement"]),
        wrinkle_map_paths(out, [1001]),
        os.path.join(out, "manifest.json"),
        os.path.join(out, "preview.png"),
    )
    run_aggregate(files, AggregateSettings(temperature=0.05, **kwargs), progress=lambda *_: None)


def case_raster(a):
    from stages.tension import TensionParams
    from stages.wrinkles import tension_maps

    if (Path(a.ict) / "FaceXModel").exists():
        from stages.facemodel.ict import load_ict

        model = load_ict(a.ict, progress=lambda *_: None)
    else:
        from stages.facemodel.demo import build_demo_model

        model = build_demo_model()
    from stages.wrinkles import UVSampler, vertex_weights

    names = model.expression_names[:10]
    exprs = {n: model.vertices(expression={n: 1.0}) for n in names}
    params = TensionParams(strength=4.0)
    res = {"model": model.name, "vertices": model.n_vertices, "tiles": list(model.skin_tiles)}
    _, comp, expa = vertex_weights(model, model.template, exprs, params)
    field = np.stack([comp[0], expa[0]], axis=-1)
    build = interp = 0.0
    for tile in model.skin_tiles:  # geometry once per tile, then one field
        t0 = time.perf_counter()
        sampler = UVSampler(model, a.size, tile)
        t1 = time.perf_counter()
        sampler(field)
        interp += time.perf_counter() - t1
        build += t1 - t0
        del sampler
    res["seconds_lookup"] = build
    res["seconds_field"] = interp
    for n_expr in (1, 10):
        sub = dict(list(exprs.items())[:n_expr])
        t0 = time.perf_counter()
        tension_maps(model, model.template, sub, params, a.size)
        res[f"seconds_{n_expr}_expr"] = time.perf_counter() - t0
    res["maxrss_mb"] = _maxrss_mb()
    return res


def _sub(case, a, extra=(), stages_root=None):
    cmd = [sys.executable, __file__, "--case", case, "--size", str(a.size), "--expressions",
           str(a.expressions), "--threads", str(a.threads), "--block-rows", str(a.block_rows),
           "--ict", str(a.ict), *extra]  # fmt: skip
    env = dict(os.environ, BENCH_STAGES_ROOT=str(stages_root or ROOT))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["compute", "io", "raster"])
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--expressions", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--block-rows", type=int, default=64)
    ap.add_argument("--folder")
    ap.add_argument("--skip-io", action="store_true")
    ap.add_argument("--no-checksums", action="store_true")
    ap.add_argument("--reference", help="another checkout whose io case runs alongside")
    ap.add_argument(
        "--ict", default=os.environ.get("ICT_FACEKIT", ROOT.parent / "shared" / "ict-facekit")
    )
    a = ap.parse_args()
    if a.case:
        print(
            json.dumps({"compute": case_compute, "io": case_io, "raster": case_raster}[a.case](a))
        )
        return

    X, S = a.expressions, a.size
    print(f"aggregation: {X} expressions, {S} px, threads {a.threads}, block rows {a.block_rows}")
    for threads in sorted({1, a.threads}):
        a2 = argparse.Namespace(**{**vars(a), "threads": threads})
        r = _sub("compute", a2)
        print(f"  compute (no IO), threads {threads}: {r['seconds']:.2f} s, peak RSS "
              f"{r['maxrss_mb']:.0f} MB (of which {r['maxrss_before_mb']:.0f} MB before)")  # fmt: skip
    if not a.skip_io:
        with tempfile.TemporaryDirectory(prefix="bench_wrinkles.") as folder:
            t0 = time.perf_counter()
            paths = _write_inputs(folder, X, S)
            with open(os.path.join(folder, "paths.json"), "w") as fh:
                json.dump(paths, fh)
            size_mb = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
            print(f"  (wrote {3 * X + 2} input EXRs, {size_mb / 2**20:.0f} MiB, in "
                  f"{time.perf_counter() - t0:.1f} s)")  # fmt: skip
            for extra in (["--no-checksums"], []):
                r = _sub("io", a, ["--folder", folder, *extra])
                label = "without" if extra else "with"
                print(f"  run_aggregate with file IO ({label} sha256): {r['seconds']:.2f} s, "
                      f"peak RSS {r['maxrss_mb']:.0f} MB")  # fmt: skip
                if a.reference:
                    ref = _sub("io", a, ["--folder", folder, *extra], Path(a.reference).resolve())
                    print(f"    reference checkout: {ref['seconds']:.2f} s "
                          f"({ref['seconds'] / r['seconds']:.2f}x this one's time)")  # fmt: skip
    r = _sub("raster", a)
    print(f"rasterisation ({r['model']}, {r['vertices']} vertices, tiles {r['tiles']}, {S} px):")
    print(f"  UV lookup + padding (geometry, once per job and tile): {r['seconds_lookup']:.2f} s;"
          f" one tension field (2 channels, all tiles): {r['seconds_field']:.2f} s")  # fmt: skip
    print(f"  tension_maps end to end, 1 expression: {r['seconds_1_expr']:.2f} s; 10 "
          f"expressions: {r['seconds_10_expr']:.2f} s; peak RSS {r['maxrss_mb']:.0f} MB")  # fmt: skip


if __name__ == "__main__":
    main()
