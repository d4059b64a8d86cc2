"""What a user's render shards show of the wrinkles, at a framing: colour and normal change.

Renders shards of the ``base`` and ``full`` variants from a finished run's texture pool (the
pipeline's own wrinkle maps) at the render settings of a config (by default the production
framing of ``config/paper.yaml``: 512 px, face-framed), and measures per image, on its face
pixels (skin, brows, lips):

* ``strong``: the share of face pixels with a compression weight >= 0.5 (the ``_weights``
  pass); an image with ``strong >= 0.10`` is a strong-compression image;
* ``colour_p99``: p99 of ``|full - base|`` (largest sRGB channel, 8-bit levels);
* ``normal_deg``: the mean angle between the ``full`` and ``base`` camera normals on the
  compressed face pixels (weight >= 0.3), and its p95.

Run after ``make all``:
``.venv/bin/python tests/bench/bench_shard_wrinkles.py [--images N] [--config FILE]``
(``--config``: a YAML file whose ``render`` section is laid over the demo config's). Prints one
row per image and the medians over the strong-compression images; nothing is asserted.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import yaml

from stages.evaluate.fidelity import face_mask
from stages.imageio import read_image
from stages.pool import read_pool
from stages.render import render_shard
from stages.render.config import with_overrides

ROOT = Path(__file__).resolve().parents[2]


def _load(folder: Path, stem: str) -> dict:
    seg = np.rint(read_image(folder / f"{stem}_seg.png")[..., 0] * 255.0).astype(np.int64)
    with np.load(folder / f"{stem}_weights.npz") as w:
        comp = np.asarray(w["image"], np.float64)[..., 0]
    return {"srgb": read_image(folder / f"{stem}.png")[..., :3],
            "normal": read_image(folder / f"{stem}_normal.exr"), "seg": seg, "comp": comp}  # fmt: skip


def measure(base_dir: Path, full_dir: Path) -> list[dict]:
    """One row per image of a shard (stems from the ``full`` folder)."""
    rows = []
    for npz in sorted(full_dir.glob("*_weights.npz")):
        stem = npz.name.removesuffix("_weights.npz")
        b, f = _load(base_dir, stem), _load(full_dir, stem)
        face = face_mask(f["seg"]) & face_mask(b["seg"])
        if not face.any():
            continue
        colour = np.abs(f["srgb"] - b["srgb"]).max(-1)[face] * 255.0
        comp = face & (f["comp"] >= 0.3)
        dot = np.clip((f["normal"][comp] * b["normal"][comp]).sum(-1), -1.0, 1.0)
        deg = np.degrees(np.arccos(dot)) if comp.any() else np.array([np.nan])
        rows.append({"image": stem, "strong": float(np.mean(f["comp"][face] >= 0.5)),
                     "colour_p99": float(np.percentile(colour, 99)),
                     "normal_deg": float(np.mean(deg)), "normal_p95": float(np.percentile(deg, 95)),
                     "face_pixels": int(face.sum())})  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--config", default=None, help="YAML with a render section (default: paper)")
    ap.add_argument("--seed", type=int, default=42)
    args = ap.parse_args()
    demo = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    extra_path = Path(args.config) if args.config else ROOT / "config" / "paper.yaml"
    extra = yaml.safe_load(extra_path.read_text())["render"]
    config = with_overrides(demo["render"], extra)
    config["tension"] = demo["tension"]  # as the workflow passes it
    config["threads"] = 2
    pool = read_pool(ROOT / "results" / "renders" / "texture_pool.json")
    tmp = Path(tempfile.mkdtemp(prefix="bench_shard_wrinkles-"))
    try:
        render_shard(ROOT / "results" / "model" / "face_model.npz", pool, tmp, shard=0,
                     n_shards=1, images_per_shard=args.images, variants=["base", "full"],
                     shard_name="1-of-1",
                     seed=args.seed, config=config, progress=lambda *_: None)  # fmt: skip
        rows = measure(tmp / "base" / "1-of-1", tmp / "full" / "1-of-1")
        print(f"render {extra} over the demo's; {len(rows)} images")
        for r in rows:
            print("  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in r.items()))  # fmt: skip
        strong = [r for r in rows if r["strong"] >= 0.10]
        print(f"strong-compression images (>= 10 % of face pixels at weight >= 0.5): {len(strong)}")
        for key in ("colour_p99", "normal_deg", "normal_p95"):
            v = np.array([r[key] for r in strong]) if strong else np.array([np.nan])
            print(f"  {key}: median {np.median(v):.2f}, min {np.min(v):.2f}, max {np.max(v):.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
