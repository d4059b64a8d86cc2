"""Benchmark: reading a scan mesh in this process and through pymeshlab in a child process.

Run by hand (not part of the test suite); prints the figures, asserts nothing:

    .venv/bin/python tests/bench/bench_scan_mesh.py [--repeat 5]

Meshes: a simulated neutral scan of the demo model (``scan.obj``, about 23k vertices) and the
ICT-FaceKit head (``FaceXModel/generic_neutral_mesh.obj``, 26.7k vertices; $ICT_FACEKIT, else
``../shared/ict-facekit`` beside the repository; skipped when missing). Timed, median of
``--repeat`` runs: the hand-written OBJ reader; :func:`stages.mesh.meshlab.read_meshlab` (the
child's start, ``import pymeshlab``, the load and the arrays' way back); the child for a
one-triangle clean-up (its start alone); :func:`clean_triangles` forced on the mesh's
triangles; and the clean-up check that decides whether the child starts at all.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from stages.mesh import read_obj  # noqa: E402
from stages.mesh.meshlab import clean_triangles, needs_cleanup, read_meshlab  # noqa: E402


def timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def simulated_scan(folder: str) -> str:
    from stages.facemodel.demo import build_demo_model
    from stages.simulate import simulate_identity

    simulate_identity(build_demo_model(), "id000", folder, seed=0, identity_index=0,
                      expressions={}, texture_size=128, progress=lambda *_: None)  # fmt: skip
    return os.path.join(folder, "id000", "neutral", "scan.obj")


def bench(name: str, path: str, repeat: int) -> None:
    mesh = read_obj(path)
    tris = mesh.faces.triangulate()
    uv_tris = mesh.uv_faces.triangulate()
    one = (np.eye(3), np.array([[0, 1, 2]]), np.array([[0, 1, 2]]))
    rows = {
        "hand-written OBJ reader": lambda: read_obj(path),
        "pymeshlab child: read": lambda: read_meshlab(path),
        "pymeshlab child: start (1-triangle clean-up)": lambda: clean_triangles(
            *one, path, force=True
        ),
        "pymeshlab child: clean-up": lambda: clean_triangles(
            mesh.vertices, tris, uv_tris, path, force=True
        ),
        "clean-up check (numpy)": lambda: needs_cleanup(mesh.vertices, tris),
    }
    print(f"{name}: {mesh.n_vertices} vertices, {len(tris)} triangles")
    for label, fn in rows.items():
        print(f"  {label:46s} {timed(fn, repeat):7.3f} s")
    report = clean_triangles(mesh.vertices, tris, uv_tris, path).report
    print(f"  clean-up report: {report}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bench("simulated scan", simulated_scan(tmp), args.repeat)
    ict = Path(os.environ.get("ICT_FACEKIT", ROOT.parent / "shared" / "ict-facekit"))
    head = ict / "FaceXModel" / "generic_neutral_mesh.obj"
    if head.exists():
        bench("ICT-FaceKit head", str(head), args.repeat)
    else:
        print(f"ICT-FaceKit head not found at {head} (set ICT_FACEKIT)")


if __name__ == "__main__":
    main()
