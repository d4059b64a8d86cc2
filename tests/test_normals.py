"""The normals experiment: U-Net shapes and overfit, deterministic checkpoints, angular
metrics against hand-computed cases, and true displacement in the real-analog normals."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stages.errors import InputError  # noqa: E402
from stages.evaluate.normals import (  # noqa: E402
    UNet,
    angular_error,
    fit_unet,
    load_normals_checkpoint,
    normal_metrics,
    predict_normals,
    resolve_normals,
    save_normals_checkpoint,
)


def test_unet_shapes_and_unit_output():
    net = UNet([4, 8, 16])
    y = net(torch.zeros(2, 3, 32, 32))
    assert y.shape == (2, 3, 32, 32)
    for opts in ({"coords": True}, {"batch_norm": True}):
        assert UNet([4, 8, 16], **opts)(torch.zeros(2, 3, 32, 32)).shape == (2, 3, 32, 32)
    np.testing.assert_allclose(torch.linalg.vector_norm(y, dim=1).detach().numpy(), 1.0, atol=1e-5)
    with pytest.raises(InputError, match="channels"):
        UNet([8])
    with pytest.raises(InputError, match="divisible by 4"):
        resolve_normals({"crop_size": 30, "channels": [4, 8, 16]})
    with pytest.raises(InputError, match="unknown keys"):
        resolve_normals({"depth": 3})


def test_angular_error_hand_computed():
    z = np.array([0.0, 0.0, 1.0])
    assert angular_error(z, z) == pytest.approx(0.0)
    assert angular_error(np.array([1.0, 0.0, 0.0]), z) == pytest.approx(90.0)
    assert angular_error(np.array([0.0, 1.0, 1.0]), z) == pytest.approx(45.0)
    assert angular_error(-z, 3 * z) == pytest.approx(180.0)  # unnormalised input is fine
    # per image: 4 face pixels at 0, 10, 20, 40 degrees, the 40-degree one a wrinkle pixel
    ang = np.radians([0.0, 10.0, 20.0, 40.0])
    pred = np.stack([np.sin(ang), np.zeros(4), np.cos(ang)], -1).reshape(1, 2, 2, 3)
    true = np.broadcast_to(z, pred.shape)
    face = np.ones((1, 2, 2), bool)
    wrinkle = np.array([[[False, False], [False, True]]])
    m = normal_metrics(pred, true, face, wrinkle)
    assert m["mean_face"][0] == pytest.approx(17.5)
    assert m["within_11.25_face"][0] == pytest.approx(0.5)
    assert m["within_22.5_face"][0] == pytest.approx(0.75)
    assert m["within_30_face"][0] == pytest.approx(0.75)
    assert m["mean_wrinkle"][0] == pytest.approx(40.0) and m["within_30_wrinkle"][0] == 0.0
    none = normal_metrics(pred, true, face, np.zeros_like(wrinkle))
    assert math.isnan(none["mean_wrinkle"][0])


def _toy_set(n=6, size=32, seed=0):
    """Shaded bumps: each image is a bump's normals lit from three fixed directions (one per
    colour channel), so the normals are a learnable function of the image."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1) * 2 - 1
    lights = np.array([[0.5, 0.0, 0.87], [0.0, 0.5, 0.87], [-0.35, -0.35, 0.87]])
    normals, images = [], []
    for _ in range(n):
        cx, cy = rng.uniform(-0.3, 0.3, 2)
        h = 0.8 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 0.3)  # a bump's height field
        gy, gx = np.gradient(h, 2.0 / (size - 1))
        nrm = np.stack([-gx, -gy, np.ones_like(h)], -1)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        normals.append(nrm)
        images.append(np.clip(nrm @ lights.T, 0, 1).transpose(2, 0, 1))
    face = np.broadcast_to((xx**2 + yy**2) < 0.8, (n, size, size)).copy()
    return {
        "images": np.stack(images).astype(np.float32),
        "normals": np.stack(normals).astype(np.float32),
        "face": face,
        "wrinkle": face & (xx > 0.3),
        "names": [str(i) for i in range(n)],
    }


def test_unet_overfits_a_tiny_set():
    data = _toy_set()
    cfg = {"crop_size": 32, "channels": [8, 16], "epochs": 60, "batch_size": 3,
           "learning_rate": 5e-3, "threads": 1}  # fmt: skip
    model, losses = fit_unet(data, cfg, seed=0, progress=lambda *_: None)
    pred = predict_normals(model, data["images"])
    m = normal_metrics(pred, data["normals"], data["face"], data["wrinkle"])
    assert losses[-1] < 0.2 * losses[0]
    assert np.nanmean(m["mean_face"]) < 8.0, np.nanmean(m["mean_face"])


