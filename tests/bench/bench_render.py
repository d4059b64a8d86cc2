"""Benchmark of render shards on the ICT-FaceKit model (prints figures; no timing asserts).

256 px, 16 samples, OpenImageDenoise, true displacement (adaptive subdivision), 2 threads,
variant ``full``. Reports seconds per image, the shard overhead (import + model load +
validation + scene build) against a 50-image shard (extrapolated from the images measured)
and the peak resident memory after every image.

Run: ``.venv/bin/python tests/bench/bench_render.py [n_images] [texture_size]``

``.venv/bin/python tests/bench/bench_render.py --study [n_images]`` instead renders the same
images with the defaults and with each alternative setting (fewer denoising, coarser dicing,
fixed subdivision, no denoising) and with 64 samples as the reference, and prints each
setting's seconds per image, its ratio to the defaults measured in the same run, and the RMSE
of its 8-bit images against the 64-sample ones next to the defaults' (a setting whose error
exceeds the defaults' changes the image beyond the sampling noise).
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time

T0 = time.perf_counter()
import stages.render as R  # noqa: E402 - the import is part of the measured overhead

T_IMPORT = time.perf_counter() - T0

import numpy as np  # noqa: E402

from stages.imageio import write_image  # noqa: E402


def maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(n_images: int = 6, texture_size: int = 1024) -> None:
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from conftest import ict_root

    from stages.facemodel.ict import load_ict

    tmp = Path(tempfile.mkdtemp(prefix="bench_render-"))
    model = load_ict(ict_root(), progress=lambda *_: None)
    model_path = tmp / "face_model.npz"
    model.save(model_path)
    rng = np.random.default_rng(0)
    tex = {}
    for kind in R.TEXTURE_KINDS:
        for t in model.skin_tiles:
            c = 1 if kind.endswith("displacement") else 3
            scale = 0.05 if c == 1 else 0.1
            base = 0.0 if c == 1 else 0.5
            a = base + scale * rng.standard_normal((texture_size, texture_size, c))
            write_image(tmp / f"{kind}.{t}.exr", a.astype(np.float32))
        tex[kind] = str(tmp / f"{kind}.<UDIM>.exr")
    cfg = {"resolution": 256, "samples": 16, "denoise": True, "threads": 2}
    # optional overrides for experiments: BENCH_RENDER_DICING=2 BENCH_RENDER_BUMP=0
    # BENCH_RENDER_DENOISE=0
    # BENCH_RENDER_DENOISE_QUALITY=BALANCED BENCH_RENDER_WORLD_MAP=0
    if os.environ.get("BENCH_RENDER_DICING"):
        cfg["displacement"] = {"dicing_rate": float(os.environ["BENCH_RENDER_DICING"])}
    if os.environ.get("BENCH_RENDER_BUMP"):  # 0: true displacement without the maps' bump
        cfg.setdefault("displacement", {})["bump"] = os.environ["BENCH_RENDER_BUMP"] != "0"
    if os.environ.get("BENCH_RENDER_DENOISE_QUALITY"):  # HIGH | BALANCED | FAST
        cfg["denoise_quality"] = os.environ["BENCH_RENDER_DENOISE_QUALITY"]
    if os.environ.get("BENCH_RENDER_WORLD_MAP"):  # 0: Blender's automatic size
        cfg["lighting"] = {"world_map_resolution": int(os.environ["BENCH_RENDER_WORLD_MAP"])}
    if os.environ.get("BENCH_RENDER_DENOISE"):
        cfg["denoise"] = os.environ["BENCH_RENDER_DENOISE"] == "1"
    rss = []

    def progress(line: str) -> None:
        if "image" in line:
            rss.append(maxrss_mib())
        print(line, flush=True)

    rss_before = maxrss_mib()
    t0 = time.perf_counter()
    res = R.render_shard(
        model_path,
        {"idA": tex},
        tmp / "renders",
        shard=0,
        n_shards=1,
        images_per_shard=n_images,
        variants=["full"],
        seed=0,
        config=cfg,
        progress=progress,
    )
    total = time.perf_counter() - t0
    sec = np.asarray(res["seconds"])
    overhead = T_IMPORT + res["setup_seconds"]
    steady = sec[1:].mean() if len(sec) > 1 else sec[0]
    per_image_all = (total - res["setup_seconds"]) / n_images
    print(
        f"\nICT model, {model.n_vertices} vertices, 256 px, 16 samples, 2 threads, "
        f"textures {texture_size}^2 x {len(model.skin_tiles)} tiles x 6 maps"
    )
    print(f"import stages.render (bpy): {T_IMPORT:.2f} s")
    print(f"model load + validation + scene build: {res['setup_seconds']:.2f} s")
    print(
        f"render seconds per image (render + passes read back): first {sec[0]:.2f}, "
        f"then mean {steady:.2f} (min {sec.min():.2f}, max {sec.max():.2f})"
    )
    print(f"per image incl. sampling, tension, ray casts and writes: {per_image_all:.2f} s")
    est50 = overhead + sec[0] + 49 * per_image_all
    print(
        f"shard overhead {overhead:.2f} s = {100 * overhead / est50:.1f}% of a 50-image shard "
        f"(extrapolated from {n_images} images: {est50:.0f} s)"
    )
    print(
        f"ru_maxrss before shard {rss_before:.0f} MiB; after each image: "
        + ", ".join(f"{r:.0f}" for r in rss)
        + " MiB"
    )
    if len(rss) > 2:
        print(f"ru_maxrss growth image 2 -> {len(rss)}: {rss[-1] - rss[1]:.1f} MiB")


#: --study: setting name -> render config overrides (the defaults first, the reference last).
STUDY = {
    "defaults": {},
    "denoise_quality FAST": {"denoise_quality": "FAST"},
    "no denoising": {"denoise": False},
    "dicing_rate 1.5": {"displacement": {"dicing_rate": 1.5}},
    "dicing_rate 2": {"displacement": {"dicing_rate": 2.0}},
    "fixed subdivision, levels 1": {"displacement": {"method": "fixed", "levels": 1}},
    "fixed subdivision, levels 2": {"displacement": {"method": "fixed", "levels": 2}},
    "64 samples (reference)": {"samples": 64},
}


def _study_images(folder) -> dict:
    from pathlib import Path

    from stages.imageio import read_image

    d = Path(folder) / "full" / "0"
    return {f.name: read_image(f)[..., :3] for f in sorted(d.glob("[0-9]*.png"))}


def study(n_images: int = 5, texture_size: int = 1024) -> None:
    """Every setting of :data:`STUDY` on the same images (see the module docstring)."""
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from conftest import ict_root

    from stages.facemodel.ict import load_ict

    tmp = Path(tempfile.mkdtemp(prefix="bench_render-study-"))
    model = load_ict(ict_root(), progress=lambda *_: None)
    model.save(tmp / "face_model.npz")
    rng = np.random.default_rng(0)
    tex = {}
    for kind in R.TEXTURE_KINDS:
        for t in model.skin_tiles:
            c = 1 if kind.endswith("displacement") else 3
            a = (0.0 if c == 1 else 0.5) + (0.05 if c == 1 else 0.1) * rng.standard_normal(
                (texture_size, texture_size, c)
            )
            write_image(tmp / f"{kind}.{t}.exr", a.astype(np.float32))
        tex[kind] = str(tmp / f"{kind}.<UDIM>.exr")
    base = {"resolution": 256, "samples": 16, "denoise": True, "threads": 2}
    seconds, images = {}, {}
    for name, override in STUDY.items():
        out = tmp / name.replace(" ", "_")
        res = R.render_shard(tmp / "face_model.npz", {"idA": tex}, out, shard=0, n_shards=1,
                             images_per_shard=n_images, variants=["full"], seed=0,
                             config={**base, **override}, progress=lambda *_: None)  # fmt: skip
        sec = np.asarray(res["seconds"])
        seconds[name] = float(sec[1:].mean() if len(sec) > 1 else sec[0])
        images[name] = _study_images(out)
    ref = images["64 samples (reference)"]
    print(f"ICT model, 256 px, 16 samples unless stated, 2 threads, {n_images} images each")
    for name in STUDY:
        line = (
            f"{name}: {seconds[name]:.2f} s per image ({seconds[name] / seconds['defaults']:.2f}x"
        )
        line += " the defaults)"
        if name != "64 samples (reference)":
            err = [np.sqrt(np.mean((images[name][f] - ref[f]) ** 2)) * 255 for f in ref]
            line += f", RMSE against 64 samples {np.mean(err):.2f} of 255"
        print(line, flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--study"]:
        study(*[int(a) for a in sys.argv[2:]])
    else:
        main(*[int(a) for a in sys.argv[1:]])
