"""dlib's 68-point baseline on the menpo photos, its box fall-backs, and no download."""

from __future__ import annotations

import socket
from pathlib import Path

import cv2
import numpy as np
import pytest

from stages.errors import InputError
from stages.evaluate import baselines as bl
from stages.evaluate.datasets import menpo_set
from stages.evaluate.metrics import nme
from stages.evaluate.samples import LandmarkSet
from tests.test_datasets import require_eval


@pytest.fixture(scope="module")
def dlib_model():
    require_eval("dlib")
    require_eval("face_recognition_models")
    return bl.DlibLandmarks()


@pytest.fixture(scope="module")
def menpo():
    require_eval("menpo")
    return menpo_set()


def test_box_iou_and_landmark_boxes():
    a = np.array([[0, 0, 2, 2], [1, 1, 3, 3], [5, 5, 6, 6]], float)
    np.testing.assert_allclose(bl.box_iou(a, [0, 0, 2, 2]), [1.0, 1 / 7, 0.0])
    lm = np.array([[[1, 5], [3, 2], [2, 9]]], float)
    np.testing.assert_array_equal(bl.landmark_boxes(lm), [[1, 2, 3, 9]])


def test_dlib_nme_on_menpo_photos_is_a_few_percent(dlib_model, menpo, monkeypatch):
    # Evaluates offline: any network connection attempt during prediction fails the test.
    def no_network(*args, **kwargs):
        raise AssertionError("the dlib baseline tried to open a network connection")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    import face_recognition_models

    assert dlib_model.predictor_path.is_relative_to(Path(face_recognition_models.__file__).parent)
    pred, boxes, sources = dlib_model.predict_with_boxes(menpo)
    assert pred.shape == (3, 68, 2) and np.isfinite(pred).all()
    err = dict(zip([p.stem for p in menpo.images], nme(pred, menpo.landmarks), strict=True))
    src = dict(zip([p.stem for p in menpo.images], sources, strict=True))
    # Measured (dlib-bin 20.0.1): breakingbad 4.3 %, takeo 3.8 % (detector boxes); einstein
    # (tongue out, head turned; the detector misses it, ground-truth box) 11.6 %; mean 6.6 %.
    assert src["breakingbad"] == "detector" and src["takeo"] == "detector"
    assert err["breakingbad"] < 0.06 and err["takeo"] < 0.06
    assert err["einstein"] < 0.15
    assert np.mean(list(err.values())) < 0.08
    # The detector box chosen in the two-face breakingbad photo is the annotated face's.
    i = [p.stem for p in menpo.images].index("breakingbad")
    assert bl.box_iou(boxes[i], bl.landmark_boxes(menpo.landmarks[i : i + 1])[0])[0] > 0.3


def test_dlib_box_fallbacks_are_reported(dlib_model, tmp_path):
    # A blank image: no detection, so the box comes from the set, else the truth, else the image.
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 300, 3), 127, np.uint8))
    gt = np.random.default_rng(0).uniform([100, 50], [200, 150], (1, 68, 2))
    plain = LandmarkSet(name="t", images=[blank], landmarks=gt)
    _, boxes, sources = dlib_model.predict_with_boxes(plain)
    assert sources == ["gt_bbox"]
    np.testing.assert_allclose(boxes[0], bl.landmark_boxes(gt)[0])
    boxed = LandmarkSet(name="t", images=[blank], landmarks=gt, boxes=[[10, 20, 110, 120]])
    pred, boxes, sources = dlib_model.predict_with_boxes(boxed)
    assert sources == ["set_box"] and boxes[0].tolist() == [10, 20, 110, 120]
    # dlib places its mean shape in the given box: the prediction's centre is near the box's.
    assert np.linalg.norm(pred[0].mean(axis=0) - [60, 70]) < 25
    no_truth = LandmarkSet(name="t", images=[blank], landmarks=np.full((1, 68, 2), np.nan))
    _, boxes, sources = dlib_model.predict_with_boxes(no_truth)
    assert sources == ["image"] and boxes[0].tolist() == [0, 0, 300, 200]


def test_dlib_unreadable_image_and_bad_predictor_name_the_file(dlib_model, tmp_path):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    s = LandmarkSet(name="t", images=[bad], landmarks=np.zeros((1, 68, 2)))
    with pytest.raises(InputError, match="bad.jpg: cannot decode image"):
        dlib_model.predict(s)
    junk = tmp_path / "junk.dat"
    junk.write_bytes(b"\0" * 64)
    with pytest.raises(InputError, match="junk.dat: not a dlib shape predictor"):
        bl.DlibLandmarks(predictor_path=junk)
    with pytest.raises(InputError, match="missing.dat: dlib shape predictor not found"):
        bl.DlibLandmarks(predictor_path=tmp_path / "missing.dat")


def test_cli_help_prints_usage_and_runs_nothing(capsys):
    with pytest.raises(SystemExit) as exc:
        bl.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "usage: python -m stages.evaluate.baselines" in out and "NME" in out
