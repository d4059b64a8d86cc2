"""Tests for stages.imageio (OpenImageIO-backed image reading and writing)."""

from __future__ import annotations

import os

import numpy as np
import OpenImageIO as oiio
import pytest

from stages import imageio
from stages.errors import InputError
from stages.imageio import (
    linear_to_srgb,
    read_image,
    srgb_to_linear,
    write_image,
    write_preview_png,
)


def _random(shape, seed=0):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


def _raw_spec(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    info = (
        spec.format.basetype,
        tuple(spec.channelnames),
        spec.getattribute("compression"),
        spec.width,
        spec.height,
    )
    inp.close()
    return info


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_half(tmp_path, channels):
    a = _random((17, 23, channels)) * 4.0 - 1.0  # include negatives and values > 1
    path = tmp_path / "img.exr"
    write_image(path, a)
    b = read_image(path, channels=channels, size=(17, 23))
    assert b.dtype == np.float32 and b.shape == (17, 23, channels)
    # half has an 11-bit significand: relative error <= 2**-11
    np.testing.assert_allclose(b, a, rtol=2**-11, atol=1e-7)
    assert not np.array_equal(b, a)  # really stored as half
    basetype, names, compression, _, _ = _raw_spec(path)
    assert basetype == oiio.BASETYPE.HALF
    assert compression == "zip"
    assert names == (("Y",) if channels == 1 else ("R", "G", "B", "A")[:channels])


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_float_exact(tmp_path, channels):
    a = _random((9, 5, channels), seed=1) * 1e4 - 3.0
    path = tmp_path / "img.exr"
    write_image(path, a, dtype="float", compression="none")
    b = read_image(path)
    np.testing.assert_array_equal(b, a)
    basetype, _, compression, _, _ = _raw_spec(path)
    assert basetype == oiio.BASETYPE.FLOAT
    assert compression == "none"


def test_two_dimensional_array_reads_back_with_one_channel(tmp_path):
    a = _random((6, 8))
    write_image(tmp_path / "g.exr", a, dtype="float")
    b = read_image(tmp_path / "g.exr")
    assert b.shape == (6, 8, 1)
    np.testing.assert_array_equal(b[:, :, 0], a)


def test_orientation_row0_is_top(tmp_path):
    a = np.zeros((4, 3), dtype=np.float32)
    a[0, 2] = 1.0  # top right
    write_image(tmp_path / "o.png", a)
    inp = oiio.ImageInput.open(str(tmp_path / "o.png"))
    raw = inp.read_image(0, 0, 0, 1, "uint8")  # OIIO scanline 0 = top of the file
    inp.close()
    assert raw.reshape(4, 3)[0, 2] == 255 and raw.sum() == 255


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_png_round_trip_8bit(tmp_path, channels):
    a = _random((31, 19, channels), seed=channels)
    if channels == 4:
        a[..., 3] *= 0.05  # low alpha: colour must not be (un)premultiplied
    path = tmp_path / "img.png"
    write_image(path, a)
    b = read_image(path, channels=channels, size=(31, 19))
    assert np.abs(b - a).max() <= 0.5 / 255 + 1e-6
    assert _raw_spec(path)[0] == oiio.BASETYPE.UINT8
    # values are exactly k/255
    np.testing.assert_allclose(b * 255, np.round(b * 255), atol=1e-4)


def test_png_clips_out_of_range(tmp_path):
    a = np.array([[-0.5, 0.0, 1.0, 7.0]], dtype=np.float32)
    write_image(tmp_path / "c.png", a)
    np.testing.assert_allclose(read_image(tmp_path / "c.png")[0, :, 0], [0, 0, 1, 1])


def test_png_uint16(tmp_path):
    a = _random((8, 8, 3), seed=5)
    write_image(tmp_path / "s.png", a, dtype="uint16")
    assert _raw_spec(tmp_path / "s.png")[0] == oiio.BASETYPE.UINT16
    assert np.abs(read_image(tmp_path / "s.png") - a).max() <= 0.5 / 65535 + 1e-7


@pytest.mark.parametrize("dtype", ["float", "uint8"])
def test_tiff_round_trip(tmp_path, dtype):
    a = _random((7, 9, 3), seed=6)
    write_image(tmp_path / "t.tif", a, dtype=dtype)
    b = read_image(tmp_path / "t.tif", channels=3, size=(7, 9))
    tol = 0 if dtype == "float" else 0.5 / 255 + 1e-6
    assert np.abs(b - a).max() <= tol


def test_jpeg_read_scaled(tmp_path):
    path = str(tmp_path / "j.jpg")
    spec = oiio.ImageSpec(8, 8, 3, oiio.UINT8)
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec)
    out.write_image(np.full((8, 8, 3), 200, dtype=np.uint8))
    out.close()
    b = read_image(path)
    assert b.dtype == np.float32 and b.shape == (8, 8, 3)
    assert np.abs(b - 200 / 255).max() < 3 / 255


