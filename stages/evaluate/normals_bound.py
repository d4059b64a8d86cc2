"""How much the wrinkles can show in the normals metrics: measured on a finished ablation run.

The ablation asks whether a U-Net trained on wrinkled renders (``full``) predicts the normals of
wrinkled faces better than one trained without them (``base``). Before reading its tables this
module measures what the wrinkles can contribute at all, at the crops the U-Nets see:

* **The wrinkles' own normal change.** The ``base`` and ``full`` renders of a held-out image
  share face, pose, camera and light and differ only by the wrinkle maps, so the angle between
  their true normals is exactly the normal change the wrinkles make
  (:func:`wrinkle_normal_change`).
* **An oracle.** ``base``'s prediction with the true change added at every pixel
  (:func:`oracle_prediction`): what a model as good as ``base`` that also knew the wrinkles
  exactly would score. Its gain over ``base`` bounds what any ``full`` model can gain on the
  mean angular error at this size.
* **A detail metric.** The correlation of the high-pass parts of the predicted and the true
  normals on the wrinkle pixels (:func:`detail_correlation`, a Gaussian of ``sigma`` crop
  pixels, normalised within the face pixels so the background does not leak in): a metric of
  the high-frequency detail alone, which the mean angular error, dominated by the low-frequency
  shape error, hides. Given for every variant with the paired interval against ``base``.

Run ``python -m stages.evaluate.normals_bound --configfile config/ablation.yaml
[--change-sizes 256 384]`` after the ablation (it reads the renders, the real-analog set and
the trained U-Nets of the run).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import yaml
from scipy.ndimage import gaussian_filter
from snakemake.utils import update_config  # the merge of snakemake's --configfile

from stages.evaluate.normals import (
    angular_error,
    load_normal_set,
    load_normals_checkpoint,
    normal_metrics,
    predict_normals,
    resolve_normals,
)
from stages.evaluate.renders import split_shards
from stages.evaluate.stats import paired_difference
from stages.layout import ANALOG, RESULTS, render_shard

__all__ = [
    "wrinkle_normal_change",
    "oracle_prediction",
    "oracle_gain",
    "wrinkle_signal",
    "high_pass",
    "detail_correlation",
]

#: The Gaussian of the detail metric's high-pass, in crop pixels.
DETAIL_SIGMA = 3.0


def _unit(n: np.ndarray) -> np.ndarray:
    n = np.asarray(n, np.float64)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def wrinkle_normal_change(base_true, full_true, mask) -> dict:
    """Angles (degrees) between the true normals of paired renders at the ``mask`` pixels.

    Returns
    -------
    dict: ``pixels``, ``mean``, ``median``, ``p95`` and ``share_over_1`` / ``share_over_3``
    (the share of the pixels turned by more than 1 and 3 degrees).
    """
    mask = np.asarray(mask, bool)
    a = angular_error(full_true, base_true)[mask]
    if not a.size:
        nan = float("nan")
        return {"pixels": 0, "mean": nan, "median": nan, "p95": nan,
                "share_over_1": nan, "share_over_3": nan}  # fmt: skip
    return {
        "pixels": int(a.size),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "share_over_1": float((a > 1.0).mean()),
        "share_over_3": float((a > 3.0).mean()),
    }


def oracle_prediction(pred, base_true, full_true) -> np.ndarray:
    """``pred`` with the true wrinkle change ``full_true - base_true`` added, renormalised."""
    return _unit(np.asarray(pred, np.float64) + _unit(full_true) - _unit(base_true))


def high_pass(normals, mask, sigma: float = DETAIL_SIGMA) -> np.ndarray:
    """Normals (N, S, S, 3) minus their Gaussian mean over the ``mask`` (N, S, S) pixels.

    A normalised convolution (the blurred masked normals over the blurred mask), so pixels
    outside the mask do not pull the mean; zero outside the mask. SciPy's Gaussian filter over
    the image axes of the whole stack (mirrored borders, as OpenCV's default).
    """
    n = np.asarray(normals, np.float32)
    w = np.asarray(mask, bool).astype(np.float32)
    s = float(sigma)
    den = gaussian_filter(w, (0.0, s, s), mode="mirror")
    num = gaussian_filter(n * w[..., None], (0.0, s, s, 0.0), mode="mirror")
    mean = num / np.maximum(den, 1e-6)[..., None]
    return np.where(w[..., None] > 0, n - mean, 0.0).astype(np.float32)


def detail_correlation(pred, true, face, wrinkle, sigma: float = DETAIL_SIGMA) -> np.ndarray:
    """Per image: corr of the high-pass predicted and true normals over the wrinkle pixels.

    The high-pass is taken within the face pixels (:func:`high_pass`); the correlation is the
    cosine of the stacked x, y, z detail vectors (they have mean zero by construction). NaN for
    an image without wrinkle pixels or without detail.
    """
    hp, ht = high_pass(pred, face, sigma), high_pass(true, face, sigma)
    w = np.asarray(wrinkle, bool)[..., None]
    num = (hp * ht * w).sum(axis=(1, 2, 3), dtype=np.float64)
    den = np.sqrt(
        (hp * hp * w).sum(axis=(1, 2, 3), dtype=np.float64)
        * (ht * ht * w).sum(axis=(1, 2, 3), dtype=np.float64)
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _fmt(d: dict) -> str:
    return f"{d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}] (n {d['n']})"


def _change_line(b: dict, f: dict, size: int) -> tuple[dict, str]:
    c = wrinkle_normal_change(b["normals"], f["normals"], f["wrinkle"])
    return c, (
        f"held-out renders ({len(f['names'])} images, {size} px crops): the wrinkles turn the "
        f"true normals of the {c['pixels']} wrinkle pixels by {c['mean']:.2f} deg on average "
        f"(median {c['median']:.2f}, p95 {c['p95']:.2f}; {100 * c['share_over_1']:.1f} % over "
        f"1 deg, {100 * c['share_over_3']:.1f} % over 3 deg)"
    )


def oracle_gain(base_model, base_set: dict, full_set: dict) -> dict:
    """``base``'s and the oracle's mean errors on the wrinkle pixels of the full renders.

    ``base_set`` and ``full_set`` are :func:`~stages.evaluate.normals.load_normal_set` results
    of the same held-out images rendered as ``base`` and as ``full``.

    Returns
    -------
    dict: ``base`` and ``oracle`` (mean errors over the images, degrees) and ``difference``
    (oracle - base, :func:`~stages.evaluate.stats.paired_difference`).
    """
    if list(base_set["names"]) != list(full_set["names"]):  # "<shard>/<image>", paired
        raise ValueError("oracle_gain: the base and full sets hold different images")
    truth = full_set["normals"]
    pb = predict_normals(base_model, full_set["images"])
    po = oracle_prediction(pb, base_set["normals"], truth)
    face, wrinkle = full_set["face"], full_set["wrinkle"]
    e_base = normal_metrics(pb, truth, face, wrinkle)["mean_wrinkle"]  # per image, as the tables
    e_oracle = normal_metrics(po, truth, face, wrinkle)["mean_wrinkle"]
    return {
        "base": float(np.nanmean(e_base)),
        "oracle": float(np.nanmean(e_oracle)),
        "difference": paired_difference(e_oracle, e_base),
    }


def wrinkle_signal(base_folders, full_folders, base_checkpoint, cfg: dict) -> dict:
    """The wrinkles' normal change and the oracle bound on paired held-out shard folders.

    Returns
    -------
    dict: ``change`` (:func:`wrinkle_normal_change`), ``oracle`` (:func:`oracle_gain`),
    ``images``, ``crop_size`` and ``sentence``, a plain statement of both for the report.
    """
    cfg = resolve_normals(cfg)
    size, quiet = int(cfg["crop_size"]), (lambda *a: None)
    b = load_normal_set(base_folders, size, quiet, cfg["margin"])
    f = load_normal_set(full_folders, size, quiet, cfg["margin"])
    change = wrinkle_normal_change(b["normals"], f["normals"], f["wrinkle"])
    oracle = oracle_gain(load_normals_checkpoint(os.fspath(base_checkpoint))[0], b, f)
    d = oracle["difference"]
    sentence = (
        f"On the {len(f['names'])} held-out images, base and full "
        f"renders share everything but the wrinkles, which turn the true normals of the wrinkle "
        f"pixels by {change['mean']:.2f} deg on average (95th percentile {change['p95']:.2f}) at "
        f"{size} px crops. base's prediction with that true change added (an oracle that knows "
        f"the wrinkles exactly) has a mean error on those pixels of {oracle['oracle']:.2f} deg "
        f"against base's {oracle['base']:.2f} ({d['mean']:+.2f} [{d['low']:+.2f}, "
        f"{d['high']:+.2f}]): what a model as good as base gains on this metric by knowing the "
        "wrinkles."
    )
    return {"change": change, "oracle": oracle, "images": len(f["names"]), "crop_size": size,
            "sentence": sentence}  # fmt: skip


def report(
    config: dict,
    variants=("base", "displacement_only", "full"),
    change_sizes=(),
    progress=print,
) -> dict:
    """Every figure of the module docstring for a finished run of ``config``, printed.

    ``change_sizes``: further crop sizes at which to measure the wrinkles' normal change (the
    models are tested at the config's ``crop_size`` only).
    """
    ev = config.get("evaluate", {})
    cfg = resolve_normals({k: v for k, v in ev.get("normals", {}).items() if k != "enabled"})
    count = int(config.get("render_shards", {}).get("count", 2))
    items = [f"{i}-of-{count}" for i in range(1, count + 1)]
    _, test = split_shards(items, int(ev.get("test_shards", 1)))
    size, margin = int(cfg["crop_size"]), cfg["margin"]
    quiet = lambda *a: None  # noqa: E731

    def held(s: int) -> tuple[dict, dict]:
        return tuple(load_normal_set([render_shard(v, t) for t in test], s, quiet, margin)
                     for v in ("base", "full"))  # fmt: skip

    b, f = held(size)
    change, line = _change_line(b, f, size)
    progress(line)
    for s in change_sizes:
        progress(_change_line(*held(int(s)), int(s))[1])
    models = {v: load_normals_checkpoint(os.path.join(RESULTS, "normals", v, "model.pt"))[0]
              for v in variants}  # fmt: skip
    oracle = oracle_gain(models["base"], b, f)
    progress(
        f"mean error on the wrinkle pixels of the held-out full renders: base "
        f"{oracle['base']:.2f} deg, oracle (base + the true change) {oracle['oracle']:.2f}; "
        f"oracle - base {_fmt(oracle['difference'])}"
    )
    out = {"change": change, "oracle": oracle, "detail": {}}
    sets = {"held-out full renders": f,
            "real_analog": load_normal_set([ANALOG], size, quiet, margin)}  # fmt: skip
    for name, data in sets.items():
        corr = {v: detail_correlation(predict_normals(m, data["images"]), data["normals"],
                                      data["face"], data["wrinkle"]) for v, m in models.items()}  # fmt: skip
        means = ", ".join(f"{v} {np.nanmean(c):.3f}" for v, c in corr.items())
        progress(
            f"{name}: detail correlation on wrinkle pixels (sigma {DETAIL_SIGMA:g} px): {means}"
        )
        for v in variants[1:]:
            d = paired_difference(corr[v], corr["base"])
            out["detail"][(name, v)] = d
            progress(f"  {v} - base: {_fmt(d)}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m stages.evaluate.normals_bound", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--configfile", nargs="+", default=["config/config.yaml"],
                    help="the run's config files, as given to snakemake (later ones win)")  # fmt: skip
    ap.add_argument("--change-sizes", nargs="*", type=int, default=[],
                    help="further crop sizes at which to measure the wrinkles' normal change")  # fmt: skip
    a = ap.parse_args(argv)
    config: dict = {}
    for path in dict.fromkeys(["config/config.yaml", *a.configfile]):
        with open(path, encoding="utf-8") as fh:
            update_config(config, yaml.safe_load(fh) or {})
    if not config.get("evaluate", {}).get("normals", {}).get("enabled"):
        print("evaluate.normals.enabled is off in this config: no normals U-Nets to measure")
        return 1
    report(config, change_sizes=a.change_sizes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
