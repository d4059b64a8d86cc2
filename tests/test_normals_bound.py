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
