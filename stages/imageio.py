"""Image files in and out, through OpenImageIO.

Every texture the pipeline reads or writes goes through :func:`read_image` and
:func:`write_image`, so the conventions are fixed in one place:

* arrays are ``(H, W, C)`` ``float32`` with row 0 the **top** of the image;
* 8/16-bit integer files are scaled to ``[0, 1]`` on read, and quantised from ``[0, 1]``
  (clipped, rounded to nearest) on write;
* alpha is treated as plain data: colour channels are never (un)premultiplied on the way in
  or out, so a packed RGBA mask round-trips exactly;
* every write is atomic (:func:`stages.io.atomic_path`): a failed write leaves the previous
  file, if any, untouched and no temporary file behind;
* colour images use the channel names R, G, B, A (OpenImageIO then reads an EXR as
  scene-linear Rec.709 colour); data images (depth, normals, weights) are written with their
  own EXR channel names (``channels=``), which OpenImageIO reads without a colour space, and
  may carry their units and conventions as header attributes (``attributes=``). Readers take
  the channels by index, in the order written.

Float images that hold NaN or infinity are rejected on read (they would silently poison every
later filter), and :func:`write_image` refuses to write them.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import OpenImageIO as oiio

from stages.errors import InputError
from stages.io import atomic_path

__all__ = [
    "BackgroundWriter",
    "image_info",
    "read_image",
    "write_image",
    "write_preview_png",
    "linear_to_srgb",
    "srgb_to_linear",
]

_CHANNEL_NAMES = ("R", "G", "B", "A")

_FLOAT_BASETYPES = {oiio.BASETYPE.HALF, oiio.BASETYPE.FLOAT, oiio.BASETYPE.DOUBLE}

# Per format: allowed ``dtype`` values (first one is the default) and allowed compressions
# (first one is the default; ``None`` means the format takes no compression setting).
_EXR_DTYPES = {"half": oiio.HALF, "float": oiio.FLOAT}
_EXR_COMPRESSIONS = ("zip", "none", "zips", "piz", "rle", "pxr24", "b44", "b44a", "dwaa", "dwab")
_PNG_DTYPES = {"uint8": np.uint8, "uint16": np.uint16}
_TIFF_DTYPES = {"float": oiio.FLOAT, "half": oiio.HALF, "uint8": np.uint8, "uint16": np.uint16}
_TIFF_COMPRESSIONS = ("zip", "none", "lzw")


def _unassociated_config() -> oiio.ImageSpec:
    """Reader/writer hint: keep alpha unassociated (do not premultiply colour by alpha)."""
    spec = oiio.ImageSpec()
    spec.attribute("oiio:UnassociatedAlpha", 1)
    return spec


def _normalise_size(size) -> tuple[int, int]:
    if np.ndim(size) == 0:
        return int(size), int(size)
    h, w = size
    return int(h), int(w)


def _open(path: str):
    """Open ``path`` for reading; InputError naming the file when that is impossible."""
    if not os.path.exists(path):
        raise InputError("file does not exist", path)
    if os.path.isdir(path):
        raise InputError("is a directory, not an image file", path)
    inp = oiio.ImageInput.open(path, _unassociated_config())
    if inp is None:
        msg = oiio.geterror() or "unknown error"
        raise InputError(f"cannot open image: {msg}", path)
    return inp


def image_info(path) -> tuple[int, int, int]:
    """``(height, width, channels)`` of an image file, from its header only (no pixels read).

    Raises
    ------
    InputError
        The file does not exist or OpenImageIO cannot open it.
    """
    path = os.fspath(path)
    inp = _open(path)
    try:
        spec = inp.spec()
        return int(spec.height), int(spec.width), int(spec.nchannels)
    finally:
        inp.close()


def is_display_encoded(path) -> bool:
    """Whether an image file stores display-encoded (sRGB) values rather than linear data.

    Integer pixel formats (8- and 16-bit PNG, JPEG, TIFF) hold sRGB-encoded colour unless
    their header names a linear colour space; float formats (EXR, float TIFF) hold linear
    values. From the header only.
    """
    path = os.fspath(path)
    inp = _open(path)
    try:
        spec = inp.spec()
        integer = spec.format.basetype in (oiio.UINT8, oiio.UINT16, oiio.INT8, oiio.INT16)
        space = str(spec.getattribute("oiio:ColorSpace") or "").lower()
    finally:
        inp.close()
    return bool(integer and "lin" not in space)


def read_image(path, channels: int | None = None, size=None) -> np.ndarray:
    """Read an image file into a float32 array.

    Parameters
    ----------
    path : str or os.PathLike
        Any format OpenImageIO reads (EXR, PNG, TIFF, JPEG, ...). Only the first subimage and
        its full-resolution level are read.
    channels : int, optional
        Expected channel count; a file with another count is rejected.
    size : int or (int, int), optional
        Expected size, ``(H, W)``, or one int for a square image; a file of another size is
        rejected.

    Returns
    -------
    numpy.ndarray
        ``(H, W, C)`` float32, row 0 the top of the image. Integer files are scaled to
        ``[0, 1]`` (``value / 255`` for 8-bit, ``value / 65535`` for 16-bit); float files keep
        their values.

    Raises
    ------
    InputError
        The file does not exist, OpenImageIO cannot read it (its error text is included), its
        channel count or size is not the expected one, or a float file holds NaN/inf.
    """
    path = os.fspath(path)
    inp = _open(path)
    try:
        spec = inp.spec()
        h, w, nch = spec.height, spec.width, spec.nchannels
        if channels is not None and nch != int(channels):
            raise InputError(f"expected {int(channels)} channels, found {nch}", path)
        if size is not None:
            eh, ew = _normalise_size(size)
            if (h, w) != (eh, ew):
                raise InputError(
                    f"expected size {eh}x{ew} (HxW), found {h}x{w}",
                    path,
                )
        pixels = inp.read_image(0, 0, 0, nch, "float")
        err = inp.geterror()
        if pixels is None or err:
            raise InputError(
                f"cannot read image: {err or oiio.geterror() or 'unknown error'}", path
            )
        is_float = spec.format.basetype in _FLOAT_BASETYPES
    finally:
        inp.close()

    array = np.asarray(pixels, dtype=np.float32)
    if array.ndim == 2:
        array = array[:, :, None]
    array = array.reshape(h, w, nch)
    if is_float and not _all_finite(array):
        bad = ~np.isfinite(array)
        if bad.any():
            r, c, ch = np.argwhere(bad)[0]
            raise InputError(
                f"{int(bad.sum())} non-finite (NaN/inf) texel value(s), first at row {r}, "
                f"column {c}, channel {ch}",
                path,
            )
    return np.ascontiguousarray(array)


def _all_finite(a: np.ndarray) -> bool:
    """No NaN or infinity in ``a``, without a full-size temporary (min and max propagate NaN)."""
    if a.size == 0 or not np.issubdtype(a.dtype, np.inexact):
        return True
    return bool(np.isfinite(a.min()) and np.isfinite(a.max()))


def _as_hwc(array) -> np.ndarray:
    """Validate an image array and return it as ``(H, W, C)``, C in 1..4.

    Booleans become uint8 0/1 scaled later; float32 stays float32 (no float64 round trip,
    which costs seconds per 4096 px image); other numbers become float64.
    """
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3:
        raise ValueError(f"image array must be (H, W) or (H, W, C), got shape {a.shape}")
    h, w, c = a.shape
    if h == 0 or w == 0:
        raise ValueError(f"image array is empty, shape {a.shape}")
    if not 1 <= c <= 4:
        raise ValueError(f"image array must have 1 to 4 channels, got shape {a.shape}")
    if not (a.dtype == np.bool_ or np.issubdtype(a.dtype, np.number)) or np.iscomplexobj(a):
        raise ValueError(f"image array must be real numbers, got dtype {a.dtype}")
    if a.dtype == np.bool_:
        return a.astype(np.float32)
    if a.dtype != np.float32:
        a = a.astype(np.float64)
    if not _all_finite(a):
        raise ValueError("image array holds NaN or infinite values")
    return a


def _quantise(a: np.ndarray, dtype) -> np.ndarray:
    top = np.iinfo(dtype).max
    scaled = np.minimum(np.maximum(a, 0.0), 1.0) * top
    return np.rint(scaled, out=scaled).astype(dtype)


def _pick(value, allowed, what: str, ext: str):
    if value is None:
        return next(iter(allowed))
    key = str(value).lower()
    if key not in allowed:
        choices = ", ".join(repr(k) for k in allowed)
        raise ValueError(f"{what} {value!r} is not supported for {ext} files (use {choices})")
    return key


#: Time stamp written into every image header (byte-reproducible outputs).
FIXED_DATETIME = "1970:01:01 00:00:00"


#: Header attributes that :func:`write_image` sets itself (``compression`` is an argument).
_RESERVED_ATTRIBUTES = ("compression", "DateTime", "oiio:UnassociatedAlpha", "oiio:ColorSpace")


def _check_header(c: int, ext: str, channels, attributes) -> tuple:
    """Validated ``(channel names or None, attributes dict)`` of a write."""
    if channels is not None:
        if ext != ".exr":
            raise ValueError(f"channel names are stored in .exr files only, not {ext}")
        if isinstance(channels, str):
            channels = (channels,)
        channels = tuple(str(n) for n in channels)
        if len(channels) != c:
            raise ValueError(f"{len(channels)} channel names given for {c} channel(s): {channels}")
        if len(set(channels)) != c or any(not n for n in channels):
            raise ValueError(f"channel names must be unique and non-empty, got {channels}")
    attributes = dict(attributes or {})
    if attributes and ext != ".exr":
        raise ValueError(f"header attributes are stored in .exr files only, not {ext}")
    for key, value in attributes.items():
        if key in _RESERVED_ATTRIBUTES:
            raise ValueError(f"header attribute {key!r} is set by write_image itself")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise ValueError(f"header attribute {key!r} must be a str, int or float, got {value!r}")
    return channels, attributes


def _check_written(path: str, tmp: str, names: tuple, attributes: dict) -> None:
    """The written header holds ``names`` in that order and every attribute (else ValueError).

    OpenEXR stores channels sorted by name and OpenImageIO reorders them on reading (R, G, B,
    A first within a layer); names that would come back in another order are refused, since
    readers take channels by index.
    """
    inp = oiio.ImageInput.open(tmp)
    if inp is None:
        raise OSError(f"{path}: cannot read back the written header: {oiio.geterror()}")
    try:
        spec = inp.spec()
        got = tuple(spec.channelnames)
        missing = [k for k in attributes if spec.getattribute(k) is None]
    finally:
        inp.close()
    if got != names:
        raise ValueError(
            f"{path}: channel names {names} read back as {got}: OpenEXR keeps channels sorted "
            "by name, so give the names in an order that sorts the same"
        )
    if missing:
        raise ValueError(f"{path}: header attribute(s) {missing} were not stored")


def write_image(
    path,
    array,
    dtype: str | None = None,
    compression: str | None = None,
    *,
    channels=None,
    attributes: dict | None = None,
) -> None:
    """Write an image array atomically; the format follows the file extension.

    Parameters
    ----------
    path : str or os.PathLike
        Destination. ``.exr``: OpenEXR, float data. ``.png``: 8-bit (or 16-bit) integer.
        ``.tif`` / ``.tiff``: TIFF.
    array : array_like
        ``(H, W)`` or ``(H, W, C)`` with C in 1..4; row 0 is the top of the image. Channels are
        named R, G, B, A (a single-channel EXR channel is named ``Y``) unless ``channels``
        names them. Must be finite.
    dtype : str, optional
        Stored pixel type. ``.exr``: ``'half'`` (default) or ``'float'``. ``.png``: ``'uint8'``
        (default) or ``'uint16'``. ``.tif``: ``'float'`` (default), ``'half'``, ``'uint8'`` or
        ``'uint16'``. Integer types store ``round(clip(x, 0, 1) * max)``.
    compression : str, optional
        ``.exr``: ``'zip'`` (default), ``'none'``, ``'piz'``, ``'zips'``, ``'rle'``,
        ``'pxr24'``, ``'b44'``, ``'b44a'``, ``'dwaa'``, ``'dwab'``. ``.tif``: ``'zip'``
        (default), ``'lzw'``, ``'none'``. ``.png`` takes none.
    channels : sequence of str, optional
        ``.exr`` only: the channel names, one per channel, e.g. ``("Z",)`` or
        ``("N.X", "N.Y", "N.Z")``. Names other than R, G, B, A mark the image as data:
        OpenImageIO reads it without a colour space (no ``oiio:ColorSpace``). OpenEXR keeps
        channels sorted by name; names that would read back in another order are refused.
    attributes : dict, optional
        ``.exr`` only: extra header attributes, name -> str, int or float (e.g.
        ``{"tw:units": "cm (model units)"}``); ``compression``, ``DateTime``,
        ``oiio:UnassociatedAlpha`` and ``oiio:ColorSpace`` are refused.

    Raises
    ------
    ValueError
        Unsupported extension, shape, dtype or compression, non-finite values, channel names
        or attributes that are malformed, not for this format, or not stored as given.
    OSError
        OpenImageIO failed to write the file (the destination is left untouched).
    """
    _write_hwc(os.fspath(path), _as_hwc(array), dtype, compression, channels, attributes)


def _write_hwc(
    path: str, a: np.ndarray, dtype, compression, channels=None, attributes=None
) -> None:
    """:func:`write_image` of an array :func:`_as_hwc` has already checked."""
    ext = os.path.splitext(path)[1].lower()
    h, w, c = a.shape
    names = _CHANNEL_NAMES[:c]
    channels, attributes = _check_header(c, ext, channels, attributes)

    if ext == ".exr":
        key = _pick(dtype, _EXR_DTYPES, "dtype", ext)
        fmt = _EXR_DTYPES[key]
        comp = _pick(compression, _EXR_COMPRESSIONS, "compression", ext)
        pixels = a.astype(np.float32, copy=False)
        if c == 1:
            names = ("Y",)
        if channels is not None:
            names = channels
    elif ext == ".png":
        key = _pick(dtype, _PNG_DTYPES, "dtype", ext)
        if compression is not None:
            raise ValueError(f"compression is not configurable for {ext} files")
        comp = None
        pixels = _quantise(a, _PNG_DTYPES[key])
        fmt = oiio.UINT8 if key == "uint8" else oiio.UINT16
    elif ext in (".tif", ".tiff"):
        key = _pick(dtype, _TIFF_DTYPES, "dtype", ext)
        comp = _pick(compression, _TIFF_COMPRESSIONS, "compression", ext)
        if key in ("uint8", "uint16"):
            pixels = _quantise(a, _TIFF_DTYPES[key])
            fmt = oiio.UINT8 if key == "uint8" else oiio.UINT16
        else:
            pixels = a.astype(np.float32, copy=False)
            fmt = _TIFF_DTYPES[key]
    else:
        raise ValueError(f"unsupported image extension {ext!r} for {path} (use .exr, .png, .tif)")

    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = names
    spec.alpha_channel = 3 if c == 4 and names[3] == "A" else -1
    spec.attribute("oiio:UnassociatedAlpha", 1)
    # a fixed time stamp: OpenImageIO would otherwise write the wall-clock time into EXR and
    # TIFF headers, so identical runs would give files with different checksums
    spec.attribute("DateTime", FIXED_DATETIME)
    if comp is not None:
        spec.attribute("compression", comp)
    for name, value in attributes.items():
        spec.attribute(name, value)

    pixels = np.ascontiguousarray(pixels)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OSError(f"{path}: cannot create image writer: {oiio.geterror()}")
        try:
            if not out.open(tmp, spec):
                raise OSError(f"{path}: cannot open for writing: {out.geterror()}")
            if not out.write_image(pixels):
                raise OSError(f"{path}: cannot write image: {out.geterror()}")
        finally:
            closed = out.close()
        if not closed:
            raise OSError(f"{path}: cannot finish writing image: {out.geterror()}")
        if channels is not None or attributes:
            _check_written(path, tmp, tuple(names), attributes)


def linear_to_srgb(x) -> np.ndarray:
    """Apply the sRGB transfer curve (encode linear light).

    Parameters
    ----------
    x : array_like
        Linear values, any shape. Values outside ``[0, 1]`` follow the curve's formulas
        (negatives along the linear toe).

    Returns
    -------
    numpy.ndarray
        Encoded values, same shape; float32 input stays float32, other input becomes float64.
    """
    x = np.asarray(x)
    dtype = x.dtype if x.dtype in (np.float32, np.float64) else np.float64
    x = x.astype(np.float64)
    high = 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, high).astype(dtype)


def srgb_to_linear(x) -> np.ndarray:
    """Invert the sRGB transfer curve (decode to linear light).

    Parameters
    ----------
    x : array_like
        sRGB-encoded values, any shape.

    Returns
    -------
    numpy.ndarray
        Linear values, same shape; float32 input stays float32, other input becomes float64.
    """
    x = np.asarray(x)
    dtype = x.dtype if x.dtype in (np.float32, np.float64) else np.float64
    x = x.astype(np.float64)
    high = np.power((np.maximum(x, 0.04045) + 0.055) / 1.055, 2.4)
    return np.where(x <= 0.04045, x / 12.92, high).astype(dtype)


def write_preview_png(path, array) -> None:
    """Write a linear float image as an 8-bit sRGB-encoded PNG, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.png`` file.
    array : array_like
        ``(H, W)`` or ``(H, W, C)``, C in 1..4, linear values (clipped to ``[0, 1]`` after
        encoding). A fourth channel is alpha and is stored without the transfer curve.
    """
    if os.path.splitext(os.fspath(path))[1].lower() != ".png":
        raise ValueError(f"preview must be a .png file, got {os.fspath(path)}")
    a = _as_hwc(array)
    encoded = linear_to_srgb(np.clip(a, 0.0, 1.0))
    if a.shape[2] == 4:
        encoded[:, :, 3] = a[:, :, 3]
    write_image(path, encoded, dtype="uint8")


class BackgroundWriter:
    """:func:`write_image` on a background thread, so encoding overlaps the caller's compute.

    OpenImageIO releases the GIL while it encodes and writes, so one writer thread lets a
    single-process stage use a second core. At most ``pending`` writes are outstanding: a
    further :meth:`write` waits for the oldest one, which bounds the memory held by queued
    arrays. The caller must not modify an array after handing it over. A failed write is
    re-raised by the next :meth:`write` or by leaving the ``with`` block; every write is atomic,
    so a failure leaves no partial file.

    Use as a context manager::

        with BackgroundWriter() as out:
            out.write("a.exr", albedo)
    """

    def __init__(self, pending: int = 1):
        if pending < 1:
            raise ValueError(f"pending must be at least 1, got {pending}")
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="image-writer")
        self._pending = int(pending)
        self._futures = []

    def _drain(self, keep: int) -> None:
        while len(self._futures) > keep:
            self._futures.pop(0).result()

    def write(
        self,
        path,
        array,
        dtype: str | None = None,
        compression: str | None = None,
        *,
        channels=None,
        attributes: dict | None = None,
    ) -> None:
        """Queue ``write_image(path, array, ...)``; checks the array and header now."""
        a = _as_hwc(array)  # bad arrays fail here, in the caller's frame
        path = os.fspath(path)
        ext = os.path.splitext(path)[1].lower()
        _check_header(a.shape[2], ext, channels, attributes)
        self._drain(self._pending - 1)
        self._futures.append(
            self._pool.submit(_write_hwc, path, a, dtype, compression, channels, attributes)
        )

    def close(self) -> None:
        """Wait for every queued write; re-raise the first failure."""
        try:
            self._drain(0)
        finally:
            for f in self._futures:
                f.cancel()
            self._futures.clear()
            self._pool.shutdown(wait=True)

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # the caller failed: finish what is queued, keep the caller's exception
            with contextlib.suppress(Exception):
                self.close()
