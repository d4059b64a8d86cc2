"""Wavefront OBJ reading and writing.

Polygons of any size are kept as they are (no triangulation). Supported statements: ``v`` (with
optional ``w`` or an ``r g b`` colour extension), ``vt``, ``vn``, ``f`` in the ``v``, ``v/vt``,
``v//vn`` and ``v/vt/vn`` forms with positive or negative (relative) indices, ``g`` / ``o``
groups, ``usemtl`` materials and ``mtllib``. Other statements (``s``, ``l``, ``p``, free-form
geometry) are ignored.

Parsing is vectorised: lines are classified by their first bytes with numpy, every kind of
statement is joined into one buffer and converted by numpy in a single call. Only when that
fast conversion fails does a line-by-line pass run, to name the offending line.

Scan meshes in OBJ are read here rather than by pymeshlab, whose OBJ reader crashes on a face
index past the last vertex and drops NaN vertices and non-numeric values silently
(:mod:`stages.mesh.meshlab`).
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from stages.errors import InputError
from stages.io import atomic_path

from .polygons import Mesh, Polygons

_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True  # what bytes.split() splits on
_SLASH = ord("/")

# a ``v`` statement: the letter v followed by whitespace or the end of the line
_V_LINE = re.compile(rb"(?m)^[ \t]*v(?![^ \t\n])([^\n]*)")

_PLURAL = {"vertex": "vertices", "texture coordinate": "texture coordinates", "normal": "normals"}


# ---------------------------------------------------------------------------- shared helpers
def read_bytes(path) -> bytes:
    """The whole file as bytes; InputError when it is missing or unreadable."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("file does not exist", path)
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror or exc})", path) from exc


def fromstring(blob: bytes, dtype, expected: int) -> np.ndarray | None:
    """Parse whitespace-separated numbers with numpy; None unless exactly ``expected`` parse."""
    if expected == 0:
        return np.zeros(0, dtype=dtype) if not blob.strip() else None
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            arr = np.fromstring(blob, dtype=dtype, sep=" ")
        except (DeprecationWarning, ValueError):
            return None
    return arr if arr.size == expected else None


def _normalise_newlines(data: bytes) -> bytes:
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return data


#: Records whose last line must end with a line end (a cut file ends inside one).
_RECORDS = (b"v", b"vt", b"vn", b"f")


def _check_complete(path: str, data: bytes) -> None:
    """Refuse a file whose last geometry record has no line end: a file cut in the middle of
    a number still parses (``f 1/1 2/2 3/3`` cut to ``f 1/1 2/2 3/``, ``12`` to ``1``), so
    the missing line end is the only sign of the cut."""
    if not data or data.endswith(b"\n"):
        return
    last = data[data.rfind(b"\n") + 1 :].split(None, 1)
    if last and last[0] in _RECORDS:
        raise InputError(
            "the file ends inside a record: its last line has no line end (a truncated file?); "
            "OBJ records end with a newline",
            path,
            data.count(b"\n") + 1,
        )


