"""``scan.json``, the optional metadata of a scan folder (stages.register.metadata).

A scan whose displacement map is stored in another unit, or around a midlevel with a scale,
bakes the same displacement as the scan in model units; declared axes turn the scan into the
model's frame; a declared mesh unit that the registration's scale contradicts, and malformed
metadata, are one error naming ``scan.json``.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from stages.errors import InputError
from stages.imageio import read_image, write_image
from stages.register import register_scan
from stages.register.metadata import UNIT_METRES, read_metadata
from stages.register.scan import load_scan

S = 64
QUIET = {"progress": lambda *_: None}


@pytest.fixture(scope="module")
def scan(demo_model, tmp_path_factory):
    """One simulated neutral scan (64 px) and its registration without metadata."""
    from stages.simulate import simulate_identity

    root = tmp_path_factory.mktemp("meta")
    simulate_identity(demo_model, "ann", root, seed=5, identity_index=0, expressions={},
                      texture_size=S, **QUIET)  # fmt: skip
    folder = root / "ann" / "neutral"
    reference = register_scan(demo_model, folder, texture_size=S, **QUIET)
    return {"model": demo_model, "folder": folder, "reference": reference}


def _copy(scan, tmp_path, metadata: dict | None = None):
    d = tmp_path / "scan"
    shutil.copytree(scan["folder"], d)
    if metadata is not None:
        (d / "scan.json").write_text(json.dumps(metadata))
    return d


def _displacement_file(d):
    return next(p for p in d.iterdir() if p.name.startswith("displacement."))


def _baked(result, key):
    return np.concatenate([t[key].ravel() for _, t in sorted(result.textures.items())])


def test_defaults_without_scan_json(scan):
    meta = read_metadata(scan["folder"])
    assert meta.path is None and meta.units is None and meta.displacement_units == "model"
    np.testing.assert_array_equal(meta.rotation(), np.eye(3))
    assert load_scan(scan["folder"]).meta == meta


@pytest.mark.slow
@pytest.mark.parametrize(
    "metadata, encode, exact",
    [
        ({"displacement": {"units": "mm"}}, lambda d, s: d * 10.0, True),  # the model is in cm
        ({"displacement": {"units": "m"}}, lambda d, s: d / 100.0, True),
        # the scan's own unit: converted by the rigid alignment's scale for the fit, by the
        # fit's for the bake, so the same only up to the difference of the two scales
        ({"displacement": {"units": "mesh"}}, lambda d, s: d * s, False),
        ({"displacement": {"midlevel": 0.5, "scale": 0.02}}, lambda d, s: 0.5 + d / 0.02, True),
    ],
)
def test_displacement_in_other_units_bakes_the_same(scan, tmp_path, metadata, encode, exact):
    d = _copy(scan, tmp_path, metadata)
    path = _displacement_file(d)
    stored = read_image(path)[..., 0]
    pose_scale = abs(scan["reference"].transform.scale)
    write_image(path.with_suffix(".exr"), encode(stored, pose_scale), dtype="float")
    if path.suffix != ".exr":
        path.unlink()
    res = register_scan(scan["model"], d, texture_size=S, **QUIET)
    ref = _baked(scan["reference"], "displacement")
    got = _baked(res, "displacement")
    assert np.abs(ref).max() > 1e-3  # there is displacement to compare
    if exact:
        np.testing.assert_allclose(got, ref, atol=2e-5 * np.abs(ref).max() + 1e-6)
    else:
        both = (ref != 0) & (got != 0)
        assert np.corrcoef(got[both], ref[both])[0, 1] > 0.9
        big = both & (np.abs(ref) > 0.3 * np.abs(ref).max())
        assert abs(np.median(got[big] / ref[big]) - 1) < 0.1  # unconverted: about 10
    assert res.scan.paths["metadata"] == str(d / "scan.json")


def test_without_the_metadata_a_mm_map_is_ten_times_off(scan, tmp_path):
    """The failure the metadata prevents: the same mm file read as model units (cm)."""
    d = _copy(scan, tmp_path)
    path = _displacement_file(d)
    write_image(path.with_suffix(".exr"), read_image(path)[..., 0] * 10.0, dtype="float")
    res = register_scan(scan["model"], d, texture_size=S, **QUIET)
    ref, got = _baked(scan["reference"], "displacement"), _baked(res, "displacement")
    big = np.abs(ref) > 0.5 * np.abs(ref).max()
    assert np.median(got[big] / ref[big]) > 5


def test_declared_axes_turn_the_scan_into_the_model_frame(scan, tmp_path):
    """A scan stored z-up, looking along -y, reads back in the model's axes."""
    meta = {"up": "+z", "forward": "-y"}
    d = _copy(scan, tmp_path, meta)
    original = load_scan(scan["folder"])
    R = read_metadata(d).rotation()
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 1, 0])  # up -> +y
    np.testing.assert_allclose(R @ [0, -1, 0], [0, 0, 1])  # forward -> +z
    assert np.isclose(np.linalg.det(R), 1.0)
    # store the scan in the declared axes: scan coordinates = R^T model coordinates
    from stages.mesh import read_mesh, write_mesh

    mesh_path = next(p for p in d.iterdir() if p.name in ("scan.obj", "scan.ply"))
    mesh = read_mesh(mesh_path)
    mesh.vertices = mesh.vertices @ R
    write_mesh(mesh_path, mesh)
    lm = json.loads((d / "landmarks.json").read_text())
    lm["points"] = (np.asarray(lm["points"]) @ R).tolist()
    (d / "landmarks.json").write_text(json.dumps(lm))
    turned = load_scan(d)
    np.testing.assert_allclose(turned.vertices, original.vertices, atol=1e-9)
    np.testing.assert_allclose(turned.landmarks, original.landmarks, atol=1e-9)


