"""Benchmark: tension + weights on the ICT mesh over 1,000 frames vs a per-vertex Python loop.

Run by hand (not part of the test suite); prints the figures:

    .venv/bin/python tests/bench/bench_tension.py [--frames 1000] [--ict PATH]

The loop reference is what the Blender add-on does: for every vertex, walk its edges and
average the length ratios. It is timed on a few frames and compared per frame.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from stages.tension import (  # noqa: E402
    TensionParams,
    VertexGraph,
    tension,
    weights,
    weights_addon,
)


def loop_tension(rest, deformed, vertex_edges):
    """Per-vertex Python loop of the paper's formula (the add-on's approach)."""
    out = [0.0] * len(rest)
    for i, incident in enumerate(vertex_edges):
        total = 0.0
        for a, b in incident:
            ra = rest[a]
            rb = rest[b]
            da = deformed[a]
            db = deformed[b]
            rl = ((ra[0] - rb[0]) ** 2 + (ra[1] - rb[1]) ** 2 + (ra[2] - rb[2]) ** 2) ** 0.5
            dl = ((da[0] - db[0]) ** 2 + (da[1] - db[1]) ** 2 + (da[2] - db[2]) ** 2) ** 0.5
            total += dl / rl
        out[i] = 1.0 - total / len(incident) if incident else 0.0
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--loop-frames", type=int, default=3)
    ap.add_argument(
        "--ict", default=os.environ.get("ICT_FACEKIT", ROOT.parent / "shared" / "ict-facekit")
    )
    args = ap.parse_args()

    if (Path(args.ict) / "FaceXModel").exists():
        from stages.facemodel.ict import load_ict

        model = load_ict(args.ict, progress=lambda *_: None)
    else:
        from stages.facemodel.demo import build_demo_model

        print(f"ICT model not found at {args.ict}: using the demo model")
        model = build_demo_model()
    rng = np.random.default_rng(0)
    X = len(model.expression_names)
    w = rng.uniform(0, 1, size=(args.frames, X)) * (rng.uniform(size=(args.frames, X)) < 0.15)
    frames = model.vertices(expression=w).astype(np.float32)
    e = model.edges
    V = model.n_vertices
    print(f"mesh: {model.name}, {V} vertices, {len(e)} edges, {args.frames} frames")

    graph = VertexGraph(e, V)
    for label, params in [
        ("no propagation", TensionParams()),
        ("2 dilation iterations each", TensionParams(1.0, 0.0, 2, 2)),
    ]:
        tension(model.template, frames[:10], e)  # warm-up
        tracemalloc.start()
        t0 = time.perf_counter()
        t = tension(model.template, frames, e)
        t1 = time.perf_counter()
        c, x = weights(t, e, params, graph=graph)
        t2 = time.perf_counter()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        per = (t2 - t0) / args.frames * 1e6
        t3 = time.perf_counter()
        weights_addon(t, e, params, graph=graph)
        addon_per = (time.perf_counter() - t3) / args.frames * 1e6
        print(
            f"{label}: tension {(t1 - t0) / args.frames * 1e6:.0f} us/frame, weights "
            f"{(t2 - t1) / args.frames * 1e6:.0f} us/frame, total {per:.0f} us/frame, "
            f"peak traced memory {peak / 2**20:.0f} MiB (frames array itself "
            f"{frames.nbytes / 2**20:.0f} MiB); the add-on's weighting (weights_addon) "
            f"{addon_per:.0f} us/frame"
        )

    rest = model.template.tolist()
    vertex_edges = [[] for _ in range(V)]
    for a, b in e.tolist():
        vertex_edges[a].append((a, b))
        vertex_edges[b].append((a, b))
    t0 = time.perf_counter()
    for k in range(args.loop_frames):
        ref = loop_tension(rest, frames[k].tolist(), vertex_edges)
    loop_per = (time.perf_counter() - t0) / args.loop_frames * 1e6
    np.testing.assert_allclose(
        ref, tension(model.template, frames[args.loop_frames - 1], e), atol=1e-5
    )
    t0 = time.perf_counter()
    tension(model.template, frames, e)
    vec_per = (time.perf_counter() - t0) / args.frames * 1e6
    print(
        f"python loop: {loop_per:.0f} us/frame; vectorised tension {vec_per:.0f} us/frame; "
        f"speed-up {loop_per / vec_per:.0f}x (loop result matches to 1e-5)"
    )


if __name__ == "__main__":
    main()