def _decode(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace").strip()


def _parse_floats(
    contents: Sequence[bytes],
    line_of: Callable[[int], int],
    path: str,
    what: str,
    allowed: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """Numbers of ``len(contents)`` statement bodies.

    Parameters
    ----------
    contents : sequence of bytes
        The text after the statement keyword of every line.
    line_of : callable
        ``line_of(k)`` is the 1-based file line of ``contents[k]`` (called only on error).
    allowed : tuple of int
        Accepted numbers of values per line.

    Returns
    -------
    values : (sum(counts),) float64
    counts : (n,) int64 values of every line
    """
    n = len(contents)
    counts = np.fromiter(map(len, map(bytes.split, contents)), dtype=np.int64, count=n)
    bad = ~np.isin(counts, allowed)
    if bad.any():
        k = int(np.argmax(bad))
        want = ", ".join(str(a) for a in allowed[:-1])
        want = f"{want} or {allowed[-1]}" if want else str(allowed[-1])
        raise InputError(f"{what} line has {counts[k]} numbers; expected {want}", path, line_of(k))
    values = fromstring(b" ".join(contents), np.float64, int(counts.sum()))
    if values is None:  # slow path: find the offending token, or parse what numpy would not
        out = []
        for k, body in enumerate(contents):
            for tok in body.split():
                try:
                    out.append(float(tok))
                except ValueError:
                    raise InputError(
                        f"{what} line has a non-numeric value {_decode(tok)!r}", path, line_of(k)
                    ) from None
        values = np.asarray(out, dtype=np.float64)
    return values, counts


def _columns(values: np.ndarray, counts: np.ndarray, width: int, first: int = 0) -> np.ndarray:
    """(n, width) values ``first:first+width`` of every line; missing ones are 0."""
    n = counts.size
    if n and np.all(counts == counts[0]) and first + width <= counts[0]:
        return values.reshape(n, int(counts[0]))[:, first : first + width].copy()
    starts = np.cumsum(counts) - counts
    cols = first + np.arange(width)
    idx = starts[:, None] + cols
    present = cols < counts[:, None]
    out = np.zeros((n, width), dtype=np.float64)
    out[present] = values[idx[present]]
    return out


def _check_finite(arr: np.ndarray, line_of, path: str, what: str) -> None:
    ok = np.isfinite(arr).all(axis=1)
    if not ok.all():
        k = int(np.argmin(ok))
        raise InputError(f"{what} has a non-finite value ({arr[k].tolist()})", path, line_of(k))


def _vertices(contents, line_of, path):
    """Positions (V, 3) and colours (V, 3) or None of the ``v`` statement bodies."""
    values, counts = _parse_floats(contents, line_of, path, "vertex", (3, 4, 6))
    xyz = _columns(values, counts, 3)
    _check_finite(xyz, line_of, path, "vertex")
    colors = None
    if counts.size and np.all(counts == 6):
        colors = _columns(values, counts, 3, first=3)
        _check_finite(colors, line_of, path, "vertex colour")
    return xyz, colors


# ---------------------------------------------------------------------------- reading
def read_obj(path, vertices_only: bool = False) -> Mesh:
    """Read a Wavefront OBJ file.

    Parameters
    ----------
    path : path-like
    vertices_only : bool
        Read only the ``v`` statements (positions and optional colours) and return a mesh
        without faces. Much faster; meant for reading many shapes of one topology.

    Returns
    -------
    Mesh
        ``vertices`` (V, 3); ``faces`` with every polygon as written; ``uvs`` (T, 2) with
        ``uv_faces`` when the faces use texture coordinates; ``normals`` (Nn, 3) with
        ``normal_faces`` when every face uses normals; ``face_groups`` / ``groups`` when the
        file has ``g`` or ``o`` statements (faces before the first one are in ``"default"``);
        ``face_materials`` / ``materials`` likewise for ``usemtl``; ``mtllib``; and
        ``vertex_colors`` (V, 3) when every ``v`` line has six numbers.

    Raises
    ------
    InputError
        For a missing file, a file without vertices, a malformed statement, or a last
        geometry record without a line end (a cut file); the message names the file and the
        1-based line.
    """
    path = os.fspath(path)
    data = _normalise_newlines(read_bytes(path))
    _check_complete(path, data)
    if vertices_only:
        return _read_vertices_only(path, data)
    return _read_full(path, data)


def _read_vertices_only(path: str, data: bytes) -> Mesh:
    contents = _V_LINE.findall(data)

    def line_of(k: int) -> int:
        match = next(m for i, m in enumerate(_V_LINE.finditer(data)) if i == k)
        return data.count(b"\n", 0, match.start()) + 1

    if not contents:
        raise InputError("file has no vertices", path)
    xyz, colors = _vertices(contents, line_of, path)
    return Mesh(vertices=xyz, faces=Polygons.empty(), vertex_colors=colors)


def _classify(lines: list[bytes]):
    """Masks (n_lines,) of v, vt, vn, f statements and of other non-comment statements."""
    heads = np.array([line[:3] for line in lines], dtype="S3")
    u = heads.view(np.uint8).reshape(-1, 3)
    indented = _WHITESPACE[u[:, 0]]
    if indented.any():
        for i in np.flatnonzero(indented).tolist():
            lines[i] = lines[i].lstrip()
        heads = np.array([line[:3] for line in lines], dtype="S3")
        u = heads.view(np.uint8).reshape(-1, 3)
    c0, c1, c2 = u[:, 0], u[:, 1], u[:, 2]
    end1 = _WHITESPACE[c1] | (c1 == 0)  # keyword ends after one byte (0: the line ends)
    end2 = _WHITESPACE[c2] | (c2 == 0)
    is_v = c0 == ord("v")
    is_vert = is_v & end1
    is_vt = is_v & (c1 == ord("t")) & end2
    is_vn = is_v & (c1 == ord("n")) & end2
    is_f = (c0 == ord("f")) & end1
    skip = (c0 == ord("#")) | (c0 == 0)
    other = ~(is_vert | is_vt | is_vn | is_f | skip)
    return is_vert, is_vt, is_vn, is_f, other


def _read_full(path: str, data: bytes) -> Mesh:
    lines = data.split(b"\n")
    is_vert, is_vt, is_vn, is_f, other = _classify(lines)

    # statements that are not geometry: few, handled one by one
    group_events, material_events = [], []  # (line index, name)
    mtllibs = []
    for i in np.flatnonzero(other).tolist():
        parts = lines[i].split(None, 1)
        tag = parts[0]
        rest = _decode(parts[1]) if len(parts) > 1 else ""
        if tag in (b"g", b"o"):
            group_events.append((i, rest or "default"))
        elif tag == b"usemtl":
            material_events.append((i, rest or "default"))
        elif tag == b"mtllib" and rest:
            mtllibs.append(rest)

    v_lines = np.flatnonzero(is_vert)
    if v_lines.size == 0:
        raise InputError("file has no vertices", path)
    xyz, colors = _vertices(
        [lines[i][1:] for i in v_lines.tolist()], lambda k: int(v_lines[k]) + 1, path
    )

    vt_lines = np.flatnonzero(is_vt)
    values, counts = _parse_floats(
        [lines[i][2:] for i in vt_lines.tolist()],
        lambda k: int(vt_lines[k]) + 1,
        path,
        "texture coordinate",
        (1, 2, 3),
    )
    uvs = _columns(values, counts, 2)
    _check_finite(uvs, lambda k: int(vt_lines[k]) + 1, path, "texture coordinate")

    vn_lines = np.flatnonzero(is_vn)
    values, counts = _parse_floats(
        [lines[i][2:] for i in vn_lines.tolist()],
        lambda k: int(vn_lines[k]) + 1,
        path,
        "normal",
        (3,),
    )
    normals = _columns(values, counts, 3)
    _check_finite(normals, lambda k: int(vn_lines[k]) + 1, path, "normal")

    f_lines = np.flatnonzero(is_f)
    faces, uv_faces, normal_faces = _face_corners(
        path, [lines[i][1:] for i in f_lines.tolist()], f_lines, v_lines, vt_lines, vn_lines
    )

    face_groups, groups = _per_face_names(group_events, f_lines)
    face_materials, materials = _per_face_names(material_events, f_lines)
    return Mesh(
        vertices=xyz,
        faces=faces,
        uvs=uvs if uv_faces is not None else None,
        uv_faces=uv_faces,
        normals=normals if normal_faces is not None else None,
        normal_faces=normal_faces,
        face_groups=face_groups,
        groups=groups,
        face_materials=face_materials,
        materials=materials,
        mtllib=" ".join(mtllibs) if mtllibs else None,
        vertex_colors=colors,
    )


def _per_face_names(events, f_lines):
    """Per-face index (F,) and names (in order of first statement) of g/o or usemtl events."""
    if not events:
        return None, []
    names: list[str] = []
    lookup: dict[str, int] = {}
    event_lines = np.empty(len(events), dtype=np.int64)
    event_ids = np.empty(len(events), dtype=np.int64)
    first_face_line = int(f_lines[0]) if f_lines.size else None
    if first_face_line is not None and first_face_line < events[0][0]:
        names.append("default")  # faces before the first statement
        lookup["default"] = 0
    for k, (line, name) in enumerate(events):
        if name not in lookup:
            lookup[name] = len(names)
            names.append(name)
        event_lines[k] = line
        event_ids[k] = lookup[name]
    which = np.searchsorted(event_lines, f_lines) - 1
    per_face = np.where(which >= 0, event_ids[np.maximum(which, 0)], lookup.get("default", 0))
    return per_face.astype(np.int64), names


def _corner_ok(tok: bytes) -> bool:
    """Whether one face corner has the form v, v/vt, v//vn or v/vt/vn with integer fields."""
    fields = tok.split(b"/")
    if not 1 <= len(fields) <= 3:
        return False
    optional = {1} if len(fields) == 3 else set()  # the vt of v//vn may be empty
    for j, field in enumerate(fields):
        if not field and j in optional:
            continue
        try:
            int(field)
        except ValueError:
            return False
    return True


def _bad_corner(path, contents, f_lines) -> InputError:
    """The error for the first face line whose corners do not parse (slow path)."""
    for k, body in enumerate(contents):
        for tok in body.split():
            if not _corner_ok(tok):
                return InputError(
                    f"face corner {_decode(tok)!r} is not of the form v, v/vt, v//vn or v/vt/vn",
                    path,
                    int(f_lines[k]) + 1,
                )
    return InputError("face lines could not be parsed", path)


class _Corners(NamedTuple):
    """The corners of an OBJ file's faces, as the ``f`` statements give them."""

    path: str
    f_lines: np.ndarray  # 0-based line of every face
    counts: np.ndarray  # corners per face
    corner_face: np.ndarray  # face of every corner


def _corner_indices(path, contents, f_lines, blob, n_corners):
    """Raw (1-based or negative) vertex, uv and normal indices of every corner.

    Returns ``v_raw, vt_raw, vn_raw, has_vt, has_vn``; a corner without a uv (normal) index
    has ``has_vt`` (``has_vn``) False and a placeholder 1.
    """
    if b"/" not in blob:
        v_raw = fromstring(blob, np.int64, n_corners)
        if v_raw is None:
            raise _bad_corner(path, contents, f_lines)
        no = np.zeros(n_corners, dtype=bool)
        return v_raw, v_raw, v_raw, no, no
    arr = np.frombuffer(blob, dtype=np.uint8)
    ws = _WHITESPACE[arr]
    start = ~ws
    start[1:] &= ws[:-1]
    token = np.cumsum(start) - 1
    slash = arr == _SLASH
    n_slash = np.bincount(token[slash], minlength=n_corners)
    if n_slash.size != n_corners or n_slash.max() > 2:
        raise _bad_corner(path, contents, f_lines)
    double = np.zeros(n_corners, dtype=bool)
    double[token[:-1][slash[:-1] & slash[1:]]] = True
    fields = n_slash + 1
    values = fromstring(
        blob.replace(b"//", b"/0/").replace(b"/", b" "), np.int64, int(fields.sum())
    )
    if values is None:
        raise _bad_corner(path, contents, f_lines)
    first = np.cumsum(fields) - fields
    v_raw = values[first]
    has_vt = (fields >= 2) & ~double
    has_vn = fields == 3
    last = values.size - 1
    vt_raw = np.where(has_vt, values[np.minimum(first + 1, last)], 1)
    vn_raw = np.where(has_vn, values[np.minimum(first + 2, last)], 1)
    return v_raw, vt_raw, vn_raw, has_vt, has_vn


def _per_face(corners: _Corners, mask, what):
    """True when every face uses ``what``, False when none does; raise when mixed."""
    n_faces = len(corners.counts)
    n_with = np.bincount(corners.corner_face, weights=mask, minlength=n_faces).astype(np.int64)
    mixed = (n_with > 0) & (n_with < corners.counts)
    if mixed.any():
        k = int(np.argmax(mixed))
        raise InputError(
            f"face mixes corners with and without {what}",
            corners.path,
            int(corners.f_lines[k]) + 1,
        )
    return n_with > 0


def _resolve(corners: _Corners, raw, element_lines, what):
    """0-based indices of the raw (1-based or negative) OBJ indices of every corner."""
    total = element_lines.size
    before = np.searchsorted(element_lines, corners.f_lines)[corners.corner_face]
    idx = np.where(raw > 0, raw - 1, before + raw)
    bad = (raw == 0) | (idx < 0) | (idx >= total)
    if bad.any():
        c = int(np.argmax(bad))
        line = int(corners.f_lines[corners.corner_face[c]]) + 1
        r = int(raw[c])
        if r == 0:
            msg = f"face refers to {what} 0; OBJ indices start at 1"
        elif r < 0:
            msg = f"face refers to {what} {r} but only {before[c]} {_PLURAL[what]} precede it"
        else:
            msg = f"face refers to {what} {r} but the file has {total} {_PLURAL[what]}"
        raise InputError(msg, corners.path, line)
    return idx


def _face_corners(path, contents, f_lines, v_lines, vt_lines, vn_lines):
    """Parse ``f`` statement bodies into faces, uv faces and normal faces (or None)."""
    n_faces = len(contents)
    counts = np.fromiter(map(len, map(bytes.split, contents)), dtype=np.int64, count=n_faces)
    offsets = np.zeros(n_faces + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    short = counts < 3
    if short.any():
        k = int(np.argmax(short))
        raise InputError(
            f"face has {counts[k]} corners; a face needs at least 3", path, int(f_lines[k]) + 1
        )
    n_corners = int(offsets[-1])
    blob = b" ".join(contents)
    corners = _Corners(path, f_lines, counts, np.repeat(np.arange(n_faces, dtype=np.int64), counts))
    v_raw, vt_raw, vn_raw, has_vt, has_vn = _corner_indices(
        path, contents, f_lines, blob, n_corners
    )
    face_vt = _per_face(corners, has_vt, "texture coordinates")
    face_vn = _per_face(corners, has_vn, "normals")
    if face_vt.any() and not face_vt.all():
        k = int(np.argmin(face_vt))
        j = int(np.argmax(face_vt))
        raise InputError(
            f"face has no texture coordinates but the face on line {int(f_lines[j]) + 1} has them",
            path,
            int(f_lines[k]) + 1,
        )
    faces = Polygons(_resolve(corners, v_raw, v_lines, "vertex"), offsets)
    uv_faces = normal_faces = None
    if n_faces and face_vt.all():
        uv_faces = Polygons(_resolve(corners, vt_raw, vt_lines, "texture coordinate"), offsets)
    if n_faces and face_vn.all():
        normal_faces = Polygons(_resolve(corners, vn_raw, vn_lines, "normal"), offsets)
    return faces, uv_faces, normal_faces


# ---------------------------------------------------------------------------- writing
def _rows(tag: str, arr: np.ndarray, fmt: str) -> str:
    n, k = arr.shape
    if n == 0:
        return ""
    return ((tag + (" " + fmt) * k + "\n") * n) % tuple(arr.ravel().tolist())


def _face_heads(mesh: Mesh) -> np.ndarray:
    """(F,) object array: the text that starts every face line, with g/usemtl on changes."""
    n_faces = mesh.n_faces
    heads = np.full(n_faces, "\nf ", dtype=object)
    change = np.zeros(n_faces, dtype=bool)
    per_face = [
        (tag, ids, names)
        for tag, ids, names in (
            ("g", mesh.face_groups, mesh.groups),
            ("usemtl", mesh.face_materials, mesh.materials),
        )
        if ids is not None
    ]
    for _, ids, _ in per_face:
        if n_faces:
            change[0] = True
            change[1:] |= ids[1:] != ids[:-1]
    for f in np.flatnonzero(change).tolist():
        text = "\n"
        for tag, ids, names in per_face:
            if f == 0 or ids[f] != ids[f - 1]:
                text += f"{tag} {names[ids[f]]}\n"
        heads[f] = text + "f "
    return heads


def write_obj(path, mesh: Mesh, precision: int = 6) -> None:
    """Write ``mesh`` as a Wavefront OBJ file, atomically.

    Parameters
    ----------
    path : path-like
    mesh : Mesh
        Faces are written as they are (any size); UVs and normals with their own indices;
        ``g`` / ``usemtl`` statements wherever the face group / material changes; vertex
        colours as ``v x y z r g b``.
    precision : int
        Digits after the decimal point of every coordinate.

    Raises
    ------
    ValueError
        When a face has fewer than 3 corners or a coordinate is not finite.
    """
    if mesh.n_faces and mesh.faces.sizes.min() < 3:
        raise ValueError("OBJ faces need at least 3 corners")
    for name in ("vertices", "uvs", "normals", "vertex_colors"):
        arr = getattr(mesh, name)
        if arr is not None and not np.all(np.isfinite(arr)):
            raise ValueError(f"mesh {name} contain non-finite values")
    fmt = f"%.{int(precision)}f"
    parts = ["# written by stages.mesh\n"]
    if mesh.mtllib:
        parts.append(f"mtllib {mesh.mtllib}\n")
    verts = mesh.vertices
    if mesh.vertex_colors is not None:
        verts = np.hstack([verts, mesh.vertex_colors])
    parts.append(_rows("v", verts, fmt))
    if mesh.uvs is not None:
        parts.append(_rows("vt", mesh.uvs, fmt))
    if mesh.normals is not None:
        parts.append(_rows("vn", mesh.normals, fmt))

    n_corners = mesh.faces.n_corners
    if n_corners:
        columns = [mesh.faces.indices + 1]
        corner = "%d"
        if mesh.uv_faces is not None:
            columns.append(mesh.uv_faces.indices + 1)
            corner += "/%d"
        if mesh.normal_faces is not None:
            columns.append(mesh.normal_faces.indices + 1)
            corner += "/%d" if mesh.uv_faces is not None else "//%d"
        seps = np.full(n_corners, " ", dtype=object)
        seps[mesh.faces.offsets[:-1]] = _face_heads(mesh)
        stride = len(columns) + 1
        args = np.empty(n_corners * stride, dtype=object)
        args[0::stride] = seps
        for j, col in enumerate(columns):
            args[j + 1 :: stride] = col.tolist()
        text = (("%s" + corner) * n_corners) % tuple(args.tolist())
        parts.append(text[1:] + "\n")

    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.writelines(parts)
