"""The eye model (stages.evaluate.eyes): crops, mirroring, targets, training and checkpoints."""

from __future__ import annotations

import os

import numpy as np
import pytest

from stages.errors import InputError
from stages.evaluate.datasets import IBUG68_LIDS
from stages.evaluate.samples import LIDS, LandmarkSet

if os.environ.get("REQUIRE_EVAL") == "1":
    import torch  # noqa: F401  (REQUIRE_EVAL=1: a missing torch fails the run)
else:
    torch = pytest.importorskip("torch", reason="torch not installed (pip install -e '.[eval]')")

from stages.evaluate import eyes as EY  # noqa: E402
from stages.evaluate import model as LM  # noqa: E402
from stages.evaluate import predict as LP  # noqa: E402
from stages.evaluate import train as LT  # noqa: E402

SIZE = 96
ARCH = {
    "crop_size": 32, "channels": [8, 16], "hidden": 32, "eyelid_points": 3, "margin": 0.0,
    "eye_crop_size": 32, "eye_channels": [8, 16], "eye_hidden": 32, "eye_margin": 0.3,
}  # fmt: skip
FAST = {"epochs": 40, "batch_size": 16, "learning_rate": 3e-3, "threads": 1}


def eye_set(folder, n: int, seed: int = 0) -> LandmarkSet:
    """Images of two drawn eyes (lids as bright curves) whose openings vary per image.

    Every lid is a 4-point polyline from the inner to the outer corner; the iBUG-68 eye points
    are those polylines' points (:data:`IBUG68_LIDS`), so the lids are learnable from the pixels.
    """
    import cv2

    rng = np.random.default_rng(seed)
    lm = np.tile(rng.uniform(20, 76, (1, 68, 2)), (n, 1, 1))
    lids = {k: np.zeros((n, 4, 2)) for k in LIDS}
    shift = rng.uniform(-3, 3, (n, 2))
    opening = rng.uniform(0.0, 6.0, (n, 2))  # per eye: closed to open, in pixels
    os.makedirs(folder, exist_ok=True)
    paths = []
    for i in range(n):  # one file per image
        img = np.zeros((SIZE, SIZE), np.uint8)
        for e, (inner_x, outer_x) in enumerate(((40.0, 20.0), (56.0, 76.0))):  # R, L eye
            x = np.linspace(inner_x, outer_x, 4) + shift[i, 0]
            bulge = np.array([0.0, 1.0, 1.0, 0.0])
            for lid, sign in (("upper", -1.0), ("lower", 1.0)):
                y = 40.0 + shift[i, 1] + sign * bulge * opening[i, e]
                pts = np.stack([x, y], axis=1)
                lids[f"{lid}_{'RL'[e]}"][i] = pts
                cv2.polylines(img, [np.round(pts - 0.5).astype(np.int32)], False, 255, 1)
        for k in LIDS:
            lm[i, list(IBUG68_LIDS[k])] = lids[k][i]
        p = os.path.join(folder, f"{i:03d}.png")
        cv2.imwrite(p, img)
        paths.append(p)
    boxes = np.tile([0.0, 0.0, SIZE, SIZE], (n, 1))
    return LandmarkSet("eyes", paths, lm, eyelids=lids, boxes=boxes)


@pytest.fixture(scope="module")
def eyes(tmp_path_factory):
    return eye_set(tmp_path_factory.mktemp("eyes"), 48)


def test_eye_model_shapes_and_bad_arch():
    net = LM.LandmarkCNN(ARCH)
    assert net.eye(torch.zeros(5, 1, 32, 32)).shape == (5, 2 * 3, 2)
    assert LM.LandmarkCNN({k: v for k, v in ARCH.items() if "eye" not in k}).eye is None
    with pytest.raises(InputError, match="eye_crop_size 30"):
        LM.resolve_arch({**ARCH, "eye_crop_size": 30})