def test_coordinate_channels_tell_the_network_where_it_is(tmp_path):
    """Normals that depend on the position alone (a dome) under an image that carries no
    shape (noise): with the position channels the U-Net learns them, without them it cannot
    (its receptive field does not reach the crop's border from the centre)."""
    rng = np.random.default_rng(0)
    size, n = 32, 6
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1) * 2 - 1
    dome = np.stack([0.8 * xx, 0.8 * yy, np.ones_like(xx)], -1)
    dome /= np.linalg.norm(dome, axis=-1, keepdims=True)
    face = np.ones((n, size, size), bool)
    data = {"images": rng.uniform(0.4, 0.6, (n, 3, size, size)).astype(np.float32),
            "normals": np.broadcast_to(dome, (n, size, size, 3)).astype(np.float32),
            "face": face, "wrinkle": face, "names": [str(i) for i in range(n)]}  # fmt: skip
    err = {}
    for coords in (False, True):
        cfg = {"crop_size": size, "channels": [4, 8], "epochs": 120, "batch_size": 3,
               "learning_rate": 5e-3, "threads": 1, "coords": coords}  # fmt: skip
        model, _ = fit_unet(data, cfg, seed=0, progress=lambda *_: None)
        assert model.coords is coords
        pred = predict_normals(model, data["images"])
        err[coords] = float(angular_error(pred, data["normals"]).mean())
        save_normals_checkpoint(tmp_path / "m.pt", model)
        again, _ = load_normals_checkpoint(tmp_path / "m.pt")
        assert again.coords is coords
        np.testing.assert_array_equal(predict_normals(again, data["images"]), pred)
    assert err[True] < 12.0 and err[True] < 0.4 * err[False], err


@pytest.mark.parametrize("options", [{}, {"coords": True, "batch_norm": True}])
def test_same_config_gives_byte_identical_checkpoints(tmp_path, options):
    data = _toy_set(n=4, size=16)
    cfg = {"crop_size": 16, "channels": [4, 8], "epochs": 3, "batch_size": 2, "threads": 1,
           **options}  # fmt: skip
    paths = []
    for k in range(2):
        model, _ = fit_unet(data, cfg, seed=3, progress=lambda *_: None)
        path = tmp_path / f"m{k}.pt"
        save_normals_checkpoint(path, model, meta={"seed": 3})
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    model, meta = load_normals_checkpoint(paths[0])
    assert meta == {"seed": 3} and model.channels == [4, 8]
    assert model.batch_norm is bool(options.get("batch_norm")) and not model.training
    np.testing.assert_array_equal(
        predict_normals(model, data["images"]), predict_normals(fit_unet(data, cfg, seed=3,
        progress=lambda *_: None)[0], data["images"]),
    )  # fmt: skip
    other, _ = fit_unet(data, cfg, seed=4, progress=lambda *_: None)
    save_normals_checkpoint(tmp_path / "other.pt", other)
    assert (tmp_path / "other.pt").read_bytes() != paths[0].read_bytes()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="bad.pt"):
        load_normals_checkpoint(bad)


@pytest.mark.slow
def test_real_analog_normals_hold_the_true_displacement(demo_model, tmp_path):
    """The real-analog normals come from the true meshes with their true displacement: the
    same scan rendered with the displacement switched off gives other normals exactly where
    the true wrinkle displacement is, and nearly the same normals elsewhere. Without the bump
    of the maps (true displacement alone) the pass shows the micropolygons' flat facets
    everywhere instead, and the folds drown in them."""
    from stages.evaluate.normals import load_normal_set
    from stages.render.analog import render_analog
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    simulate_identity(
        demo_model, "id000", tmp_path / "scans", seed=5, identity_index=0, texture_size=256,
        expressions={"surprise": DEFAULT_POSED_EXPRESSIONS["surprise"]}, progress=lambda *_: None,
    )  # fmt: skip
    sets = {}
    for name, scale, bump in (("true", 1.0, True), ("flat", 0.0, True), ("facets", 1.0, False)):
        cfg = {"resolution": 160, "samples": 2, "denoise": False, "max_bounces": 1,
               "displacement": {"scale": scale, "bump": bump}, "tension": {"strength": 8.0}}  # fmt: skip
        render_analog(
            tmp_path / "scans", None, tmp_path / name, views=0, other_views=1, config=cfg,
            model=demo_model, progress=lambda *_: None,
        )  # fmt: skip
        sets[name] = load_normal_set([tmp_path / name], 128, progress=lambda *_: None)
    true, flat = sets["true"], sets["flat"]
    names = [[n.split("/")[1] for n in x["names"]] for x in sets.values()]
    assert names[0] == names[1] == names[2] and len(names[0]) == 2  # neutral, surprise
    s = 1  # the surprise image (the neutral is image 0)
    face = true["face"] & flat["face"]
    w, rest = true["wrinkle"][s] & face[s], face[s] & ~true["wrinkle"][s]
    mean = {}
    for name in ("true", "facets"):
        diff = angular_error(sets[name]["normals"], flat["normals"])
        mean[name] = (diff[s][w].mean(), diff[s][rest].mean(), diff[0][face[0]].mean())
        print(
            f"{name} vs flat normals, surprise: wrinkle pixels {w.sum()}, mean "
            f"{mean[name][0]:.2f} deg there, {mean[name][1]:.2f} elsewhere; neutral "
            f"{mean[name][2]:.2f}"
        )
    # displacement changes the normals (skin grain everywhere, a few tenths of a degree) and
    # several times as much where the true folds are: the compressed forehead
    fold, elsewhere, neutral = mean["true"]
    assert w.sum() > 50 and elsewhere > 0.1
    assert fold > 3.0 * elsewhere and fold > 3.0 * neutral
    # true displacement alone: facets everywhere, weaker folds than with the bump
    assert mean["facets"][1] > 2.0 * elsewhere and mean["facets"][0] < 0.5 * fold
