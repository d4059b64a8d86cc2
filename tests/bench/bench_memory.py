"""Benchmark: peak memory of a registration and a render shard as their inputs grow.

Run by hand (not part of the test suite); prints the figures the cluster memory requests of
``workflow/rules/resources.smk`` are sized from:

    .venv/bin/python tests/bench/bench_memory.py [--scan-sizes 1024 4096 8192]
        [--resolutions 256 512 1024] [--images 1 3]

Each measurement runs in its own child process and reports the child's peak resident memory
(``ru_maxrss``):

* ``register``: one demo-model scan whose albedo and displacement images are N x N pixels,
  registered and baked to 512 px textures (``stages.register.register_scan``);
* ``render``: one render shard of the demo model (1024 px textures, 8 samples, 2 threads, the
  ``full`` variant) at R x R pixels with k images.

Then it fits peak = a + b x (megapixels) by least squares for each and prints the request the
workflow makes for the same input next to the measured peak.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

MAKE_SCAN = r"""
import sys
import numpy as np
sys.path.insert(0, {root!r})
from stages.facemodel.demo import build_demo_model
from tests.test_register import make_scan
model = build_demo_model()
model.save({tmp!r} + "/face_model.npz")
v = model.vertices(identity=np.zeros(len(model.identity_names)))
make_scan(model, {tmp!r} + "/scan", v, np.random.default_rng(0), size={size}, levels=1)
print("{{}}")
"""

REGISTER = r"""
import json, resource, sys
sys.path.insert(0, {root!r})
from stages.facemodel import load
from stages.register import register_scan
model = load({tmp!r} + "/face_model.npz")
register_scan(model, {tmp!r} + "/scan", texture_size=512, progress=lambda *_: None)
print(json.dumps({{"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""

MAKE_TEXTURES = r"""
import sys
import numpy as np
sys.path.insert(0, {root!r})
from stages.facemodel.demo import build_demo_model
from stages.imageio import write_image
from stages.render import TEXTURE_KINDS
model = build_demo_model()
model.save({tmp!r} + "/face_model.npz")
rng = np.random.default_rng(0)
for kind in TEXTURE_KINDS:
    for t in model.skin_tiles:
        c = 1 if kind.endswith("displacement") else 3
        a = (0.0 if c == 1 else 0.5) + 0.05 * rng.standard_normal((1024, 1024, c))
        write_image(f"{tmp}/{{kind}}.{{t}}.exr", a.astype(np.float32))
print("{{}}")
"""

RENDER = r"""
import json, resource, sys
sys.path.insert(0, {root!r})
import stages.render as R
from pathlib import Path
tmp = Path({tmp!r})
tex = {{kind: str(tmp / f"{{kind}}.<UDIM>.exr") for kind in R.TEXTURE_KINDS}}
R.render_shard(tmp / "face_model.npz", {{"idA": tex}}, tmp / "renders", shard=0, n_shards=1,
               images_per_shard={images}, variants=["full"], seed=0,
               config={{"resolution": {res}, "samples": 8, "threads": 2}},
               progress=lambda *_: None)
print(json.dumps({{"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def _run(code: str, tmp: str, kw: dict) -> dict:
    src = code.format(root=str(ROOT), tmp=tmp, **kw)
    proc = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"child failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def child(prepare: str, measure: str, **kw) -> float:
    """Peak MB of ``measure`` in a fresh process, its inputs made by ``prepare`` in another."""
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        _run(prepare, tmp, kw)
        return _run(measure, tmp, kw)["peak_mb"]


def fit(x, y) -> tuple:
    a = np.vstack([np.ones(len(x)), x]).T
    (c0, c1), *_ = np.linalg.lstsq(a, np.asarray(y, dtype=float), rcond=None)
    return float(c0), float(c1)


def requests():
    """The workflow's request formulas (stages.resources)."""
    sys.path.insert(0, str(ROOT))
    from stages.resources import register_mem_mb, render_mem_mb

    return register_mem_mb, render_mem_mb


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scan-sizes", type=int, nargs="+", default=[1024, 4096, 8192])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[256, 512, 1024])
    ap.add_argument("--images", type=int, nargs="+", default=[1, 3])
    a = ap.parse_args(argv)
    register_mem_mb, render_mem_mb = requests()
    mp, peaks = [], []
    for n in a.scan_sizes:
        peak = child(MAKE_SCAN, REGISTER, size=n)
        mp.append(2 * n * n / 2**20)  # the scan's images: albedo and displacement
        peaks.append(peak)
        req = register_mem_mb(0.25, mp[-1])
        print(f"register, scan images {n} px ({mp[-1]:.0f} Mpx in all), 512 px bake: peak "
              f"{peak:.0f} MB; request without Snakemake {req:.0f} MB", flush=True)  # fmt: skip
    c0, c1 = fit(mp, peaks)
    print(f"register fit: {c0:.0f} MB + {c1:.1f} MB per megapixel of scan images")
    rows = []
    for r in a.resolutions:
        for k in a.images:
            peak = child(MAKE_TEXTURES, RENDER, res=r, images=k)
            rows.append((r * r / 2**20, k, peak))
            req = render_mem_mb(1.0, r)
            print(f"render, {r} px, {k} image(s), 1024 px textures: peak {peak:.0f} MB; "
                  f"request without Snakemake {req:.0f} MB", flush=True)  # fmt: skip
    for k in a.images:
        c0, c1 = fit([x for x, kk, _ in rows if kk == k], [p for _, kk, p in rows if kk == k])
        print(f"render fit, {k} image(s): {c0:.0f} MB + {c1:.1f} MB per megapixel of image")


if __name__ == "__main__":
    main()