def test_targets_map_back_to_the_lids(eyes):
    """Normalised eye targets (the left eye mirrored) map back to the resampled lid pixels."""
    from stages.facemodel.model import resample_polyline

    arch = LM.resolve_arch(ARCH)
    _, frames = EY.eye_crops(eyes, arch, eyes.landmarks)
    y = EY.eye_targets(eyes, arch, frames)
    assert y.shape == (2 * len(eyes), 6, 2)
    back = EY.eye_to_pixels(y, frames, len(eyes))
    n = len(eyes)
    for k, (_, _, (upper, lower), _) in enumerate(EY.EYES):
        want = np.concatenate(
            [resample_polyline(eyes.eyelids[upper], 3), resample_polyline(eyes.eyelids[lower], 3)],
            axis=1,
        )
        assert np.allclose(back[k * n : (k + 1) * n], want)
    # mirrored: both eyes' inner corners sit on the same side of their crops
    inner_r, inner_l = y[:n, 0, 0], y[n:, 0, 0]
    assert np.all(np.sign(inner_r) == np.sign(inner_l))


def test_left_eye_crop_is_the_mirror_image(eyes):
    arch = LM.resolve_arch(ARCH)
    crops, frames = EY.eye_crops(eyes, arch, eyes.landmarks)
    plain = LM.crop_frames(eyes.images, [frames[len(eyes) :]], 32, True)[0]
    assert np.array_equal(crops[len(eyes) :], plain[..., ::-1])


def test_eye_model_learns_the_lids_and_checkpoints_are_identical(eyes, tmp_path):
    train, test = eyes.subset(np.arange(40)), eyes.subset(np.arange(40, 48))
    summary = LT.train_landmarks(train, tmp_path / "a.pt", ARCH, FAST, seed=0, progress=print)
    assert summary["eye_losses"][-1] < 0.5 * summary["eye_losses"][0], summary["eye_losses"]
    net, _ = LM.load_checkpoint(tmp_path / "a.pt", expect_arch=ARCH)
    assert net.eye is not None
    from stages.facemodel.model import resample_polyline

    pred = LP.predict(net, test)
    truth = {k: resample_polyline(test.eyelids[k], 3) for k in LIDS}
    err = np.mean([np.linalg.norm(pred["eyelids"][k] - truth[k], axis=-1).mean() for k in LIDS])
    mean = np.mean([np.linalg.norm(truth[k] - truth[k].mean(axis=0), axis=-1).mean() for k in LIDS])
    assert err < 0.5 * mean, (err, mean)
    # the face model's own lids, from its 32 px face crop, are far worse
    eye, net.eye = net.eye, None
    face = LP.predict(net, test)["eyelids"]
    net.eye = eye
    face_err = np.mean([np.linalg.norm(face[k] - truth[k], axis=-1).mean() for k in LIDS])
    assert err < 0.5 * face_err, (err, face_err)
    # the same config again: a byte-identical checkpoint; an eye-less config refuses it
    LT.train_landmarks(train, tmp_path / "b.pt", ARCH, FAST, seed=0, progress=lambda s: 0)
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    with pytest.raises(InputError, match="eye_crop_size"):
        LM.load_checkpoint(tmp_path / "a.pt", expect_arch={**ARCH, "eye_crop_size": 0})


def test_training_table_shows_the_eye_model(tmp_path):
    import json

    from stages.report.run import _training_lines

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"variant": "base", "images": 4, "losses": [0.5, 0.25]}))
    b.write_text(
        json.dumps({"variant": "full", "images": 4, "losses": [0.5, 0.2], "eye_losses": [0.4, 0.1]})
    )
    lines = _training_lines([a, b])
    assert lines[0].endswith("eye model L1 |")
    assert lines[2].endswith("| nan / nan |") and lines[3].endswith("| 0.4000 / 0.1000 |")
    assert not _training_lines([a])[0].endswith("eye model L1 |")
