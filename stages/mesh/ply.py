"""Stanford PLY reading and writing (ascii, binary little and big endian).

Read: vertex ``x y z`` (any numeric type), optional ``nx ny nz`` normals, ``red green blue``
colours (integers scaled to [0, 1]), per-vertex texture coordinates (``u v``, ``s t``,
``texture_u texture_v`` or ``texture_s texture_t``), face ``vertex_indices`` / ``vertex_index``
lists of any size, an optional per-face ``texcoord`` list (MeshLab style: 2 floats per
corner) and MeshLab's ``comment TextureFile <name>``. Other elements and properties are
skipped.

Binary records are decoded with numpy: scalar-only elements with a structured dtype, elements
with lists by gathering bytes at the record starts. When all records are as long as the first
one (all triangles, all quads) the starts follow directly; otherwise (mixed triangles and quads)
one sequential scan over the list lengths finds them, and the values are gathered vectorised.

Scan meshes in PLY are read here rather than by pymeshlab, which drops NaN vertices silently,
skips ``texcoord`` lists of doubles and keeps texture coordinates in single precision
(:mod:`stages.mesh.meshlab`).
"""

from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass, field

import numpy as np

from stages.errors import InputError
from stages.io import atomic_path

from .obj import fromstring, read_bytes
from .polygons import Mesh, Polygons

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_UV_NAMES = [("u", "v"), ("s", "t"), ("texture_u", "texture_v"), ("texture_s", "texture_t")]
_COLOR_NAMES = [("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue")]


@dataclass
class _Property:
    name: str
    code: str  # numpy type code of a scalar or of a list's items
    count_code: str | None = None  # numpy type code of a list's length; None for a scalar


@dataclass
class _Element:
    name: str
    count: int
    line: int
    props: list[_Property] = field(default_factory=list)


# ---------------------------------------------------------------------------- header
def _parse_header(path: str, data: bytes):
    """Format, elements and the byte offset of the body; also the number of header lines."""
    if not data.startswith(b"ply"):
        raise InputError("not a PLY file (it does not start with 'ply')", path, 1)
    pos = 0
    line_no = 0
    fmt = None
    elements: list[_Element] = []
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise InputError("PLY header has no end_header line", path)
        raw = data[pos:nl]
        pos = nl + 1
        line_no += 1
        words = raw.decode("ascii", errors="replace").split()
        if not words:
            continue
        key = words[0]
        if line_no == 1:
            if words != ["ply"]:
                raise InputError("not a PLY file (first line is not 'ply')", path, 1)
            continue
        if key in ("comment", "obj_info"):
            continue
        if key == "end_header":
            break
        if key == "format":
            if len(words) != 3 or words[1] not in _FORMATS:
                raise InputError(
                    f"unsupported PLY format line {' '.join(words)!r}; expected ascii, "
                    "binary_little_endian or binary_big_endian",
                    path,
                    line_no,
                )
            if words[2] != "1.0":
                raise InputError(f"unsupported PLY version {words[2]}", path, line_no)
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise InputError(
                    f"bad element line {' '.join(words)!r}; expected 'element NAME COUNT'",
                    path,
                    line_no,
                )
            elements.append(_Element(words[1], int(words[2]), line_no))
        elif key == "property":
            if not elements:
                raise InputError("property line before any element line", path, line_no)
            elements[-1].props.append(_parse_property(path, words, line_no))
            names = [p.name for p in elements[-1].props]
            if len(set(names)) != len(names):
                raise InputError(f"duplicate property {names[-1]!r}", path, line_no)
        else:
            raise InputError(f"unknown PLY header line {' '.join(words)!r}", path, line_no)
    if fmt is None:
        raise InputError("PLY header has no format line", path)
    return fmt, elements, pos, line_no


