"""Landmark CNN (stages.evaluate.model/train), render-shard loader and scoring (fast, tiny)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from stages.errors import InputError
from stages.evaluate.renders import load_shard, split_shards
from stages.evaluate.samples import LIDS, LandmarkSet

if os.environ.get("REQUIRE_EVAL") == "1":
    import torch  # noqa: F401  (REQUIRE_EVAL=1: a missing torch fails the run)
else:
    torch = pytest.importorskip("torch", reason="torch not installed (pip install -e '.[eval]')")

from stages.evaluate import model as LM  # noqa: E402
from stages.evaluate import predict as LP  # noqa: E402
from stages.evaluate import train as LT  # noqa: E402

TINY = {"crop_size": 32, "channels": [8, 16], "hidden": 32, "eyelid_points": 3, "margin": 0.0}
SIZE = 32


def _template() -> tuple[np.ndarray, dict]:
    """A fixed 68-point pattern and eyelids inside the unit square (pixels of a 32 px image)."""
    rng = np.random.default_rng(0)
    lm = rng.uniform(8, 24, (68, 2))
    lids = {}
    for j, k in enumerate(LIDS):
        y = 10 + 4 * j
        lids[k] = np.stack([np.linspace(9, 23, 5), np.full(5, y)], axis=1)
    return lm, lids


def dot_set(folder, n: int, seed: int = 0) -> LandmarkSet:
    """Images of drawn dots at the targets: the pattern shifted per image (learnable).

    The face box is the whole image, so the network must find the shift from the pixels.
    """
    import cv2

    rng = np.random.default_rng(seed)
    lm0, lids0 = _template()
    shift = rng.uniform(-5, 5, (n, 1, 2))
    lm = lm0[None] + shift
    lids = {k: v[None] + shift for k, v in lids0.items()}
    pts = np.concatenate([lm, *lids.values()], axis=1)  # (n, K, 2)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    d2 = (xx[None, None] - pts[..., 0, None, None]) ** 2 + (
        yy[None, None] - pts[..., 1, None, None]
    ) ** 2
    img = np.clip(np.exp(-d2 / 1.5).sum(axis=1), 0, 1)  # (n, H, W), vectorised over dots
    os.makedirs(folder, exist_ok=True)
    paths = []
    for i in range(n):  # one file per image
        p = os.path.join(folder, f"{i:03d}.png")
        cv2.imwrite(p, (img[i] * 255).astype(np.uint8))
        paths.append(p)
    boxes = np.tile([0.0, 0.0, SIZE, SIZE], (n, 1))
    return LandmarkSet("dots", paths, lm, eyelids=lids, boxes=boxes)


def test_forward_shape():
    net = LM.LandmarkCNN(TINY)
    out = net(torch.zeros(3, 1, 32, 32))
    assert out.shape == (3, 68 + 4 * 3, 2)
    rgb = LM.LandmarkCNN({**TINY, "grey": False})
    assert rgb(torch.zeros(2, 3, 32, 32)).shape == (2, 80, 2)


def test_bad_arch_is_clear():
    with pytest.raises(InputError, match="multiple of 2"):
        LM.resolve_arch({**TINY, "crop_size": 30})
    with pytest.raises(InputError, match="unknown keys"):
        LM.resolve_arch({"depth": 3})


def test_crop_maps_pixels_to_normalised_coordinates(tmp_path):
    """A dot at a known pixel lands where to_normalised puts it in the crop."""
    import cv2

    img = np.zeros((100, 120), np.uint8)
    img[40, 70] = 255  # pixel centre (70.5, 40.5) in corner convention
    path = tmp_path / "dot.png"
    cv2.imwrite(str(path), img)
    data = LandmarkSet("one", [path], np.zeros((1, 68, 2)), boxes=[[50, 20, 98, 68]])
    arch = {**TINY, "crop_size": 48, "margin": 0.0}
    crops, frames = LM.read_crops(data, arch)
    assert np.allclose(frames, [[50, 20, 48]])
    r, c = np.unravel_index(np.argmax(crops[0, 0]), crops.shape[2:])
    u = LM.to_normalised(np.array([[[70.5, 40.5]]]), frames)
    assert np.allclose(u[0, 0], [2 * (c + 0.5) / 48 - 1, 2 * (r + 0.5) / 48 - 1])
    back = LM.to_pixels(u, frames)
    assert np.allclose(back, [[[70.5, 40.5]]])


def test_unreadable_image_names_the_file(tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    data = LandmarkSet("bad", [bad], np.zeros((1, 68, 2)), boxes=[[0, 0, 10, 10]])
    with pytest.raises(InputError, match="broken.png"):
        LM.read_crops(data, TINY)


FAST = {"epochs": 25, "batch_size": 16, "learning_rate": 3e-3, "threads": 1}
NO_AUG = {"shift": 0.0, "scale": 0.0, "rotate": 0.0, "contrast": 0.0}


@pytest.fixture(scope="module")
def dots(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dots")
    data = dot_set(folder, 32)
    crops, frames = LM.read_crops(data, TINY)
    y = LM.to_normalised(LM.targets(data, TINY), frames)
    return data, crops, y


def test_training_reduces_the_loss_and_beats_the_mean_shape(dots):
    data, crops, y = dots
    net, losses = LT.fit(crops, y, TINY, {**FAST, "augment": NO_AUG}, seed=1, progress=lambda s: 0)
    assert losses[-1] < 0.5 * losses[0], losses
    pred = LP.predict(net, data)
    err = np.abs(pred["landmarks"] - data.landmarks).mean()
    mean_err = np.abs(data.landmarks.mean(axis=0) - data.landmarks).mean()
    assert err < 0.5 * mean_err, (err, mean_err)


def test_training_is_deterministic(dots):
    _, crops, y = dots
    cfg = {**FAST, "epochs": 2}
    a, la = LT.fit(crops, y, TINY, cfg, seed=5, progress=lambda s: 0)
    b, lb = LT.fit(crops, y, TINY, cfg, seed=5, progress=lambda s: 0)
    c, _ = LT.fit(crops, y, TINY, cfg, seed=6, progress=lambda s: 0)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert la == lb
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_augmentation_moves_targets_with_the_pixels(dots):
    """A dot warped by the random similarity sits where the warped target says."""
    data, crops, y = dots
    gen = torch.Generator().manual_seed(0)
    aug = {"shift": 0.1, "scale": 0.1, "rotate": 20.0, "contrast": 0.0}
    x = torch.zeros(4, 1, 32, 32)
    x[:, 0, 15, 20] = 1.0  # pixel centre -> normalised ((20.5 / 32) * 2 - 1, (15.5 / 32) * 2 - 1)
    t = torch.tensor([[[20.5 / 16 - 1, 15.5 / 16 - 1]]]).repeat(4, 1, 1)
    xw, tw = LT.augment(x, t, aug, gen)
    flat = xw[:, 0].reshape(4, -1).argmax(dim=1)
    r, c = flat // 32, flat % 32
    centre = torch.stack([(c + 0.5) / 16 - 1, (r + 0.5) / 16 - 1], dim=1)
    assert torch.all((centre - tw[:, 0]).abs() < 2.5 / 16)


def test_checkpoint_round_trip_and_wrong_architecture(dots, tmp_path):
    data, crops, y = dots
    net, _ = LT.fit(crops, y, TINY, {**FAST, "epochs": 1}, seed=0, progress=lambda s: 0)
    path = tmp_path / "model.pt"
    LM.save_checkpoint(path, net, meta={"set": "dots"})
    back, meta = LM.load_checkpoint(path, expect_arch=TINY)
    assert meta["set"] == "dots"
    assert np.allclose(LP.predict(back, data)["landmarks"], LP.predict(net, data)["landmarks"])
    with pytest.raises(InputError, match=r"model\.pt.*another architecture.*channels"):
        LM.load_checkpoint(path, expect_arch={**TINY, "channels": [8, 32]})
    other = tmp_path / "other.pt"
    torch.save({"format": "someone-else/9", "state_dict": {}}, other)
    with pytest.raises(InputError, match=r"other\.pt.*format"):
        LM.load_checkpoint(other)
    # weights of another architecture under a valid tag
    payload = torch.load(path, weights_only=True)
    payload["arch"] = {**TINY, "hidden": 64}
    forged = tmp_path / "forged.pt"
    torch.save(payload, forged)
    with pytest.raises(InputError, match=r"forged\.pt.*do not fit"):
        LM.load_checkpoint(forged)
    junk = tmp_path / "junk.pt"
    junk.write_text("junk")
    with pytest.raises(InputError, match=r"junk\.pt"):
        LM.load_checkpoint(junk)


def test_train_landmarks_writes_a_loadable_checkpoint(dots, tmp_path):
    data, _, _ = dots
    cfg = {**FAST, "epochs": 1, "max_images": 10}
    summary = LT.train_landmarks(data, tmp_path / "m.pt", TINY, cfg, seed=0, progress=lambda s: 0)
    assert summary["images"] == 10 and len(summary["losses"]) == 1
    net, meta = LM.load_checkpoint(tmp_path / "m.pt", expect_arch=TINY)
    assert meta["images"] == 10
    # same data, config and seed: a byte-identical checkpoint
    LT.train_landmarks(data, tmp_path / "m2.pt", TINY, cfg, seed=0, progress=lambda s: 0)
    assert (tmp_path / "m.pt").read_bytes() == (tmp_path / "m2.pt").read_bytes()


# ----------------------------------------------------------------------------- render shards
def write_shard(folder, n=3, kinds=("blink", "random", "wink"), lid_points=5):
    """A synthetic shard in the render layout (metadata.csv, PNGs, landmark JSON)."""
    import cv2
    import pandas as pd

    lm0, lids0 = _template()
    os.makedirs(folder, exist_ok=True)
    rows = []
    for i in range(n):
        stem = f"{10 + i:06d}"
        cv2.imwrite(os.path.join(folder, f"{stem}.png"), np.full((32, 32, 3), 100, np.uint8))
        truth = {
            "landmarks": (lm0 + i).tolist(),
            "eyelids": {
                k: {"points": (v[:lid_points] + i).tolist(), "visible": [True] * lid_points}
                for k, v in lids0.items()
            },
        }
        with open(os.path.join(folder, f"{stem}_landmarks.json"), "w") as fh:
            json.dump(truth, fh)
        rows.append({"image": f"{stem}.png", "index": 10 + i, "expression_kind": kinds[i]})
    pd.DataFrame(rows).to_csv(os.path.join(folder, "metadata.csv"), index=False)


def test_load_shard_synthetic(tmp_path):
    write_shard(tmp_path / "2-of-2")
    data = load_shard(tmp_path / "2-of-2", "renders_full")
    assert len(data) == 3 and data.name == "renders_full"
    assert data.eye_state == ["blink", "unknown", "wink"]
    lm0, lids0 = _template()
    assert np.allclose(data.landmarks[2], lm0 + 2)
    assert np.allclose(data.eyelids["lower_R"][1], lids0["lower_R"] + 1)
    assert np.allclose(data.boxes[0], [*lm0.min(0), *lm0.max(0)])


def test_load_shard_bad_input_names_the_file(tmp_path):
    folder = tmp_path / "s"
    write_shard(folder)
    path = folder / "000011_landmarks.json"
    truth = json.loads(path.read_text())
    truth["landmarks"] = truth["landmarks"][:60]
    path.write_text(json.dumps(truth))
    with pytest.raises(InputError, match=r"000011_landmarks\.json.*\(60, 2\)"):
        load_shard(folder)
    write_shard(folder)
    truth = json.loads(path.read_text())
    del truth["eyelids"]["upper_R"]
    path.write_text(json.dumps(truth))
    with pytest.raises(InputError, match=r"000011_landmarks\.json.*upper_R"):
        load_shard(folder)
    write_shard(folder)
    (folder / "000012.png").unlink()
    with pytest.raises(InputError, match=r"000012\.png.*missing"):
        load_shard(folder)
    with pytest.raises(InputError, match="metadata.csv"):
        load_shard(tmp_path)


def test_split_shards_holds_out_the_last():
    items = [f"{i}-of-10" for i in range(1, 11)]
    train, test = split_shards(list(reversed(items)), 2)
    assert test == ["9-of-10", "10-of-10"] and train == items[:8]
    with pytest.raises(InputError, match="at least 3 render shards"):
        split_shards(["1-of-2", "2-of-2"], 2)


def test_load_shard_of_a_real_render(demo_model, tmp_path):
    """The loader on a tiny real render: landmarks inside the image, blink lids closed."""
    import stages.render as R
    from tests.test_render import ONLY_BLINKS, make_textures
    from tests.test_render import TINY as RENDER_TINY

    tex = make_textures(tmp_path / "tex", demo_model.skin_tiles)
    cfg = dict(RENDER_TINY, resolution=64, expression=ONLY_BLINKS)
    R.render_shard(
        None, {"id000": tex}, tmp_path / "renders", shard=0, n_shards=1, images_per_shard=2,
        variants=["full"], seed=3, config=cfg, model=demo_model, progress=lambda s: None,
    )  # fmt: skip
    data = load_shard(tmp_path / "renders" / "full" / "0")
    assert len(data) == 2 and data.eye_state == ["blink", "blink"]
    assert np.all((data.landmarks > 0) & (data.landmarks < 64))
    gap = np.abs(data.eyelids["upper_L"] - data.eyelids["lower_L"]).max()
    assert gap < 0.5, gap
    crops, _ = LM.read_crops(data, TINY)
    assert crops.shape == (2, 1, 32, 32) and np.all(np.isfinite(crops))


def test_shrinking_crops_average_instead_of_aliasing():
    """A crop that shrinks the image by 2.25 averages each pixel's footprint: a one-pixel
    checkerboard becomes flat grey (bilinear sampling keeps most of its contrast as moire),
    and a blob lands where the similarity puts it."""
    import cv2

    from stages.evaluate.model import warp_crop

    yy, xx = np.mgrid[0:288, 0:288]
    checker = ((xx + yy) % 2).astype(np.float32)
    k = 1 / 2.25
    m = np.array([[k, 0.0, 3.3], [0.0, k, -2.1]])
    inside = np.s_[10:-10, 10:-10]
    assert cv2.warpAffine(checker, m, (128, 128), flags=cv2.INTER_LINEAR)[inside].std() > 0.1
    np.testing.assert_allclose(warp_crop(checker, m, 128)[inside], 0.5, atol=0.02)
    blob = np.exp(-((xx - 140.0) ** 2 + (yy - 101.0) ** 2) / (2 * 6.0**2)).astype(np.float32)
    c = warp_crop(blob, m, 128)
    gy, gx = np.mgrid[0:128, 0:128]
    centre = np.array([(gx * c).sum(), (gy * c).sum()]) / c.sum()
    np.testing.assert_allclose(centre, m[:, :2] @ [140.0, 101.0] + m[:, 2], atol=0.1)
    up = np.array([[2.0, 0.0, -50.0], [0.0, 2.0, -40.0]])  # an enlarging crop: plain bilinear
    np.testing.assert_array_equal(
        warp_crop(blob, up, 64), cv2.warpAffine(blob, up, (64, 64), flags=cv2.INTER_LINEAR)
    )
