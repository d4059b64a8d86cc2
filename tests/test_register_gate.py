"""Tests of the registration quality gate (stages.register.gate).

Broken scans that register without an error but give plausible, wrong outputs (a fragment of a
scan, a mirrored scan, landmarks moved, spread, shuffled, collinear, swapped left/right or in
another label order, a black albedo) are refused with one message naming the scan file and the
failed check, before any output is written; with ``on_fail="warn"`` they are written and
flagged. UVs outside the scan's own atlas are refused when the scan is read. Good simulated
scans (demo and ICT-FaceKit) pass, and the report is strict JSON (null, never NaN).
"""

from __future__ import annotations

import json
import math
import os
import shutil

import numpy as np
import pytest

from stages.errors import InputError
from stages.imageio import read_image, write_image
from stages.landmarks import IBUG_GROUPS, IBUG_MIRROR, point_name
from stages.mesh import Mesh, read_mesh, write_mesh
from stages.register import (
    RegistrationOutputs,
    read_registration,
    register_scan,
    run_register,
)
from stages.register.gate import (
    GATE_DEFAULTS,
    Gate,
    RegistrationRejected,
    check_gate,
    check_on_fail,
    pose_metrics,
)
from stages.register.landmark_order import diagnose_order
from stages.register.rigid import Similarity
from stages.register.run import json_safe
from stages.schema import defaults

S = 64  # texture size of the tiny data set
QUIET = {"progress": lambda *_: None}

#: iBUG-68 label of every point's mirror image (left <-> right).
MIRROR_LABELS = IBUG_MIRROR

#: iBUG-68 groups in another order, each group's points in order (as another package lists them).
GROUP_ORDER = np.concatenate(
    [np.arange(a, b) for _, a, b in (IBUG_GROUPS[i] for i in (7, 0, 5, 6, 1, 2, 3, 4, 8))]
)


@pytest.fixture(scope="module")
def lib(demo_model, tmp_path_factory):
    """One simulated identity (neutral + smile, 64 px), its registered neutral."""
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    root = tmp_path_factory.mktemp("gate")
    demo_model.save(root / "model.npz")
    simulate_identity(
        demo_model, "ann", root / "lib", seed=3, identity_index=0,
        expressions={"smile": DEFAULT_POSED_EXPRESSIONS["smile"]}, texture_size=S, **QUIET,
    )  # fmt: skip
    outs = _outs(root / "reg")
    result = run_register(root / "model.npz", root / "lib" / "ann" / "neutral",
                          RegistrationOutputs(*outs), texture_size=S, **QUIET)  # fmt: skip
    return {"root": root, "model": demo_model, "outs": outs, "neutral": result}


def _outs(folder):
    return [folder / "neutral.npz", folder / "tex", folder / "neutral.json", folder / "neutral.png"]


def _strict_json(path) -> dict:
    """The report, refusing NaN / Infinity tokens."""

    def bad(token):
        raise AssertionError(f"{path}: non-JSON constant {token}")

    with open(path) as fh:
        return json.loads(fh.read(), parse_constant=bad)


# ---------------------------------------------------------------------------- probes
def _landmarks(d, fn):
    path = os.path.join(d, "landmarks.json")
    with open(path) as fh:
        data = json.load(fh)
    data["points"] = fn(np.asarray(data["points"], dtype=np.float64)).tolist()
    with open(path, "w") as fh:
        json.dump(data, fh)


def _mesh(d, fn):
    path = os.path.join(d, "scan.obj")
    write_mesh(path, fn(read_mesh(path)))


def _fragment(m, n=200):
    """The ``n`` scan vertices nearest the one nearest the centroid, and their triangles."""
    tris, uv_tris = m.faces.triangulate(), m.uv_faces.triangulate()
    seed = m.vertices[np.argmin(np.linalg.norm(m.vertices - m.vertices.mean(0), axis=1))]
    keep = np.zeros(len(m.vertices), dtype=bool)
    keep[np.argsort(np.linalg.norm(m.vertices - seed, axis=1))[:n]] = True
    ok = keep[tris].all(axis=1)
    v_used, vi = np.unique(tris[ok], return_inverse=True)
    t_used, ti = np.unique(uv_tris[ok], return_inverse=True)
    return Mesh(
        m.vertices[v_used], vi.reshape(-1, 3), uvs=m.uvs[t_used], uv_faces=ti.reshape(-1, 3)
    )


def _mirrored(m):
    v = m.vertices * np.array([-1.0, 1.0, 1.0])
    return Mesh(v, m.faces, uvs=m.uvs, uv_faces=m.uv_faces)