def test_size_mismatch_names_file(tmp_path):
    path = tmp_path / "m.exr"
    write_image(path, _random((8, 12, 3)))
    with pytest.raises(InputError) as err:
        read_image(path, size=16)
    assert str(path) in str(err.value)
    assert "expected size 16x16" in str(err.value) and "found 8x12" in str(err.value)
    with pytest.raises(InputError, match="found 8x12"):
        read_image(path, size=(12, 8))
    assert read_image(path, size=(8, 12)).shape == (8, 12, 3)


def test_channel_mismatch_names_file(tmp_path):
    path = tmp_path / "m.png"
    write_image(path, _random((4, 4, 4)))
    with pytest.raises(InputError) as err:
        read_image(path, channels=3)
    assert str(path) in str(err.value)
    assert "expected 3 channels, found 4" in str(err.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.exr"
    with pytest.raises(InputError, match="file does not exist") as err:
        read_image(path)
    assert err.value.path == str(path)


def test_corrupt_file_raises_input_error(tmp_path):
    path = tmp_path / "corrupt.exr"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(path) in str(err.value)
    assert "OpenEXR" in str(err.value)  # OIIO's own error text is passed on


def test_truncated_file_raises_input_error(tmp_path):
    good = tmp_path / "good.exr"
    write_image(good, _random((64, 64, 3)), dtype="float", compression="none")
    data = good.read_bytes()
    bad = tmp_path / "trunc.exr"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="trunc.exr"):
        read_image(bad)


def _write_raw_exr(path, pixels):
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], oiio.FLOAT)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(pixels)
    out.close()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_exr_raises(tmp_path, bad):
    pixels = np.zeros((5, 6, 3), dtype=np.float32)
    pixels[2, 4, 1] = bad
    path = tmp_path / "nan.exr"
    _write_raw_exr(path, pixels)
    with pytest.raises(InputError, match="non-finite") as err:
        read_image(path)
    assert "row 2, column 4, channel 1" in str(err.value)
    assert str(path) in str(err.value)