def _parse_property(path: str, words: list[str], line_no: int) -> _Property:
    def code(name):
        if name not in _TYPES:
            raise InputError(f"unknown PLY property type {name!r}", path, line_no)
        return _TYPES[name]

    if len(words) == 3:
        return _Property(words[2], code(words[1]))
    if len(words) == 5 and words[1] == "list":
        count_code = code(words[2])
        if count_code[0] == "f":
            raise InputError(f"list length type {words[2]!r} is not an integer", path, line_no)
        return _Property(words[4], code(words[3]), count_code)
    raise InputError(
        f"bad property line {' '.join(words)!r}; expected 'property TYPE NAME' or "
        "'property list COUNT_TYPE ITEM_TYPE NAME'",
        path,
        line_no,
    )


# ---------------------------------------------------------------------------- binary body
def _gather(buf: np.ndarray, pos: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Values of ``dtype`` stored at byte positions ``pos`` (n,) of ``buf``."""
    size = dtype.itemsize
    raw = buf[pos[:, None] + np.arange(size)]
    return raw.reshape(-1).view(dtype)


def _binary_element(path, data, buf, start, element, order):
    """Decode one element starting at byte ``start`` of ``data`` (``buf`` is its uint8 view).

    Returns the values by property name (a list property as ``(counts, flat values)``) and the
    byte where the element ends.
    """
    n = element.count
    props = element.props
    if all(p.count_code is None for p in props):
        dtype = np.dtype([(p.name, order + p.code) for p in props])
        end = start + n * dtype.itemsize
        if end > buf.size:
            raise InputError(
                f"binary data is truncated: element {element.name!r} needs "
                f"{n * dtype.itemsize} bytes, {max(buf.size - start, 0)} remain",
                path,
            )
        arr = np.frombuffer(buf, dtype=dtype, count=n, offset=start)
        return {p.name: arr[p.name] for p in props}, end
    if n == 0:
        empty = {}
        for p in props:
            if p.count_code is None:
                empty[p.name] = np.zeros(0, dtype=order + p.code)
            else:
                empty[p.name] = (np.zeros(0, np.int64), np.zeros(0, dtype=order + p.code))
        return empty, start

    def walk(starts):
        """End of the record starting at every candidate start (n,); -1 where it overruns."""
        cursor = starts.astype(np.int64)
        ok = np.ones(cursor.size, dtype=bool)
        for p in props:
            if p.count_code is None:
                cursor += np.dtype(p.code).itemsize
                continue
            cdt = np.dtype(order + p.count_code)
            inside = ok & (cursor + cdt.itemsize <= buf.size)
            counts = np.zeros(cursor.size, dtype=np.int64)
            counts[inside] = _gather(buf, cursor[inside], cdt)
            ok = inside & (counts >= 0)
            cursor += cdt.itemsize + counts * np.dtype(p.code).itemsize
        ok &= cursor <= buf.size
        return np.where(ok, cursor, -1)

    # fast path: every record as long as the first one
    first_end = int(walk(np.array([start]))[0])
    if first_end < 0:
        raise InputError(f"binary data is truncated in element {element.name!r}", path)
    size = first_end - start
    starts = start + np.arange(n, dtype=np.int64) * size
    uniform = starts[-1] + size <= buf.size and np.all(walk(starts) == starts + size)
    if not uniform:
        starts = _record_starts(path, element, data, start, n, order)
    cursor = starts.copy()
    out = {}
    for p in props:
        dt = np.dtype(order + p.code)
        if p.count_code is None:
            out[p.name] = _gather(buf, cursor, dt)
            cursor += dt.itemsize
            continue
        cdt = np.dtype(order + p.count_code)
        counts = _gather(buf, cursor, cdt).astype(np.int64)
        cursor += cdt.itemsize
        first = np.cumsum(counts) - counts
        local = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(first, counts)
        pos = np.repeat(cursor, counts) + local * dt.itemsize
        out[p.name] = (counts, _gather(buf, pos, dt))
        cursor += counts * dt.itemsize
    return out, int(cursor[-1])


def _record_starts(path, element, data, start, n, order):
    """Byte starts (n,) of ``n`` variable-length records (lists of varying length).

    A record's start depends on the lengths of all earlier lists, so this is one sequential
    scan; it touches only the list lengths (one integer per list and record) and is used only
    when the records are not all as long as the first one.
    """
    steps = []  # (fixed bytes before the next list, struct of its length or None, item size)
    fixed = 0
    for p in element.props:
        if p.count_code is None:
            fixed += np.dtype(p.code).itemsize
            continue
        steps.append(
            (fixed, struct.Struct(order + _STRUCT[p.count_code]), np.dtype(p.code).itemsize)
        )
        fixed = 0
    tail = fixed
    starts = [0] * n
    pos = start
    size = len(data)
    try:
        if len(steps) == 1 and steps[0][1].size == 1 and not steps[0][1].format.endswith("b"):
            pre, _, item = steps[0]  # the common case: one list with a uchar length
            for r in range(n):
                starts[r] = pos
                pos += pre + 1 + data[pos + pre] * item + tail
        else:
            for r in range(n):
                starts[r] = pos
                for pre, length, item in steps:
                    pos += pre
                    count = length.unpack_from(data, pos)[0]
                    if count < 0:
                        raise InputError(
                            f"record {r} of element {element.name!r} has a negative list length",
                            path,
                        )
                    pos += length.size + count * item
                pos += tail
    except (IndexError, struct.error):
        pos = size + 1
    if pos > size:
        raise InputError(
            f"binary data is truncated: element {element.name!r} needs more than the "
            f"{size - start} bytes that remain",
            path,
        )
    return np.asarray(starts, dtype=np.int64)


# ---------------------------------------------------------------------------- ascii body
def _ascii_element(path, lines, first_line, element, header_lines):
    """Decode one element from ``lines[first_line:first_line + count]``."""
    n = element.count
    chunk = lines[first_line : first_line + n]
    if len(chunk) < n:
        raise InputError(
            f"file ends after {len(chunk)} of {n} {element.name!r} records",
            path,
            header_lines + first_line + len(chunk) + 1,
        )

    def line_of(k):
        return header_lines + first_line + k + 1

    counts = np.fromiter(map(len, map(bytes.split, chunk)), dtype=np.int64, count=n)
    values = fromstring(b" ".join(chunk), np.float64, int(counts.sum()))
    if values is None:
        out = []
        for k, body in enumerate(chunk):
            for tok in body.split():
                try:
                    out.append(float(tok))
                except ValueError:
                    raise InputError(
                        f"{element.name} record has a non-numeric value "
                        f"{tok.decode(errors='replace')!r}",
                        path,
                        line_of(k),
                    ) from None
        values = np.asarray(out, dtype=np.float64)
    ends = np.cumsum(counts)
    cursor = ends - counts
    ok = np.ones(n, dtype=bool)
    padded = np.append(values, 0.0)

    def take(pos):
        nonlocal ok
        ok &= pos < ends
        return padded[np.where(ok, pos, values.size)]

    result = {}
    for p in element.props:
        if p.count_code is None:
            result[p.name] = take(cursor)
            cursor = cursor + 1
            continue
        raw = take(cursor)
        bad_count = ~np.isfinite(raw) | (raw < 0) | (raw != np.floor(raw))
        ok &= ~bad_count
        lengths = np.where(ok, raw, 0).astype(np.int64)
        cursor = cursor + 1
        ok &= cursor + lengths <= ends
        lengths = np.where(ok, lengths, 0)
        first = np.cumsum(lengths) - lengths
        local = np.arange(int(lengths.sum()), dtype=np.int64) - np.repeat(first, lengths)
        result[p.name] = (lengths, values[np.repeat(cursor, lengths) + local])
        cursor = cursor + lengths
    ok &= cursor == ends
    if not ok.all():
        k = int(np.argmin(ok))
        raise InputError(
            f"{element.name} record has {counts[k]} values, which does not match its properties",
            path,
            line_of(k),
        )
    return result, line_of


# ---------------------------------------------------------------------------- reading
def read_ply(path) -> Mesh:
    """Read a PLY mesh (ascii or binary).

    Returns
    -------
    Mesh
        ``vertices`` (V, 3); ``faces``; ``normals`` (V, 3) with ``normal_faces = faces`` when the
        vertices have ``nx ny nz``; ``vertex_colors`` (V, 3) in [0, 1]; ``uvs`` (V, 2) with
        ``uv_faces = faces`` for per-vertex texture coordinates, or, for a face ``texcoord``
        list, the distinct corner UVs (in order of first use) with their own ``uv_faces``;
        ``texture`` from a ``comment TextureFile <name>`` header line (MeshLab's).

    Raises
    ------
    InputError
        For a missing file, a bad header, an unknown property type, truncated or malformed data,
        non-finite coordinates, face indices out of range, or a file without vertices.
    """
    path = os.fspath(path)
    data = read_bytes(path)
    fmt, elements, body, header_lines = _parse_header(path, data)
    order = _FORMATS[fmt]
    wanted = {"vertex", "face"}
    values: dict[str, dict] = {}
    where: dict[str, object] = {}
    if order is None:
        lines = data[body:].replace(b"\r\n", b"\n").split(b"\n")
        if lines and not lines[-1].strip():
            lines.pop()  # the newline ending the last record
        first = 0
        for element in elements:
            if not wanted - set(values):
                break
            result, line_of = _ascii_element(path, lines, first, element, header_lines)
            values.setdefault(element.name, result)
            where.setdefault(element.name, line_of)
            first += element.count
    else:
        buf = np.frombuffer(data, dtype=np.uint8)
        pos = body
        for element in elements:
            if not wanted - set(values):
                break
            result, pos = _binary_element(path, data, buf, pos, element, order)
            values.setdefault(element.name, result)
    mesh = _build_mesh(path, elements, values, where)
    mesh.texture = _texture_file(data[:body])
    return mesh


_TEXTURE_FILE = re.compile(rb"(?m)^comment[ \t]+TextureFile[ \t]+([^\r\n]*?)[ \t]*\r?$")


def _texture_file(header: bytes) -> str | None:
    """The first ``comment TextureFile <name>`` of the header (MeshLab's texture name)."""
    m = _TEXTURE_FILE.search(header)
    return m.group(1).decode("utf-8", errors="replace") if m and m.group(1) else None


def _vertex_arrays(path, elements, vertex, vline):
    """The vertex element's positions, normals, colours (0..1) and uvs (None where absent)."""
    declared = {p.name: p.code for p in next(e for e in elements if e.name == "vertex").props}
    for name in ("x", "y", "z"):
        if name not in vertex:
            raise InputError(f"vertex element has no {name!r} property", path)
        if isinstance(vertex[name], tuple):
            raise InputError(f"vertex property {name!r} is a list", path)

    def scalar(name):
        col = vertex.get(name)
        return None if col is None or isinstance(col, tuple) else col

    def stack(names):
        cols = [scalar(n) for n in names]
        if any(c is None for c in cols):
            return None
        return np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=1)

    def finite(arr, what):
        if arr is None:
            return None
        ok = np.isfinite(arr).all(axis=1)
        if not ok.all():
            k = int(np.argmin(ok))
            raise InputError(
                f"vertex {k} has a non-finite {what} ({arr[k].tolist()})",
                path,
                vline(k) if vline else None,
            )
        return arr

    xyz = finite(stack(("x", "y", "z")), "coordinate")
    normals = finite(stack(("nx", "ny", "nz")), "normal")
    colors = None
    for names in _COLOR_NAMES:
        colors = finite(stack(names), "colour")
        if colors is not None:
            kind = np.dtype(declared[names[0]])
            if kind.kind in "ui":
                colors /= float(np.iinfo(kind).max)
            break
    vertex_uvs = None
    for names in _UV_NAMES:
        vertex_uvs = finite(stack(names), "texture coordinate")
        if vertex_uvs is not None:
            break
    return xyz, normals, colors, vertex_uvs


def _face_polygons(path, face, fline, n_v) -> Polygons:
    """The face element's vertex lists, checked (at least 3 corners, indices in range)."""
    key = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    if key is None or not isinstance(face[key], tuple):
        raise InputError("face element has no 'vertex_indices' list property", path)
    counts, flat = face[key]
    offsets = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    short = counts < 3
    if short.any():
        k = int(np.argmax(short))
        raise InputError(
            f"face {k} has {counts[k]} corners; a face needs at least 3",
            path,
            fline(k) if fline else None,
        )
    idx = np.asarray(flat)
    bad = (idx < 0) | (idx >= n_v)
    if idx.dtype.kind == "f":
        bad |= idx != np.floor(idx)
    if bad.any():
        c = int(np.argmax(bad))
        k = int(np.searchsorted(offsets, c, side="right") - 1)
        value = idx[c]
        if value != np.floor(value):
            msg = f"face {k} has a non-integer vertex index {value:g}"
        else:
            msg = f"face {k} refers to vertex {int(value)} but the file has {n_v} vertices"
        raise InputError(msg, path, fline(k) if fline else None)
    return Polygons(idx.astype(np.int64), offsets)


def _face_uvs(path, texcoord, faces: Polygons, fline):
    """Distinct uvs and uv faces of a face element's ``texcoord`` list (per-corner pairs)."""
    counts, offsets = np.diff(faces.offsets), faces.offsets
    tcounts, tflat = texcoord
    mismatch = tcounts != 2 * counts
    if mismatch.any():
        k = int(np.argmax(mismatch))
        raise InputError(
            f"face {k} has {tcounts[k]} texcoord values for {counts[k]} corners",
            path,
            fline(k) if fline else None,
        )
    corner_uv = np.asarray(tflat, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(corner_uv).all(axis=1)
    if not ok.all():
        k = int(np.searchsorted(offsets, int(np.argmin(ok)), side="right") - 1)
        raise InputError(f"face {k} has a non-finite texcoord", path, fline(k) if fline else None)
    uvs, uv_idx = _distinct_rows(corner_uv)
    return uvs, Polygons(uv_idx, offsets)


def _build_mesh(path, elements, values, where) -> Mesh:
    vertex = values.get("vertex")
    if vertex is None or not next(e for e in elements if e.name == "vertex").count:
        raise InputError("PLY file has no vertices", path)
    xyz, normals, colors, vertex_uvs = _vertex_arrays(path, elements, vertex, where.get("vertex"))
    faces = Polygons.empty()
    uvs = uv_faces = None
    face = values.get("face")
    if face is not None:
        fline = where.get("face")
        faces = _face_polygons(path, face, fline, xyz.shape[0])
        texcoord = face.get("texcoord")
        if isinstance(texcoord, tuple):
            uvs, uv_faces = _face_uvs(path, texcoord, faces, fline)
    if uvs is None and vertex_uvs is not None:
        uvs, uv_faces = vertex_uvs, faces
    return Mesh(
        vertices=xyz,
        faces=faces,
        uvs=uvs,
        uv_faces=uv_faces,
        normals=normals,
        normal_faces=faces if normals is not None else None,
        vertex_colors=colors,
    )


def _distinct_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of (n, 2) ``rows`` in order of first occurrence, and every row's index."""
    n = rows.shape[0]
    if n == 0:
        return rows.copy(), np.zeros(0, dtype=np.int64)
    order = np.lexsort((rows[:, 1], rows[:, 0]))  # stable: equal rows keep file order
    ordered = rows[order]
    new = np.ones(n, dtype=bool)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    group = np.cumsum(new) - 1
    first = order[new]  # first occurrence of every distinct row
    by_first = np.argsort(first, kind="stable")
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    index = np.empty(n, dtype=np.int64)
    index[order] = rank[group]
    return rows[first[by_first]], index


# ---------------------------------------------------------------------------- writing
def _count_code(max_count: int) -> str:
    return "u1" if max_count <= 255 else "i4"


_TYPE_NAMES = {"u1": "uchar", "i4": "int", "f4": "float", "f8": "double"}


def _columns(mesh: Mesh):
    """What to write: vertex columns and face columns, each ('scalar'|'list', ...)."""
    n_v = mesh.n_vertices
    per_vertex_normals = (
        mesh.normals is not None and len(mesh.normals) == n_v and mesh.normal_faces == mesh.faces
    )
    per_vertex_uvs = mesh.uvs is not None and len(mesh.uvs) == n_v and mesh.uv_faces == mesh.faces
    vcols = [("x", "f8", mesh.vertices[:, 0]), ("y", "f8", mesh.vertices[:, 1])]
    vcols.append(("z", "f8", mesh.vertices[:, 2]))
    if per_vertex_normals:
        for j, name in enumerate(("nx", "ny", "nz")):
            vcols.append((name, "f8", mesh.normals[:, j]))
    if mesh.vertex_colors is not None:
        rgb = np.clip(np.round(mesh.vertex_colors * 255.0), 0, 255).astype(np.uint8)
        for j, name in enumerate(("red", "green", "blue")):
            vcols.append((name, "u1", rgb[:, j]))
    if per_vertex_uvs:
        # MeshLab reads texture_u/v as double (s/t only as float); Blender reads both
        vcols.append(("texture_u", "f8", mesh.uvs[:, 0]))
        vcols.append(("texture_v", "f8", mesh.uvs[:, 1]))
    sizes = mesh.faces.sizes
    max_size = int(sizes.max()) if sizes.size else 0
    fcols = [("vertex_indices", _count_code(max_size), "i4", sizes, mesh.faces.indices)]
    if mesh.uvs is not None and not per_vertex_uvs:
        corner_uv = mesh.uvs[mesh.uv_faces.indices].reshape(-1)
        # MeshLab reads a float texcoord list on triangle meshes only and refuses the whole file
        # when such a list comes with polygons; as double it skips the list and still loads
        triangles = sizes.size > 0 and max_size == 3 and int(sizes.min()) == 3
        code = "f4" if triangles else "f8"
        fcols.append(("texcoord", _count_code(2 * max_size), code, 2 * sizes, corner_uv))
    return vcols, fcols


def _pack(columns, n: int, order: str) -> bytes:
    """Binary records of ``n`` rows: scalars ``(name, code, (n,))`` and lists
    ``(name, count_code, code, counts (n,), flat values)``, in column order."""
    if all(len(c) == 3 for c in columns):
        dtype = np.dtype([(c[0], order + c[1]) for c in columns])
        arr = np.empty(n, dtype=dtype)
        for name, _, col in columns:
            arr[name] = col
        return arr.tobytes()
    sizes = np.zeros(n, dtype=np.int64)
    for c in columns:
        if len(c) == 3:
            sizes += np.dtype(c[1]).itemsize
        else:
            sizes += np.dtype(c[1]).itemsize + c[3] * np.dtype(c[2]).itemsize
    cursor = np.cumsum(sizes) - sizes
    buf = np.zeros(int(sizes.sum()), dtype=np.uint8)

    def put(pos, values, code):
        dt = np.dtype(order + code)
        raw = np.ascontiguousarray(values, dtype=dt).view(np.uint8).reshape(-1, dt.itemsize)
        buf[pos[:, None] + np.arange(dt.itemsize)] = raw

    for c in columns:
        if len(c) == 3:
            put(cursor, c[2], c[1])
            cursor = cursor + np.dtype(c[1]).itemsize
            continue
        _, count_code, code, counts, flat = c
        put(cursor, counts, count_code)
        cursor = cursor + np.dtype(count_code).itemsize
        first = np.cumsum(counts) - counts
        local = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(first, counts)
        put(np.repeat(cursor, counts) + local * np.dtype(code).itemsize, flat, code)
        cursor = cursor + counts * np.dtype(code).itemsize
    return buf.tobytes()


def _ascii_rows(columns, n: int) -> str:
    """Ascii records of ``n`` rows, one per line (columns as in :func:`_pack`)."""
    if n == 0:
        return ""
    lengths = np.zeros(n, dtype=np.int64)
    for c in columns:
        lengths += 1 if len(c) == 3 else 1 + c[3]
    ends = np.cumsum(lengths)
    cursor = ends - lengths
    tokens = np.empty(int(ends[-1]), dtype=object)
    fmts = np.empty(int(ends[-1]), dtype=object)

    def put(pos, values, code):
        tokens[pos] = np.asarray(values).tolist()
        fmts[pos] = "%r" if code[0] == "f" else "%d"

    for c in columns:
        if len(c) == 3:
            put(cursor, c[2], c[1])
            cursor = cursor + 1
            continue
        _, count_code, code, counts, flat = c
        put(cursor, counts, count_code)
        cursor = cursor + 1
        first = np.cumsum(counts) - counts
        local = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(first, counts)
        put(np.repeat(cursor, counts) + local, flat, code)
        cursor = cursor + counts
    seps = np.full(tokens.size, " ", dtype=object)
    seps[ends - 1] = "\n"
    return "".join((fmts + seps).tolist()) % tuple(tokens.tolist())


def write_ply(path, mesh: Mesh, binary: bool = True) -> None:
    """Write ``mesh`` as a PLY file, atomically.

    Vertex positions, per-vertex normals and per-vertex UVs (``texture_u texture_v``) are written
    as doubles (lossless), colours as uchar ``red green blue`` (quantised to 1/255), faces as
    ``vertex_indices`` lists. UVs with their own index (``uv_faces`` differs from ``faces``)
    become a MeshLab-style per-face ``texcoord`` list: float when every face is a triangle
    (what MeshLab reads), double otherwise (MeshLab refuses wedge UVs on polygons, and skips a
    double list instead of refusing the file). ``texture`` becomes a ``comment TextureFile``
    line. Normals with their own index, groups and materials cannot be stored in PLY and are
    dropped.

    Parameters
    ----------
    path : path-like
    mesh : Mesh
    binary : bool
        ``binary_little_endian`` when True, ``ascii`` otherwise.
    """
    for name in ("vertices", "uvs", "normals", "vertex_colors"):
        arr = getattr(mesh, name)
        if arr is not None and not np.all(np.isfinite(arr)):
            raise ValueError(f"mesh {name} contain non-finite values")
    vcols, fcols = _columns(mesh)
    head = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    head.append("comment written by stages.mesh")
    if mesh.texture:
        head.append(f"comment TextureFile {mesh.texture}")
    head.append(f"element vertex {mesh.n_vertices}")
    head += [f"property {_TYPE_NAMES[code]} {name}" for name, code, _ in vcols]
    head.append(f"element face {mesh.n_faces}")
    for name, count_code, code, _, _ in fcols:
        head.append(f"property list {_TYPE_NAMES[count_code]} {_TYPE_NAMES[code]} {name}")
    head.append("end_header")
    header = ("\n".join(head) + "\n").encode("ascii")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header)
            if binary:
                fh.write(_pack(vcols, mesh.n_vertices, "<"))
                fh.write(_pack(fcols, mesh.n_faces, "<"))
            else:
                fh.write(_ascii_rows(vcols, mesh.n_vertices).encode("ascii"))
                fh.write(_ascii_rows(fcols, mesh.n_faces).encode("ascii"))