def _uvs(fn):
    return lambda m: Mesh(m.vertices, m.faces, uvs=fn(m.uvs), uv_faces=m.uv_faces)


def _collinear(p):
    c, d = p.mean(axis=0), p[45] - p[36]
    return c + np.outer(np.linspace(-1.0, 1.0, len(p)), d)


def _no_landmarks(d):
    os.remove(os.path.join(d, "landmarks.json"))


def _fragment_probe(d):
    _mesh(d, _fragment)
    _no_landmarks(d)


def _mirror_probe(d):
    _mesh(d, _mirrored)
    _landmarks(d, lambda p: p * np.array([-1.0, 1.0, 1.0]))


def _black_albedo(d):
    path = os.path.join(d, "albedo.exr")
    write_image(path, np.zeros_like(read_image(path)))


#: name -> (break the scan folder, checks of which at least one must fail)
PROBES = {
    "fragment": (_fragment_probe, {"scan_density", "face_coverage"}),
    "mirrored": (_mirror_probe, {"pose", "scale_ratio", "landmark_residual"}),
    "landmarks-left-right": (
        lambda d: _landmarks(d, lambda p: p[MIRROR_LABELS]),
        {"pose", "scale_ratio", "landmark_residual"},
    ),
    "landmarks-moved": (
        lambda d: _landmarks(
            d, lambda p: p + 2 * np.ptp(p, axis=0).max() * np.array([1, 0.3, 0.2])
        ),
        {"residual", "face_coverage"},
    ),
    "landmarks-spread-x10": (
        lambda d: _landmarks(d, lambda p: p.mean(0) + 10 * (p - p.mean(0))),
        {"scale_ratio", "landmark_residual"},
    ),
    "landmarks-shuffled": (
        lambda d: _landmarks(d, lambda p: p[np.random.default_rng(0).permutation(len(p))]),
        {"pose", "scale_ratio", "landmark_residual"},
    ),
    "landmarks-collinear": (
        lambda d: _landmarks(d, _collinear),
        {"pose", "scale_ratio", "landmark_residual"},
    ),
    "landmarks-order-shifted": (  # labels off by one
        lambda d: _landmarks(d, lambda p: np.roll(p, 1, axis=0)),
        {"landmark_residual"},
    ),
    "landmarks-eyes-swapped": (
        lambda d: _landmarks(d, lambda p: p[np.r_[0:36, 42:48, 36:42, 48:68]]),
        {"landmark_residual"},
    ),
    "landmarks-groups-reordered": (
        lambda d: _landmarks(d, lambda p: p[GROUP_ORDER]),
        {"landmark_residual"},
    ),
    "albedo-black": (_black_albedo, {"albedo_signal"}),
}


def _probe(lib, name, tmp_path, scan="neutral"):
    d = tmp_path / "scan"
    shutil.copytree(lib["root"] / "lib" / "ann" / scan, d)
    PROBES[name][0](str(d))
    return d


def _no_outputs(outs):
    for p in outs:
        assert not os.path.exists(p), p
    folder = os.path.dirname(outs[0])
    if os.path.isdir(folder):
        partial = [n for n in os.listdir(folder) if ".partial" in n]
        assert not partial, partial


# ---------------------------------------------------------------------------- good scans
@pytest.mark.slow
def test_good_scans_pass(lib, tmp_path):
    report = _strict_json(lib["outs"][2])
    assert report["gate"]["passed"] is True and report["gate"]["failed"] == []
    assert report["gate"]["thresholds"] == GATE_DEFAULTS
    assert bool(read_registration(lib["outs"][0])["gate_passed"])
    smile = register_scan(
        lib["model"], lib["root"] / "lib" / "ann" / "smile", neutral_npz=lib["outs"][0],
        texture_size=S, **QUIET,
    )  # fmt: skip
    assert smile.report["gate"]["passed"], smile.report["gate"]["messages"]
    d = tmp_path / "scan"  # without landmarks: the landmark checks do not apply
    shutil.copytree(lib["root"] / "lib" / "ann" / "neutral", d)
    _no_landmarks(d)
    res = register_scan(lib["model"], d, texture_size=S, **QUIET)
    m = res.report["gate"]["metrics"]["fit"]
    assert res.report["gate"]["passed"] and m["scale_ratio"] is None
    assert m["landmark_residual_percent"] is None