def test_write_refuses_non_finite(tmp_path):
    a = np.zeros((3, 3), dtype=np.float32)
    a[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_image(tmp_path / "x.exr", a)
    assert not os.listdir(tmp_path)


def test_atomic_write_leaves_no_temp_files(tmp_path):
    for name in ("a.exr", "b.png", "c.tif"):
        write_image(tmp_path / name, _random((4, 4, 3)))
    write_preview_png(tmp_path / "d.png", _random((4, 4, 3)))
    assert sorted(os.listdir(tmp_path)) == ["a.exr", "b.png", "c.tif", "d.png"]


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    path = tmp_path / "keep.exr"
    old = np.full((4, 4, 3), 0.25, dtype=np.float32)
    write_image(path, old)
    before = path.read_bytes()

    real_create = oiio.ImageOutput.create

    class Boom(RuntimeError):
        pass

    class FailingOutput:
        def __init__(self, out):
            self._out = out

        def open(self, *args):
            return self._out.open(*args)

        def write_image(self, pixels):
            half = np.ascontiguousarray(pixels[:2])
            self._out.write_scanlines(0, 2, 0, half)  # partial data on disk, then die
            raise Boom("disk on fire")

        def close(self):
            return self._out.close()

        def geterror(self):
            return self._out.geterror()

    monkeypatch.setattr(
        imageio.oiio.ImageOutput, "create", staticmethod(lambda p: FailingOutput(real_create(p)))
    )
    with pytest.raises(Boom):
        write_image(path, np.ones((4, 4, 3), dtype=np.float32))
    monkeypatch.undo()

    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.exr"]
    np.testing.assert_array_equal(read_image(path), old)


def test_oiio_failure_is_os_error_and_keeps_old_file(tmp_path, monkeypatch):
    path = tmp_path / "keep.png"
    write_image(path, np.zeros((2, 2)))
    before = path.read_bytes()
    monkeypatch.setattr(imageio.oiio.ImageOutput, "create", staticmethod(lambda p: None))
    with pytest.raises(OSError, match="keep.png"):
        write_image(path, np.ones((2, 2)))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.png"]


@pytest.mark.parametrize(
    "shape",
    [(4,), (2, 3, 4, 1), (3, 3, 5), (0, 3), (3, 3, 0)],
)
def test_unsupported_shape(tmp_path, shape):
    with pytest.raises(ValueError, match="shape"):
        write_image(tmp_path / "x.exr", np.zeros(shape, dtype=np.float32))
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize(
    ("name", "kwargs", "match"),
    [
        ("x.bmp", {}, "extension"),
        ("x.exr", {"dtype": "uint8"}, "dtype"),
        ("x.exr", {"compression": "lzma"}, "compression"),
        ("x.png", {"dtype": "half"}, "dtype"),
        ("x.png", {"compression": "zip"}, "compression"),
    ],
)
def test_unsupported_options(tmp_path, name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        write_image(tmp_path / name, np.zeros((2, 2, 3)), **kwargs)
    assert not os.listdir(tmp_path)


def test_srgb_curve():
    x = np.linspace(-0.1, 1.2, 1001)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)
    assert linear_to_srgb(0.0) == 0.0
    np.testing.assert_allclose(linear_to_srgb(1.0), 1.0)
    np.testing.assert_allclose(linear_to_srgb(0.18), 0.4613561, atol=1e-6)
    np.testing.assert_allclose(srgb_to_linear(0.5), 0.2140411, atol=1e-6)
    assert linear_to_srgb(np.zeros(3, dtype=np.float32)).dtype == np.float32
    # monotone and continuous across the toe
    y = linear_to_srgb(np.linspace(0, 1, 100001))
    assert np.all(np.diff(y) > 0)


def test_preview_png_is_srgb_encoded(tmp_path):
    lin = np.array([[0.0, 0.18, 1.0, 2.0]], dtype=np.float32)
    rgba = np.stack([lin, lin, lin, np.full_like(lin, 0.5)], axis=-1)
    path = tmp_path / "p.png"
    write_preview_png(path, rgba)
    b = read_image(path, channels=4)
    np.testing.assert_allclose(b[0, :, 0], [0, 118 / 255, 1, 1], atol=0.5 / 255)
    np.testing.assert_allclose(b[0, :, 3], 128 / 255, atol=0.5 / 255)  # alpha stays linear
    with pytest.raises(ValueError, match="png"):
        write_preview_png(tmp_path / "p.exr", rgba)


def test_writes_are_byte_reproducible(tmp_path):
    """Same pixels give the same bytes (no wall-clock time stamp in the header)."""
    import hashlib
    import time

    rng = np.random.default_rng(0)
    img = rng.uniform(size=(32, 32, 3)).astype(np.float32)
    digests = []
    for i in range(2):
        for ext in ("exr", "tif", "png"):
            write_image(tmp_path / f"{i}.{ext}", img)
        digests.append(
            [
                hashlib.sha256((tmp_path / f"{i}.{e}").read_bytes()).hexdigest()
                for e in ("exr", "tif", "png")
            ]
        )
        time.sleep(1.1)
    assert digests[0] == digests[1]


def test_image_info_reads_the_header(tmp_path):
    from stages.imageio import image_info

    path = tmp_path / "a.exr"
    write_image(path, np.zeros((6, 10, 3), np.float32))
    assert image_info(path) == (6, 10, 3)
    write_image(tmp_path / "m.png", np.zeros((4, 5), np.float32))
    assert image_info(tmp_path / "m.png") == (4, 5, 1)
    with pytest.raises(InputError, match="does not exist"):
        image_info(tmp_path / "missing.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an image")
    with pytest.raises(InputError, match="bad.exr"):
        image_info(bad)


def test_background_writer_writes_everything_before_close(tmp_path):
    from stages.imageio import BackgroundWriter

    arrays = [np.full((8, 8, 3), i / 8, np.float32) for i in range(5)]  # exact in half
    with BackgroundWriter(pending=2) as out:
        for i, a in enumerate(arrays):
            out.write(tmp_path / f"{i}.exr", a)
    for i, a in enumerate(arrays):
        np.testing.assert_array_equal(read_image(tmp_path / f"{i}.exr"), a)


def test_background_writer_reraises_a_failed_write(tmp_path):
    from stages.imageio import BackgroundWriter

    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError):
        with BackgroundWriter() as out:
            out.write(blocker / "a.exr", np.zeros((4, 4), np.float32))  # parent is a file
    with pytest.raises(ValueError, match="NaN"):  # bad arrays fail in the caller, at once
        with BackgroundWriter() as out:
            out.write(tmp_path / "b.exr", np.full((4, 4), np.nan, np.float32))
    assert not (tmp_path / "b.exr").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_importing_stages_turns_numpy_hugepage_advice_off():
    """stages/__init__ switches numpy's THP advice off (synchronous compaction costs)."""
    import subprocess
    import sys

    code = "import stages, numpy; print(numpy.core.multiarray._get_madvise_hugepage())"
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "False", out.stderr
    env["NUMPY_MADVISE_HUGEPAGE"] = "1"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "True", out.stderr


