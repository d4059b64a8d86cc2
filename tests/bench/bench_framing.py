"""What a render keeps of the true wrinkles: framing, resolution, denoiser, dicing and samples.

The simulator's own textures of one identity (:class:`stages.simulate.expression_truth.IdentityTruth`)
are rendered for strong expressions twice with one pose, camera, light and seed: ``truth`` (the
expression's albedo and displacement) and ``true_neutral`` (its clean neutral textures on the
same mesh). Their difference is the true wrinkles' own change in the pixels, with nothing of the
pipeline in it. Measured on the **wrinkle pixels** (face pixels whose rendered compression
weight is at least 0.3, from the ``_weights`` pass, with the demo config's tension):

* ``normal_deg``: mean angle between the two renders' camera-space normals (and its p95);
* ``colour_p99``: p99 of the largest sRGB channel change, in 8-bit levels;
* ``mm_px``: the pixel footprint on the skin at the face centre (``mm_per_pixel``).

Part 1 sweeps framing (``head``, the demo's whole-head framing, and ``face``) and resolution
(192, 256, 512 px) at the render defaults. Part 2 holds the production framing (face, 512 px)
and changes one setting at a time from the defaults: the denoiser off, samples 4 and 64,
dicing rate 2 and 4; each against a 128-sample, undenoised, dicing-0.5 reference rendered in
the same run. ``kept_normal`` / ``kept_colour`` are the least-squares gain of the setting's
wrinkle change on the reference's (1: all of it kept) and ``r_normal`` / ``r_colour`` their
correlation (1: the same pattern).

Run: ``.venv/bin/python tests/bench/bench_framing.py [--texture-size N] [--quick]``
(``--quick``: part 1 only; ``--keep DIR``: keep the renders). Prints one table row per setting; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from stages.evaluate.fidelity import change_metrics, face_mask
from stages.facemodel.demo.build import build_demo_model
from stages.facemodel.expressions import DEFAULT_POSED_EXPRESSIONS, NOVEL_EXPRESSIONS
from stages.imageio import read_image, srgb_to_linear, write_image
from stages.render.config import TEXTURE_KINDS, resolve_config
from stages.render.images import render_images
from stages.render.job import RenderJob, StagedTextures
from stages.render.sampling import sample_params
from stages.simulate.expression_truth import IdentityTruth

#: The expressions measured: a scanned kind with forehead folds, one with glabella and mouth
#: folds, and a mix no scan holds.
EXPRESSIONS = {
    "surprise": DEFAULT_POSED_EXPRESSIONS["surprise"],
    "frown": DEFAULT_POSED_EXPRESSIONS["frown"],
    "brow_raise_smile": NOVEL_EXPRESSIONS["brow_raise_smile"],
}
OUTPUTS = ("image", "normal", "segmentation", "landmarks", "weights")
COMPRESSED = 0.3  # wrinkle pixels: rendered compression weight at least this


def _maps(albedo: dict, displacement: dict, folder: Path, tiles) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for t in tiles:
        write_image(folder / f"albedo.{t}.exr", albedo[t], dtype="float")
        write_image(folder / f"displacement.{t}.exr", displacement[t], dtype="float")
    for kind in TEXTURE_KINDS:
        key = "displacement" if kind.endswith("displacement") else "albedo"
        out[kind] = {t: str(folder / f"{key}.{t}.exr") for t in tiles}
    return out


def _render(model, cfg: dict, cases: list, out: Path) -> dict:
    """Render every case's truth and true_neutral into ``out/<view>``; case -> view -> stem."""
    folders = {view: out / view for view in ("truth", "true_neutral")}
    for f in folders.values():
        f.mkdir(parents=True, exist_ok=True)
    with RenderJob(model, cfg, stage=out / ".stage", log=lambda *_: None) as job:
        job.open_scene()
        for name, truth, maps in cases:
            p = sample_params(model, ["bench"], 7, 0, cfg)
            p.update(head_yaw=0.0, head_pitch=0.0, head_roll=0.0, camera_yaw=10.0,
                     camera_pitch=5.0)  # fmt: skip
            for view in ("truth", "true_neutral"):
                staged = StagedTextures((view, name), maps[view], str(out / ".stage" / view / name))
                spec = job.posed_spec(p, truth.neutral_vertices, truth.vertices, staged,
                                      stem=name, info=dict(p))  # fmt: skip
                done = render_images(job.scene, model, [spec], {"base": folders[view]},
                                     outputs=OUTPUTS, describe=lambda *a: "",
                                     progress=lambda *_: None)  # fmt: skip
                mm = done["images"][0]["info"]["mm_per_pixel"]
    return {"folders": folders, "mm_per_pixel": mm}


def _read(folder: Path, stem: str) -> dict:
    seg = np.rint(read_image(folder / f"{stem}_seg.png")[..., 0] * 255.0).astype(np.int64)
    srgb = read_image(folder / f"{stem}.png")[..., :3]
    with np.load(folder / f"{stem}_weights.npz") as w:
        comp = np.asarray(w["image"], np.float64)[..., 0]
    return {"normal": read_image(folder / f"{stem}_normal.exr"), "srgb": srgb,
            "colour": srgb_to_linear(srgb), "seg": seg, "compression": comp}  # fmt: skip


