"""Benchmark of stages.register: one ~100k-vertex scan, 1024 px textures, registered and baked.

Run: ``.venv/bin/python tests/bench/bench_register.py [--ict]``. Prints the scan size, the time
of every phase (rigid / fit / refine / bake) and the accuracy against the synthetic truth; no
timing asserts.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

from stages.facemodel.demo import build_demo_model  # noqa: E402
from stages.register import register_scan, rotation_angle_deg  # noqa: E402
from tests.test_register import baked_albedo_psnr, face_errors, make_scan  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ict", action="store_true", help="use ICT-FaceKit (../shared/ict-facekit)")
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--no-landmarks", action="store_true")
    args = ap.parse_args()
    if args.ict:
        from stages.facemodel.ict import load_ict

        model = load_ict(os.path.join(os.path.dirname(__file__), "../../../shared/ict-facekit"))
        levels = 1
    else:
        model = build_demo_model()
        levels = 2
    rng = np.random.default_rng(0)
    a = np.clip(rng.standard_normal(len(model.identity_names)), -2, 2)
    v = model.vertices(identity=a)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        info = make_scan(
            model, tmp, v, rng, size=args.size, levels=levels, landmarks=not args.no_landmarks
        )
        print(
            f"scan: {info['n_scan']} vertices, {args.size} px textures "
            f"(written in {time.perf_counter() - t0:.1f} s)"
        )
        t0 = time.perf_counter()
        res = register_scan(model, tmp, texture_size=args.size, progress=lambda *_: None)
        total = time.perf_counter() - t0
    sec = res.report["seconds"]
    print(
        f"total {total:.2f} s: load {sec['load']:.2f}, rigid {sec['rigid']:.2f}, "
        f"fit {sec['fit']:.2f}, refine {sec['refine']:.2f}, bake {sec['bake']:.2f} "
        f"({len(model.skin_tiles)} tile(s))"
    )
    med, p95 = face_errors(model, res.vertices, v)
    T = info["transform"]
    print(
        f"face vertex error: median {med:.3f}%, p95 {p95:.3f}% of the bbox diagonal; rotation "
        f"error {rotation_angle_deg(res.transform.R, T['R']):.3f} deg, scale error "
        f"{100 * abs(res.transform.scale / T['scale'] - 1):.3f}%; albedo PSNR "
        f"{baked_albedo_psnr(model, res, args.size):.1f} dB"
    )


if __name__ == "__main__":
    main()