def _header(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    out = tuple(spec.channelnames), {a.name: a.value for a in spec.extra_attribs}
    inp.close()
    return out


@pytest.mark.parametrize(
    "names",
    [("Z",), ("compression", "expansion"), ("N.X", "N.Y", "N.Z"), ("X", "Y", "Z")],
)
def test_exr_data_channels_and_attributes(tmp_path, names):
    """Named data channels: stored as given, in order, with no colour space; attributes kept."""
    a = _random((5, 7, len(names)), seed=3)
    path = tmp_path / "data.exr"
    attrs = {"tw:units": "cm (model units)", "tw:count": 3, "tw:scale": 0.5}
    write_image(path, a, dtype="float", channels=names, attributes=attrs)
    got, header = _header(path)
    assert got == names
    assert "oiio:ColorSpace" not in header  # data, not colour
    assert {k: header[k] for k in attrs} == attrs
    assert header["DateTime"] == imageio.FIXED_DATETIME and header["compression"] == "zip"
    np.testing.assert_array_equal(read_image(path, channels=len(names)), a)  # by index
    write_image(tmp_path / "colour.exr", a[..., :1].repeat(3, -1))
    assert _header(tmp_path / "colour.exr")[1]["oiio:ColorSpace"] == "lin_rec709"  # R, G, B


def test_exr_channel_names_that_would_reorder_are_refused(tmp_path):
    """OpenEXR sorts channels by name: an order that reads back otherwise is an error."""
    path = tmp_path / "m.exr"
    write_image(path, np.zeros((2, 2, 2), np.float32))
    before = path.read_bytes()
    with pytest.raises(ValueError, match=r"read back as \('compression', 'expansion'\)"):
        write_image(path, np.zeros((2, 2, 2), np.float32), channels=("expansion", "compression"))
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["m.exr"]


@pytest.mark.parametrize(
    ("name", "kwargs", "match"),
    [
        ("x.exr", {"channels": ("A", "B")}, "2 channel names given for 3"),
        ("x.exr", {"channels": ("Z", "Z", "Z")}, "unique"),
        ("x.png", {"channels": ("X", "Y", "Z")}, r"\.exr files only"),
        ("x.tif", {"attributes": {"tw:units": "cm"}}, r"\.exr files only"),
        ("x.exr", {"attributes": {"compression": "piz"}}, "set by write_image"),
        ("x.exr", {"attributes": {"oiio:ColorSpace": "Raw"}}, "set by write_image"),
        ("x.exr", {"attributes": {"tw:units": ["cm"]}}, "str, int or float"),
    ],
)
def test_bad_channel_names_and_attributes(tmp_path, name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        write_image(tmp_path / name, np.zeros((2, 2, 3)), **kwargs)
    from stages.imageio import BackgroundWriter

    with pytest.raises(ValueError, match=match):  # checked in the caller's frame
        with BackgroundWriter() as out:
            out.write(tmp_path / name, np.zeros((2, 2, 3)), **kwargs)
    assert not os.listdir(tmp_path)


def test_background_writer_names_channels(tmp_path):
    from stages.imageio import BackgroundWriter

    with BackgroundWriter() as out:
        out.write(tmp_path / "n.exr", np.zeros((4, 4, 3)), channels=("N.X", "N.Y", "N.Z"))
    assert _header(tmp_path / "n.exr")[0] == ("N.X", "N.Y", "N.Z")


def test_tension_maps_are_named_data(demo_model, tmp_path):
    """results/tension_maps EXRs: channels compression, expansion (no colour space)."""
    from stages.wrinkles import TensionMapSettings, run_tension_maps, tension_map_paths

    w = np.zeros(len(demo_model.expression_names))
    w[demo_model.expression_index("jawOpen")] = 1.0
    np.savez(tmp_path / "neutral.npz", vertices=demo_model.vertices())
    np.savez(tmp_path / "open.npz", vertices=demo_model.vertices(expression=w))
    outs = tension_map_paths(tmp_path / "tm", ["open"], demo_model.skin_tiles)
    run_tension_maps(
        demo_model,
        tmp_path / "neutral.npz",
        {"open": tmp_path / "open.npz"},
        outs,
        TensionMapSettings(size=16),
        progress=lambda *_: None,
    )
    for path in outs["open"].values():
        names, header = _header(path)
        assert names == ("compression", "expansion")
        assert "oiio:ColorSpace" not in header
        assert read_image(path, channels=2).max() > 0