def _change(rendered: dict, stem: str):
    t = _read(rendered["folders"]["truth"], stem)
    n = _read(rendered["folders"]["true_neutral"], stem)
    mask = face_mask(t["seg"]) & face_mask(n["seg"]) & (t["compression"] >= COMPRESSED)
    return t, n, mask


def _signal(rendered: dict, stem: str) -> dict:
    t, n, mask = _change(rendered, stem)
    dot = np.clip((t["normal"][mask] * n["normal"][mask]).sum(-1), -1.0, 1.0)
    deg = np.degrees(np.arccos(dot))
    colour = np.abs(t["srgb"] - n["srgb"]).max(-1)[mask] * 255.0
    return {"pixels": int(mask.sum()), "normal_deg": float(deg.mean()),
            "normal_p95": float(np.percentile(deg, 95)),
            "colour_p99": float(np.percentile(colour, 99))}  # fmt: skip


def _kept(rendered: dict, reference: dict, stem: str) -> dict:
    t, n, mask = _change(rendered, stem)
    rt, rn, rmask = _change(reference, stem)
    mask = mask & rmask
    out = {}
    for what in ("normal", "colour"):
        # the setting's change (t - n) against the reference's (rt - rn): base n, truth n + ref
        m = change_metrics(n[what], t[what], n[what] + (rt[what] - rn[what]), mask)
        out[f"kept_{what}"], out[f"r_{what}"] = m["gain"], m["correlation"]
    return out


def _row(label: str, values: dict) -> str:
    cells = [f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in values.items()]
    return f"{label:<34} " + "  ".join(cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--texture-size", type=int, default=2048)
    ap.add_argument("--quick", action="store_true", help="part 1 only")
    ap.add_argument("--keep", help="copy the renders into this folder")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_framing-"))
    try:
        model = build_demo_model(1)
        person = IdentityTruth(model, seed=0, identity_index=0, texture_size=args.texture_size)
        tiles = list(model.skin_tiles)
        cases, neutral = [], None
        for name, weights in EXPRESSIONS.items():
            truth = person.expression(weights)
            if neutral is None:
                neutral = _maps(truth.neutral_albedo, truth.neutral_displacement,
                                tmp / "maps" / "neutral", tiles)  # fmt: skip
            own = _maps(truth.albedo, truth.displacement, tmp / "maps" / name, tiles)
            cases.append((name, truth, {"truth": own, "true_neutral": neutral}))
        print(f"demo identity, texture {args.texture_size} px, wrinkle pixels: compression "
              f">= {COMPRESSED}; {os.cpu_count()} CPUs")  # fmt: skip

        with open(Path(__file__).resolve().parents[2] / "config" / "config.yaml") as fh:
            tension = yaml.safe_load(fh)["tension"]  # the demo's, as the workflow passes it

        def run(label, overrides):
            cfg = resolve_config({"threads": 2, "tension": tension, **overrides})
            t0 = time.perf_counter()
            rendered = _render(model, cfg, cases, tmp / label)
            seconds = (time.perf_counter() - t0) / (2 * len(cases))
            return rendered, seconds

        print("part 1: framing and resolution at the render defaults")
        for mode in ("head", "face"):
            for res in (192, 256, 512):
                label = f"{mode} {res} px"
                rendered, sec = run(label.replace(" ", "_"),
                                    {"resolution": res, "framing": {"mode": mode}})  # fmt: skip
                for stem in EXPRESSIONS:
                    values = {"mm_px": rendered["mm_per_pixel"], **_signal(rendered, stem)}
                    print(_row(f"{label} {stem}", values), flush=True)
                print(f"  {sec:.1f} s per render", flush=True)
        if args.quick:
            return
        print("part 2: face framing, 512 px: one setting at a time against the reference")
        face = {"resolution": 512, "framing": {"mode": "face"}}
        reference, _ = run("reference", {**face, "samples": 128, "denoise": False,
                                         "displacement": {"dicing_rate": 0.5}})  # fmt: skip
        settings = {
            "defaults (16 spp, denoised, dicing 1)": {},
            "denoiser off": {"denoise": False},
            "samples 4": {"samples": 4},
            "samples 64": {"samples": 64},
            "dicing 2": {"displacement": {"dicing_rate": 2.0}},
            "dicing 4": {"displacement": {"dicing_rate": 4.0}},
        }
        for stem in EXPRESSIONS:
            print(_row(f"reference {stem}", _signal(reference, stem)), flush=True)
        for label, over in settings.items():
            rendered, sec = run(label.split(" (")[0].replace(" ", "_"), {**face, **over})
            for stem in EXPRESSIONS:
                print(_row(f"{label} {stem}", {**_signal(rendered, stem),
                                               **_kept(rendered, reference, stem)}), flush=True)  # fmt: skip
            print(f"  {sec:.1f} s per render", flush=True)
    finally:
        if args.keep:
            shutil.copytree(tmp, args.keep, dirs_exist_ok=True,
                            ignore=shutil.ignore_patterns("maps", ".stage"))  # fmt: skip
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
