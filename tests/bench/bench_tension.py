"""Benchmark: tension and weights on the ICT mesh over 1,000 frames, against references.

Run by hand (not part of the test suite); prints the figures:

    .venv/bin/python tests/bench/bench_tension.py [--frames 1000] [--ict PATH] [--addon PATH]

References measured in the same run:

* the official Blender add-on's own ``compute_tension`` (``mesh_tension.py``, loaded from
  ``../shared/reference/mesh-tension`` or ``--addon``), under bpy, on a bmesh of the ICT
  neutral and a mesh holding each frame, as the add-on calls it; its values are checked
  against ours where it keeps them;
* the pure-numpy path of :mod:`stages.tension` (``TENSION_KERNEL=numpy``), for tension and for
  the weights, against the compiled kernels of :mod:`stages.tension_jit` at 1 and 2 threads.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def best_of(fn, repeat=3):
    """Best wall time of ``repeat`` calls, and the last result."""
    best, result = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def load_addon(path: Path):
    path = path / "mesh_tension.py" if path.is_dir() else path
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("mesh_tension_addon", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def addon_tension(addon, model, frames):
    """The add-on's ``compute_tension`` per frame: seconds per frame and its kept values."""
    import bmesh

    from tests.conftest import bpy_neutral_mesh

    mesh = bpy_neutral_mesh(model, "bench_tension")
    pristine = bmesh.new()
    pristine.from_mesh(mesh)
    pristine.verts.ensure_lookup_table()
    pristine.edges.ensure_lookup_table()
    evaluated = mesh.copy()
    kept, seconds = [], 0.0
    for frame in frames:
        evaluated.vertices.foreach_set("co", frame.astype(np.float32).ravel())
        t0 = time.perf_counter()
        stretched, compressed = addon.compute_tension(pristine, evaluated, range(model.n_vertices))
        seconds += time.perf_counter() - t0
        kept.append({v.index: t for d in (stretched, compressed) for v, t in d.items()})
    pristine.free()
    return seconds / len(frames), kept


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--addon-frames", type=int, default=3)
    ap.add_argument(
        "--ict", default=os.environ.get("ICT_FACEKIT", ROOT.parent / "shared" / "ict-facekit")
    )
    ap.add_argument(
        "--addon", type=Path, default=ROOT.parent / "shared" / "reference" / "mesh-tension"
    )
    args = ap.parse_args()

    import bpy  # noqa: F401 - before anything that may load pymeshlab
    import numba

    from stages import tension_jit
    from stages.facemodel.ict import load_ict
    from stages.tension import (
        TensionOperator,
        TensionParams,
        VertexGraph,
        _paper_block,
        _split,
        weights,
    )

    if not tension_jit.available():
        sys.exit("numba is not installed (or TENSION_KERNEL=numpy): nothing to compare")
    model = load_ict(args.ict, progress=lambda *_: None)
    rng = np.random.default_rng(0)
    X = len(model.expression_names)
    w = rng.uniform(0, 1, size=(args.frames, X)) * (rng.uniform(size=(args.frames, X)) < 0.15)
    frames = model.vertices(expression=w).astype(np.float32)
    e, V, F = model.edges, model.n_vertices, args.frames
    print(f"mesh: {model.name}, {V} vertices, {len(e)} edges, {F} float32 frames")
    us = 1e6 / F

    op = TensionOperator(model.template, e, np.float32)
    op.frame_major(frames[:2])  # compile (or load the cached kernel)
    numpy_s, reference = best_of(lambda: op.vertex_major(frames).T)
    print(f"tension, numpy reference: {numpy_s * us:.0f} us/frame")
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        jit_s, t = best_of(lambda: op.frame_major(frames))
        print(
            f"tension, compiled, {numba.get_num_threads()} thread(s): {jit_s * us:.0f} us/frame "
            f"({numpy_s / jit_s:.1f}x numpy; max |diff| {np.abs(t - reference).max():.1e})"
        )
    addon = load_addon(args.addon)
    if addon is None:
        print(f"add-on not found at {args.addon}: no add-on reference")
    else:
        per, kept = addon_tension(addon, model, frames[: args.addon_frames])
        err = max(
            np.abs(np.array(list(k.values())) - t[i, list(k.keys())]).max()
            for i, k in enumerate(kept)
        )
        print(
            f"tension, the add-on's compute_tension: {per * 1e3:.0f} ms/frame over "
            f"{args.addon_frames} frames; compiled (2 threads) is {per / jit_s * F:.0f}x faster; "
            f"largest difference where the add-on keeps a value: {err:.1e}"
        )

    graph = VertexGraph(e, V)
    for label, params in [
        ("no propagation", TensionParams()),
        ("2 dilation iterations each", TensionParams(1.0, 0.0, 2, 2)),
    ]:
        ref_s, (c_ref, _) = best_of(lambda p=params: _split(t, e, p, graph, _paper_block))
        new_s, (c, _) = best_of(lambda p=params: weights(t, e, p, graph))
        print(
            f"weights, {label}: {new_s * us:.0f} us/frame, numpy reference {ref_s * us:.0f} "
            f"us/frame ({ref_s / new_s:.1f}x; max |diff| {np.abs(c - c_ref).max():.1e})"
        )


if __name__ == "__main__":
    main()