@pytest.mark.slow
def test_ict_scan_passes(ict_model, tmp_path):
    from stages.simulate import simulate_identity

    simulate_identity(ict_model, "ann", tmp_path, seed=3, identity_index=0, expressions={},
                      texture_size=S, **QUIET)  # fmt: skip
    res = register_scan(ict_model, tmp_path / "ann" / "neutral", texture_size=S, **QUIET)
    assert res.report["gate"]["passed"], res.report["gate"]["messages"]


# ---------------------------------------------------------------------------- refused
@pytest.mark.parametrize("name", list(PROBES))
def test_probe_refused(lib, tmp_path, name):
    d = _probe(lib, name, tmp_path)
    outs = _outs(tmp_path / "out")
    with pytest.raises(RegistrationRejected) as err:
        run_register(
            lib["root"] / "model.npz", d, RegistrationOutputs(*outs), texture_size=S, **QUIET
        )
    e = err.value
    assert isinstance(e, InputError)
    assert os.path.samefile(e.path, d / "scan.obj"), str(e)
    assert str(e).startswith(str(e.path) + ": registration refused by the quality gate")
    assert set(e.failed) & PROBES[name][1], str(e)
    for check in e.failed:
        assert f"{check} (" in str(e)
    _no_outputs(outs)


@pytest.mark.parametrize("name", ["landmarks-order-shifted"])
def test_expression_probe_refused(lib, tmp_path, name):
    d = _probe(lib, name, tmp_path, scan="smile")
    with pytest.raises(RegistrationRejected) as err:
        register_scan(lib["model"], d, neutral_npz=lib["outs"][0], texture_size=S, **QUIET)
    assert set(err.value.failed) & PROBES[name][1], str(err.value)


@pytest.mark.parametrize(
    "name, fn",
    [("scaled-x10", lambda u: 10 * u), ("tile-1002", lambda u: u + [1.0, 0.0])],
)
def test_uvs_outside_atlas(lib, tmp_path, name, fn):
    d = tmp_path / "scan"
    shutil.copytree(lib["root"] / "lib" / "ann" / "neutral", d)
    _mesh(str(d), _uvs(fn))
    with pytest.raises(InputError, match=r"scan UVs lie outside the atlas \[0, 1\]") as err:
        register_scan(lib["model"], d, texture_size=S, **QUIET)
    assert os.path.samefile(err.value.path, d / "scan.obj")


# ---------------------------------------------------------------------------- warn
def test_warn_writes_flagged(lib, tmp_path):
    d = _probe(lib, "landmarks-order-shifted", tmp_path)
    outs = _outs(tmp_path / "out")
    lines = []
    run_register(lib["root"] / "model.npz", d, RegistrationOutputs(*outs), texture_size=S,
                 on_fail="warn", progress=lines.append)  # fmt: skip
    report = _strict_json(outs[2])
    assert report["gate"]["passed"] is False and "landmark_residual" in report["gate"]["failed"]
    assert report["gate"]["on_fail"] == "warn"
    z = read_registration(outs[0])
    assert not bool(z["gate_passed"]) and "landmark_residual" in list(z["gate_failed"])
    assert any(ln.startswith("warning: quality gate: landmark_residual") for ln in lines)
    assert os.path.exists(outs[1] / "albedo.1001.exr") and os.path.exists(outs[3])


def test_warn_nan_residual_is_null(lib, tmp_path):
    """Moved landmarks: nothing covered, the residual is NaN in memory and null on disk."""
    d = _probe(lib, "landmarks-moved", tmp_path)
    outs = _outs(tmp_path / "out")
    res = run_register(lib["root"] / "model.npz", d, RegistrationOutputs(*outs), texture_size=S,
                       on_fail="warn", **QUIET)  # fmt: skip
    assert math.isnan(res.report["residual_median"])
    report = _strict_json(outs[2])
    assert report["residual_median"] is None and report["residual_p95_percent"] is None
    assert "residual" in report["gate"]["failed"]
    assert any("NaN" in m for m in report["gate"]["messages"])


def test_threshold_null_switches_check_off(lib, tmp_path):
    d = _probe(lib, "albedo-black", tmp_path)
    res = register_scan(lib["model"], d, texture_size=S, gate={"min_albedo_signal": None}, **QUIET)
    assert res.report["gate"]["passed"]


