"""The wrinkle-signal measurements of the normals ablation, on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from stages.evaluate.normals import angular_error
from stages.evaluate.normals_bound import (
    detail_correlation,
    high_pass,
    main,
    oracle_prediction,
    wrinkle_normal_change,
)


def _tilted(deg: np.ndarray) -> np.ndarray:
    """Unit normals turned from +z towards +x by ``deg`` degrees."""
    r = np.radians(deg)
    return np.stack([np.sin(r), np.zeros_like(r), np.cos(r)], axis=-1)


def _ridges(n=2, size=32, period=6.0, shift=0.0) -> np.ndarray:
    """Normals of vertical folds: a sinusoidal tilt of +-10 degrees along x."""
    x = np.arange(size, dtype=np.float64)
    tilt = 10.0 * np.sin(2 * np.pi * (x - shift) / period)
    return np.broadcast_to(_tilted(tilt)[None, None], (n, size, size, 3)).copy()


def test_wrinkle_normal_change_is_the_angle_between_the_paired_truths():
    base = _tilted(np.zeros((1, 4, 4)))
    deg = np.zeros((1, 4, 4))
    deg[0, :2] = 2.0  # half the pixels turned by 2 degrees
    full = _tilted(deg)
    mask = np.ones((1, 4, 4), bool)
    mask[0, 3, 3] = False
    c = wrinkle_normal_change(base, full, mask)
    assert c["pixels"] == 15
    assert c["mean"] == pytest.approx(2.0 * 8 / 15, abs=1e-6)
    assert c["median"] == pytest.approx(2.0, abs=1e-6)
    assert c["share_over_1"] == pytest.approx(8 / 15)
    assert c["share_over_3"] == 0.0
    assert wrinkle_normal_change(base, full, np.zeros_like(mask))["pixels"] == 0


def test_the_oracle_adds_the_true_change():
    base_true = _tilted(np.zeros((1, 3, 3)))
    full_true = _tilted(np.full((1, 3, 3), 4.0))
    # a perfect base model becomes a perfect full model
    o = oracle_prediction(base_true, base_true, full_true)
    assert angular_error(o, full_true).max() < 1e-6
    # a base model 15 degrees off (across the change) stays about 15 degrees off
    off = np.stack([np.zeros(9), np.full(9, np.sin(np.radians(15))),
                    np.full(9, np.cos(np.radians(15)))], -1).reshape(1, 3, 3, 3)  # fmt: skip
    err = angular_error(oracle_prediction(off, base_true, full_true), full_true)
    assert np.allclose(err, 15.0, atol=0.1)
    assert angular_error(off, full_true).mean() > 15.4  # without the change: sqrt(15^2 + 4^2)


def test_high_pass_keeps_folds_and_ignores_what_lies_outside_the_mask():
    flat = _tilted(np.zeros((1, 20, 20)))
    mask = np.ones((1, 20, 20), bool)
    mask[0, :, 14:] = False
    outside = flat.copy()
    outside[0, :, 14:] = _tilted(np.full((20, 6), 40.0))  # a different surface off the mask
    hp = high_pass(outside, mask, sigma=3.0)
    assert np.abs(hp).max() < 1e-5  # nothing of it leaks into the masked pixels
    folds = high_pass(_ridges(1, 20), np.ones((1, 20, 20), bool), sigma=3.0)
    assert np.abs(folds[..., 0]).max() > 0.05  # a fold tilts x by up to sin(10 deg) = 0.17


def test_detail_correlation_sees_where_the_folds_are():
    true = _ridges()
    face = np.ones(true.shape[:3], bool)
    wrinkle = face.copy()
    wrinkle[1] = False  # the second image has no wrinkle pixels
    same = detail_correlation(true, true, face, wrinkle)
    assert same[0] == pytest.approx(1.0, abs=1e-6)
    assert np.isnan(same[1])
    half = detail_correlation(_ridges(shift=1.5), true, face, wrinkle)  # a quarter period off
    anti = detail_correlation(_ridges(shift=3.0), true, face, wrinkle)  # half a period off
    assert abs(half[0]) < 0.1
    assert anti[0] < -0.9
    smooth = detail_correlation(_tilted(np.zeros(true.shape[:3])), true, face, wrinkle)
    assert np.isnan(smooth[0])  # a prediction without detail has no correlation


def test_main_refuses_a_config_without_the_normals_experiment(tmp_path, capsys, monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    cfg = tmp_path / "off.yaml"
    cfg.write_text("evaluate:\n  normals: {enabled: false}\n")
    assert main(["--configfile", str(cfg)]) == 1
    assert "evaluate.normals.enabled is off" in capsys.readouterr().out


def _write_shard(folder, normals, size=32):
    """A render shard of flat grey images with the given normal map (every pixel skin with a
    compression weight of 1): what ``load_normal_set`` reads."""
    import json

    import pandas as pd

    from stages.imageio import write_image

    folder.mkdir(parents=True)
    names = []
    lm = np.stack(np.meshgrid(np.linspace(6, 26, 17), [8.0, 14, 20, 26]), -1).reshape(-1, 2)[:68]
    for i in range(2):
        stem = folder / f"{i:06d}"
        write_image(f"{stem}.png", np.full((size, size, 3), 0.3 + 0.2 * i))
        write_image(f"{stem}_normal.exr", normals, channels=("N.X", "N.Y", "N.Z"))
        write_image(f"{stem}_seg.png", np.full((size, size), 1 / 255.0))
        np.savez(f"{stem}_weights.npz", image=np.ones((size, size, 2), np.float32))
        (folder / f"{i:06d}_landmarks.json").write_text(json.dumps({"landmarks": lm.tolist()}))
        names.append(f"{i:06d}.png")
    pd.DataFrame({"image": names}).to_csv(folder / "metadata.csv", index=False)


def test_wrinkle_signal_and_the_report_section_on_paired_shards(tmp_path):
    """Paired base / full shards whose normals differ by 2 degrees: the change is measured,
    the oracle costs base nothing, and the normals tables carry the statement."""
    pytest.importorskip("torch")
    from stages.evaluate.normals import (
        evaluate_normals,
        fit_unet,
        load_normal_set,
        save_normals_checkpoint,
    )
    from stages.evaluate.normals_bound import wrinkle_signal
    from stages.report.normals import write_normal_results, write_normals_tables

    size = 32
    _write_shard(tmp_path / "base" / "2-of-2", _tilted(np.zeros((size, size))).astype(np.float32))
    _write_shard(
        tmp_path / "full" / "2-of-2", _tilted(np.full((size, size), 2.0)).astype(np.float32)
    )
    cfg = {"crop_size": 16, "channels": [4, 8], "epochs": 2, "batch_size": 2, "threads": 1}
    data = load_normal_set([tmp_path / "base" / "2-of-2"], 16, lambda *a: None)
    model, _ = fit_unet(data, cfg, seed=0, progress=lambda *a: None)
    ckpt = tmp_path / "base.pt"
    save_normals_checkpoint(ckpt, model)
    sig = wrinkle_signal([tmp_path / "base" / "2-of-2"], [tmp_path / "full" / "2-of-2"], ckpt, cfg)
    assert sig["images"] == 2 and sig["change"]["pixels"] > 50
    assert sig["change"]["mean"] == pytest.approx(2.0, abs=0.05)
    assert np.isfinite(sig["oracle"]["difference"]["mean"])
    assert "2.00 deg on average" in sig["sentence"]
    # a model that predicts the base truth exactly: 2 degrees off the full truth, the oracle 0
    import torch

    from stages.evaluate.normals_bound import oracle_gain

    class Flat(torch.nn.Module):
        def forward(self, x):
            out = torch.zeros(x.shape[0], 3, *x.shape[2:])
            out[:, 2] = 1.0
            return out

    full = load_normal_set([tmp_path / "full" / "2-of-2"], 16, lambda *a: None)
    g = oracle_gain(Flat(), data, full)
    assert g["base"] == pytest.approx(2.0, abs=0.05) and g["oracle"] < 0.05
    assert g["difference"]["mean"] == pytest.approx(-2.0, abs=0.05)
    with pytest.raises(ValueError, match="different images"):
        oracle_gain(Flat(), data, dict(full, names=["x/1.png", "x/2.png"]))
    sets = {"renders_base": [tmp_path / "base" / "2-of-2"]}
    rows, per_image = evaluate_normals(ckpt, sets, cfg, progress=lambda *a: None)
    write_normal_results("base", rows, per_image, tmp_path / "b.csv", tmp_path / "b_pi.csv")
    html, md = tmp_path / "normals.html", tmp_path / "normals.md"
    write_normals_tables([tmp_path / "b.csv"], [tmp_path / "b_pi.csv"], html, md,
                         progress=lambda *a: None, signal=sig["sentence"])  # fmt: skip
    text = md.read_text()
    assert "## What the wrinkles can change" in text and sig["sentence"] in text
    assert "What the wrinkles can change" in html.read_text()