def test_a_declared_unit_the_scale_contradicts_is_refused(scan, tmp_path):
    s = abs(scan["reference"].transform.scale)  # model (cm) -> scan
    nearest = min(UNIT_METRES, key=lambda u: abs(np.log(s * UNIT_METRES[u] / 0.01)))
    wrong = "m" if nearest != "m" else "mm"
    ok = register_scan(scan["model"], _copy(scan, tmp_path / "a", {"units": nearest}),
                       texture_size=0, **QUIET)  # fmt: skip
    assert ok.report["gate"]["passed"]
    d = _copy(scan, tmp_path / "b", {"units": wrong})
    with pytest.raises(InputError, match=rf"units is '{wrong}', but the registered face is") as e:
        register_scan(scan["model"], d, texture_size=0, **QUIET)
    assert str(e.value).startswith(str(d / "scan.json") + ": ")
    assert f"the mesh looks like '{nearest}'" in str(e.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"albedo": {"colour_space": "aces"}}', r"albedo\.colour_space: 'aces' is not one of"),
        ('{"units": "furlong"}', r"units: 'furlong' is not one of"),
        ('{"colour": "srgb"}', r"the top level: Additional properties are not allowed"),
        ('{"displacement": {"scale": 0}}', r"displacement\.scale: 0 is less than or equal"),
        ('{"up": "+y", "forward": "-y"}', r"up \+y and forward -y lie on one axis"),
        ('{"units": ', r"cannot read the scan metadata JSON"),
    ],
)
def test_bad_metadata_is_one_message_naming_the_file(scan, tmp_path, text, message):
    d = _copy(scan, tmp_path)
    (d / "scan.json").write_text(text)
    with pytest.raises(InputError, match=message) as e:
        load_scan(d)
    assert str(e.value).startswith(str(d / "scan.json") + ": ")
    assert len(str(e.value).splitlines()) == 1


def test_albedo_colour_space_overrides_the_file_type(scan, tmp_path):
    d = _copy(scan, tmp_path, {"albedo": {"colour_space": "srgb"}})
    linear = load_scan(scan["folder"]).albedo
    decoded = load_scan(d).albedo  # the EXR's values taken as sRGB-encoded
    from stages.imageio import srgb_to_linear

    np.testing.assert_allclose(decoded, srgb_to_linear(linear), atol=1e-6)
    assert not np.allclose(decoded, linear, atol=1e-3)


# ---------------------------------------------------------------- landmark file formats
def _landmark_files(folder, pts):
    """The same 68 points as landmarks.json, MeshLab picked points, text and CSV."""
    import json

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "a.json").write_text(json.dumps({"convention": "ibug68", "points": pts.tolist()}))
    rows = "".join(f'  <point x="{x!r}" y="{y!r}" z="{z!r}" name="{i}" active="1"/>\n'
                   for i, (x, y, z) in enumerate(pts))  # fmt: skip
    (folder / "a.pp").write_text(
        '<!DOCTYPE PickedPoints>\n<PickedPoints>\n <DocumentData>\n  <DataFileName name="scan.ply"/>\n'
        f" </DocumentData>\n{rows}"
        '  <point x="9" y="9" z="9" name="off" active="0"/>\n</PickedPoints>\n'
    )
    (folder / "a.txt").write_text("# x y z\n" + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts))
    (folder / "a.csv").write_text("".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in pts))
    return folder


def test_landmark_formats_read_the_same_points(tmp_path):
    from stages.register.scan import read_landmarks

    pts = np.random.default_rng(3).normal(size=(68, 3))
    d = _landmark_files(tmp_path, pts)
    for name in ("a.json", "a.pp", "a.txt", "a.csv"):
        np.testing.assert_array_equal(read_landmarks(str(d / name)), pts, err_msg=name)
    (d / "b.txt").write_text("".join(f"{x} {y} {z}\n" for x, y, z in pts[:67]))
    with pytest.raises(InputError, match=r"b\.txt: expected 68 landmark points .*\(67, 3\)"):
        read_landmarks(str(d / "b.txt"))
    (d / "c.csv").write_text("1,2,x\n")
    with pytest.raises(InputError, match=r"c\.csv: landmark rows must be 3 numbers"):
        read_landmarks(str(d / "c.csv"))
    (d / "d.pp").write_text("<PickedPoints><point x='1'/>")
    with pytest.raises(InputError, match=r"d\.pp: cannot read MeshLab picked points"):
        read_landmarks(str(d / "d.pp"))


def test_a_scan_folder_with_meshlab_picked_points(scan, tmp_path):
    """``landmarks.pp`` in place of ``landmarks.json`` gives the same landmarks; both at once
    are one error naming the folder."""
    d = _copy(scan, tmp_path)
    pts = load_scan(d, **QUIET).landmarks
    _landmark_files(tmp_path / "lm", pts)
    shutil.copy(tmp_path / "lm" / "a.pp", d / "landmarks.pp")
    with pytest.raises(InputError, match=r"landmarks\.json and landmarks\.pp: keep one") as err:
        load_scan(d, **QUIET)
    assert err.value.path == str(d)
    (d / "landmarks.json").unlink()
    back = load_scan(d, **QUIET)
    np.testing.assert_array_equal(back.landmarks, pts)
    assert back.paths["landmarks"] == str(d / "landmarks.pp")