# ---------------------------------------------------------------------------- units
def test_non_finite_pose_refused_even_in_warn():
    gate = Gate(check_gate(None), "warn", "scan.obj", progress=lambda *_: None)
    bad = Similarity(float("nan"), np.eye(3), np.zeros(3))
    with pytest.raises(
        RegistrationRejected, match=r"^scan\.obj: .*pose \(rigid\): the pose is not finite"
    ):
        gate.check("rigid", pose_metrics(bad, np.eye(3), None, 1.0))
    reflected = Similarity(-1.0, np.eye(3), np.zeros(3))
    gate = Gate(check_gate(None), "warn", "scan.obj", progress=lambda *_: None)
    gate.check("rigid", pose_metrics(reflected, np.eye(3), None, 1.0))  # flagged, not raised
    assert gate.failed == ["pose"] and "reflection" in gate.messages[0]


def test_gate_settings():
    assert GATE_DEFAULTS == defaults("registration", "gate")
    assert check_on_fail(None) == "refuse" and check_on_fail("warn") == "warn"
    with pytest.raises(InputError, match="registration.on_fail must be one of refuse, warn"):
        check_on_fail("ignore")
    with pytest.raises(InputError, match=r"unknown registration.gate parameter\(s\) max_scale"):
        check_gate({"max_scale": 2.0})
    with pytest.raises(InputError, match=r"registration.gate.min_face_coverage must be null or"):
        check_gate({"min_face_coverage": 1.5})
    with pytest.raises(InputError, match=r"registration.gate.max_scale_ratio"):
        check_gate({"max_scale_ratio": float("nan")})
    assert check_gate({"min_face_coverage": None})["min_face_coverage"] is None


def test_json_safe():
    doc = {"a": float("nan"), "b": [1.0, float("inf"), np.float32("nan")], "c": np.arange(2)}
    assert (
        json.dumps(json_safe(doc), allow_nan=False)
        == '{"a": null, "b": [1.0, null, null], "c": [0, 1]}'
    )


# ---------------------------------------------------------------------------- landmark order
def test_mirror_order_pairs_points_across_the_midline(demo_model):
    lm = demo_model.template[demo_model.landmarks]
    assert sorted(IBUG_MIRROR) == list(range(68))
    np.testing.assert_array_equal(IBUG_MIRROR[IBUG_MIRROR], np.arange(68))  # an involution
    mid = lm[:, 0].mean()
    # a point and its mirror lie on opposite sides of the face's midline, at the same height
    np.testing.assert_allclose(lm[IBUG_MIRROR, 0] - mid, -(lm[:, 0] - mid), atol=0.15)
    np.testing.assert_allclose(lm[IBUG_MIRROR, 1], lm[:, 1], atol=0.15)
    assert point_name(0) == "jaw 1" and point_name(36) == "right_eye 1"
    assert point_name(67) == "inner_lip 8"
    with pytest.raises(ValueError):
        point_name(68)


@pytest.mark.parametrize(
    "name, fn, expected",
    [
        ("mirrored", lambda p: p[IBUG_MIRROR], "in left/right mirrored order they fit"),
        ("groups", lambda p: p[GROUP_ORDER], "whole iBUG groups in another order (outer_lip "
         "at 0-11, jaw at 12-28, right_eye at 29-34"),
        ("shifted", lambda p: np.roll(p, 3, axis=0), "every label is shifted by 3"),
        ("shuffled", lambda p: p[np.random.default_rng(5).permutation(68)],
         "in another order they fit"),
        ("other", lambda p: np.random.default_rng(5).normal(size=(68, 3)),
         "no order of the 68 points fits either"),
    ],
)  # fmt: skip
def test_diagnose_order_says_what_is_wrong(lib, name, fn, expected):
    """The order search on the simulated scan's own landmarks (mm, the scan's frame)."""
    from stages.register.phases import bbox_diagonal

    model = lib["model"]
    with open(lib["root"] / "lib" / "ann" / "neutral" / "landmarks.json") as fh:
        points = 10.0 * np.asarray(json.load(fh)["points"])
    base = model.template[model.landmarks]
    diag = bbox_diagonal(model.template[model.regions["face"]])
    good = diagnose_order(base, points, diag, 5.0)
    text = diagnose_order(base, fn(points), diag, 5.0)
    assert text.startswith("worst points ") and expected in text, text
    assert text != good


def test_groups_reordered_named_before_the_fit(lib, tmp_path):
    d = _probe(lib, "landmarks-groups-reordered", tmp_path)
    with pytest.raises(RegistrationRejected) as err:
        register_scan(lib["model"], d, texture_size=S, **QUIET)
    msg = str(err.value)
    assert "landmark_residual (rigid)" in msg and "max_rigid_landmark_residual_percent" in msg
    assert "whole iBUG groups in another order (outer_lip at 0-11, jaw at 12-28" in msg, msg
    assert msg.count("landmark_residual (") == 1  # one check, one message
