"""Tests of stages.mesh: polygons, OBJ / PLY input and output, topology."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from stages.errors import InputError
from stages.mesh import (
    Mesh,
    Polygons,
    boundary_edges,
    boundary_loops,
    edges,
    read_mesh,
    read_obj,
    read_ply,
    vertex_adjacency,
    write_mesh,
    write_obj,
    write_ply,
)


# ---------------------------------------------------------------------------- fixtures
def mixed_mesh(uvs=True, normals=True, groups=True, materials=True, colors=False) -> Mesh:
    """Triangles, a quad and a pentagon; UVs with their own index and seams; dyadic values."""
    vertices = np.array(
        [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [2.0, 0.5, 0.25],
            [2.5, 1.5, -0.125],
            [1.5, 2.0, 0.5],
            [0.5, 2.5, 0.75],
        ]
    )
    faces = Polygons.from_list([[0, 1, 2], [0, 2, 3], [1, 4, 5, 2], [2, 5, 6, 7, 3]])
    kw = {}
    if uvs:
        # 11 uvs for 8 vertices: corners of vertex 2 and 3 are split by a seam; the uvs are
        # listed in order of first use, as a PLY texcoord list reads back
        kw["uvs"] = np.arange(22, dtype=np.float64).reshape(11, 2) / 32.0
        kw["uv_faces"] = Polygons.from_list([[0, 1, 2], [0, 2, 3], [1, 4, 5, 6], [7, 5, 8, 9, 10]])
    if normals:
        kw["normals"] = np.array([[0.0, 0.0, 1.0], [0.0, 0.5, 0.75], [1.0, 0.0, 0.0]])
        kw["normal_faces"] = Polygons.from_list(
            [[0, 0, 0], [0, 0, 1], [1, 2, 2, 1], [0, 1, 2, 1, 0]]
        )
    if groups:
        kw["face_groups"] = np.array([0, 0, 1, 0])  # non-contiguous: g must be re-emitted
        kw["groups"] = ["head", "eyes"]
    if materials:
        kw["face_materials"] = np.array([0, 1, 1, 0])
        kw["materials"] = ["skin", "iris"]
        kw["mtllib"] = "face.mtl"
    if colors:
        kw["vertex_colors"] = np.arange(24, dtype=np.float64).reshape(8, 3) / 32.0
    return Mesh(vertices=vertices, faces=faces, **kw)


def assert_same_mesh(a: Mesh, b: Mesh, exact: bool = True) -> None:
    check = np.testing.assert_array_equal if exact else np.testing.assert_allclose
    check(a.vertices, b.vertices)
    assert a.faces == b.faces
    for name in ("uvs", "normals", "vertex_colors"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            check(x, y)
    for name in ("uv_faces", "normal_faces"):
        assert getattr(a, name) == getattr(b, name), name
    for ids, names in (("face_groups", "groups"), ("face_materials", "materials")):
        x, y = getattr(a, ids), getattr(b, ids)
        assert (x is None) == (y is None), ids
        if x is not None:
            np.testing.assert_array_equal(x, y)
            assert getattr(a, names) == getattr(b, names)
    assert a.mtllib == b.mtllib


def ply_colors(n: int) -> np.ndarray:
    """(n, 3) colours that survive PLY's uchar quantisation exactly."""
    return (np.arange(3 * n, dtype=np.float64).reshape(n, 3) * 10.0 % 256) / 255.0


def grid(n: int, hole: tuple[int, int] | None = None) -> Polygons:
    """Quads of an n x n grid of cells, without the cells ``hole[0]:hole[1]`` in both axes."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = np.ones((n, n), dtype=bool)
    if hole is not None:
        lo, hi = hole
        keep[lo:hi, lo:hi] = False
    i, j = i[keep], j[keep]

    def v(a, b):
        return a * (n + 1) + b

    return Polygons.from_array(np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], 1))


CUBE_QUADS = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
)


# ---------------------------------------------------------------------------- Polygons
def test_polygons_basics():
    p = Polygons.from_list([[0, 1, 2], [2, 1, 3, 4], [4, 5, 6, 7, 8]])
    assert len(p) == 3
    np.testing.assert_array_equal(p.sizes, [3, 4, 5])
    np.testing.assert_array_equal(p.offsets, [0, 3, 7, 12])
    np.testing.assert_array_equal(p[1], [2, 1, 3, 4])
    np.testing.assert_array_equal(p[-1], [4, 5, 6, 7, 8])
    assert [f.tolist() for f in p] == [[0, 1, 2], [2, 1, 3, 4], [4, 5, 6, 7, 8]]
    np.testing.assert_array_equal(p.corner_faces(), [0] * 3 + [1] * 4 + [2] * 5)
    assert p[[2, 0]] == Polygons.from_list([[4, 5, 6, 7, 8], [0, 1, 2]])
    assert p == p.copy()
    assert p != Polygons.from_list([[0, 1, 2], [2, 1, 3, 4], [4, 5, 6, 7, 9]])
    assert p.indices.dtype == np.int64 and p.offsets.dtype == np.int64
    with pytest.raises(ValueError, match="different sizes"):
        p.to_array()
    with pytest.raises(IndexError):
        p[3]


def test_polygons_array_round_trip():
    arr = np.array([[0, 1, 2, 3], [3, 2, 4, 5]])
    p = Polygons.from_array(arr)
    np.testing.assert_array_equal(p.to_array(), arr)
    np.testing.assert_array_equal(p.sizes, [4, 4])


@pytest.mark.parametrize(
    "indices, offsets, match",
    [
        ([0, 1, 2], [1, 3], "offsets\\[0\\]"),
        ([0, 1, 2], [0, 2], "offsets\\[-1\\]"),
        ([0, 1, 2, 3], [0, 3, 2, 4], "non-decreasing"),
        ([0, -1, 2], [0, 3], ">= 0"),
        ([0, 1, 2], [], "at least one"),
        ([[0, 1, 2]], [0, 3], "1-D"),
        ([0.5, 1, 2], [0, 3], "integers"),
    ],
)
def test_polygons_validation(indices, offsets, match):
    with pytest.raises(ValueError, match=match):
        Polygons(indices, offsets)


def test_triangulate_pentagon():
    p = Polygons.from_list([[10, 11, 12, 13, 14]])
    tris = p.triangulate()
    assert tris.dtype == np.int64
    np.testing.assert_array_equal(tris, [[10, 11, 12], [10, 12, 13], [10, 13, 14]])
    np.testing.assert_array_equal(p.triangle_faces(), [0, 0, 0])


def test_triangulate_mixed_keeps_face_order():
    p = Polygons.from_list([[0, 1, 2, 3], [4, 5, 6], [7, 8, 9, 10, 11]])
    np.testing.assert_array_equal(
        p.triangulate(),
        [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]],
    )
    np.testing.assert_array_equal(p.triangle_faces(), [0, 0, 1, 2, 2, 2])
    mesh = Mesh(vertices=np.zeros((12, 3)), faces=p)
    np.testing.assert_array_equal(mesh.triangles(), p.triangulate())


def test_mesh_defaults_and_validation():
    m = Mesh(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]))
    assert m.n_vertices == 3 and m.n_faces == 1
    assert isinstance(m.faces, Polygons)
    assert m.uvs is None and m.groups == [] and m.materials == []
    with pytest.raises(ValueError, match="vertex 3"):
        Mesh(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="same face sizes"):
        Mesh(
            vertices=np.zeros((4, 3)),
            faces=Polygons.from_list([[0, 1, 2, 3]]),
            uvs=np.zeros((3, 2)),
            uv_faces=Polygons.from_list([[0, 1, 2]]),
        )
    # per-vertex uvs default to the vertex faces
    m = Mesh(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]), uvs=np.zeros((3, 2)))
    assert m.uv_faces == m.faces


# ---------------------------------------------------------------------------- OBJ
@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"normals": False},
        {"uvs": False},
        {"uvs": False, "normals": False, "groups": False, "materials": False},
        {"colors": True},
    ],
    ids=["full", "v/vt", "v//vn", "plain", "colours"],
)
def test_obj_round_trip(tmp_path, kw):
    mesh = mixed_mesh(**kw)
    path = tmp_path / "mixed.obj"
    write_obj(path, mesh)
    back = read_obj(path)
    assert_same_mesh(mesh, back)
    assert back.n_faces == 4 and back.faces.sizes.tolist() == [3, 3, 4, 5]
    if mesh.uvs is not None:
        assert back.uvs.shape[0] == 11 != back.n_vertices


def test_obj_written_statements(tmp_path):
    path = tmp_path / "m.obj"
    write_obj(path, mixed_mesh())
    text = path.read_text()
    lines = text.splitlines()
    assert "mtllib face.mtl" in lines
    f_lines = [ln for ln in lines if ln.startswith("f ")]
    assert f_lines[0] == "f 1/1/1 2/2/1 3/3/1"
    assert f_lines[3] == "f 3/8/1 6/6/2 7/9/3 8/10/2 4/11/1"
    assert lines.count("g head") == 2 and lines.count("g eyes") == 1
    assert lines.count("usemtl skin") == 2 and lines.count("usemtl iris") == 1
    assert not any(ln == "" for ln in lines)


def test_obj_precision(tmp_path):
    mesh = Mesh(vertices=np.array([[1 / 3, 0.0, 0.0], [0, 1, 0], [0, 0, 1]]), faces=[[0, 1, 2]])
    path = tmp_path / "p.obj"
    write_obj(path, mesh, precision=3)
    assert "v 0.333 0.000 0.000" in path.read_text()
    assert read_obj(path).vertices[0, 0] == 0.333


def test_obj_relative_indices(tmp_path):
    absolute = tmp_path / "abs.obj"
    relative = tmp_path / "rel.obj"
    head = "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
    absolute.write_text(head + "f 1/1 2/2 3/3\nv 0 1 0\nvt 0 1\nf 1/1 3/3 4/4\n")
    relative.write_text(head + "f -3/-3 -2/-2 -1/-1\nv 0 1 0\nvt 0 1\nf -4/-4 -2/-2 -1/-1\n")
    a, r = read_obj(absolute), read_obj(relative)
    assert a.faces == r.faces == Polygons.from_list([[0, 1, 2], [0, 2, 3]])
    assert a.uv_faces == r.uv_faces
    np.testing.assert_array_equal(a.uvs, r.uvs)


def test_obj_tolerant_syntax(tmp_path):
    path = tmp_path / "t.obj"
    path.write_bytes(
        b"# comment\r\n\r\no thing\r\n  v 0 0 0 1\r\nv\t1 0 0\r\nv 0 1 0\r\nvt 0.5\r\n"
        b"s off\r\nvp 0.1\r\nf 1/1 2/1 3/1\r\nl 1 2\r\n"
    )
    m = read_obj(path)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(m.uvs, [[0.5, 0.0]])
    assert m.groups == ["thing"] and m.face_groups.tolist() == [0]
    assert m.face_materials is None and m.materials == []


def test_obj_faces_before_first_group_are_default(tmp_path):
    path = tmp_path / "g.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\ng top\nusemtl red\nf 1 3 2\n")
    m = read_obj(path)
    assert m.groups == ["default", "top"] and m.face_groups.tolist() == [0, 1]
    assert m.materials == ["default", "red"] and m.face_materials.tolist() == [0, 1]


def test_obj_vertices_only_matches_full(tmp_path):
    mesh = mixed_mesh(colors=True)
    path = tmp_path / "m.obj"
    write_obj(path, mesh)
    fast = read_obj(path, vertices_only=True)
    np.testing.assert_array_equal(fast.vertices, mesh.vertices)
    np.testing.assert_array_equal(fast.vertex_colors, mesh.vertex_colors)
    assert fast.n_faces == 0


def _obj_cases():
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    uv3 = "vt 0 0\nvt 1 0\nvt 0 1\n"
    return [
        (
            "out-of-range",
            tri + "f 1 2 4\n",
            4,
            "face refers to vertex 4 but the file has 3 vertices",
        ),
        ("zero index", tri + "f 1 2 0\n", 4, "vertex 0"),
        ("relative too far", tri + "f -1 -2 -4\n", 4, "vertex -4 but only 3 vertices precede"),
        ("too few numbers", "v 0 0 0\nv 0 0\n", 2, "vertex line has 2 numbers"),
        ("too many numbers", "v 0 0 0 0 0\n", 1, "vertex line has 5 numbers"),
        ("non-numeric", "# c\n\nv 0 a 0\n", 3, "non-numeric value 'a'"),
        ("nan", tri + "v nan 0 0\n", 4, "non-finite"),
        ("inf", "v 0 0 0\nv 0 inf 0\n", 2, "non-finite"),
        ("two-corner face", tri + "f 1 2\n", 4, "face has 2 corners"),
        ("mixed uv in face", tri + uv3 + "f 1/1 2 3/3\n", 7, "mixes corners"),
        ("uv on some faces", tri + uv3 + "f 1/1 2/2 3/3\nf 1 2 3\n", 8, "no texture coordinates"),
        ("uv out of range", tri + "vt 0 0\nf 1/1 2/5 3/1\n", 5, "texture coordinate 5"),
        ("normal missing", tri + "f 1//1 2//1 3//1\n", 4, "normal 1 but the file has 0"),
        ("bad corner", tri + "f 1/x 2 3\n", 4, "'1/x' is not of the form"),
        ("four-field corner", tri + "f 1/1/1/1 2 3\n", 4, "is not of the form"),
        ("bad vt", tri + "vt 0 zz\n", 4, "texture coordinate line has a non-numeric"),
        ("short vn", tri + "vn 0 1\n", 4, "normal line has 2 numbers"),
        ("crlf", "v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 9\r\n", 4, "vertex 9"),
        ("indented", tri + "   f 1 2 7\n", 4, "vertex 7"),
        # a file cut in the middle of a number parses; only the missing line end shows it
        ("cut in a face", tri + uv3 + "f 1/1 2/2 3/3\nf 3/3 2/2 1/", 8, "ends inside a record"),
        ("cut in a vertex", tri + "v 0.5 0.2", 4, "ends inside a record"),
    ]


@pytest.mark.parametrize(
    "text, line, message", [c[1:] for c in _obj_cases()], ids=[c[0] for c in _obj_cases()]
)
def test_obj_malformed(tmp_path, text, line, message):
    path = tmp_path / "broken.obj"
    path.write_bytes(text.encode())
    with pytest.raises(InputError) as info:
        read_obj(path)
    msg = str(info.value)
    assert f"broken.obj:{line}: " in msg
    assert message in msg
    assert info.value.line == line


@pytest.mark.parametrize(
    "text, line, message",
    [
        ("v 0 0 0\nv 1 x 0\n", 2, "non-numeric"),
        ("vt 0 0\nv 0 0\n", 2, "2 numbers"),
        ("v 0 nan 1\n", 1, "non-finite"),
    ],
)
def test_obj_vertices_only_malformed(tmp_path, text, line, message):
    path = tmp_path / "fast.obj"
    path.write_text(text)
    with pytest.raises(InputError, match=f"fast.obj:{line}: .*{message}"):
        read_obj(path, vertices_only=True)


@pytest.mark.parametrize("vertices_only", [False, True])
def test_obj_without_vertices(tmp_path, vertices_only):
    path = tmp_path / "empty.obj"
    path.write_text("# nothing\nvt 0 0\n")
    with pytest.raises(InputError, match="empty.obj: file has no vertices"):
        read_obj(path, vertices_only=vertices_only)


def test_missing_file(tmp_path):
    for reader in (read_obj, read_ply, read_mesh):
        path = tmp_path / "nope.obj"
        with pytest.raises(InputError, match="nope.obj: file does not exist"):
            reader(path)


def test_write_obj_refuses_bad_meshes(tmp_path):
    bad = Mesh(vertices=np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), faces=[[0, 1, 2]])
    with pytest.raises(ValueError, match="non-finite"):
        write_obj(tmp_path / "bad.obj", bad)
    assert not (tmp_path / "bad.obj").exists()
    assert os.listdir(tmp_path) == []  # no partial file left behind
    line = Mesh(vertices=np.zeros((2, 3)), faces=Polygons([0, 1], [0, 2]))
    with pytest.raises(ValueError, match="at least 3"):
        write_obj(tmp_path / "line.obj", line)


# ---------------------------------------------------------------------------- PLY
@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_ply_round_trip_vertex_attributes(tmp_path, binary):
    base = mixed_mesh(uvs=False, normals=False, groups=False, materials=False)
    rng = np.random.default_rng(0)
    mesh = Mesh(
        vertices=rng.normal(size=(8, 3)),  # not dyadic: doubles must survive exactly
        faces=base.faces,
        uvs=rng.random((8, 2)),
        normals=rng.normal(size=(8, 3)),
        vertex_colors=ply_colors(8),
    )
    path = tmp_path / "m.ply"
    write_ply(path, mesh, binary=binary)
    assert (b"binary_little_endian" in path.read_bytes()[:100]) == binary
    back = read_ply(path)
    assert_same_mesh(mesh, back)
    assert back.uv_faces == back.faces and back.normal_faces == back.faces


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
@pytest.mark.parametrize("uniform", [True, False], ids=["quads", "mixed"])
def test_ply_round_trip_seam_uvs(tmp_path, binary, uniform):
    mesh = mixed_mesh(normals=False, groups=False, materials=False)
    mesh.vertex_colors = ply_colors(8)
    if uniform:
        keep = mesh.faces.sizes == 3
        mesh = Mesh(
            vertices=mesh.vertices,
            faces=mesh.faces[keep],
            uvs=mesh.uvs,
            uv_faces=mesh.uv_faces[keep],
            vertex_colors=mesh.vertex_colors,
        )
    path = tmp_path / "seams.ply"
    write_ply(path, mesh, binary=binary)
    # MeshLab reads float wedge uvs on triangles only; polygons get double (MeshLab skips them)
    kind = b"float" if uniform else b"double"
    assert b"property list uchar " + kind + b" texcoord\n" in path.read_bytes()
    back = read_ply(path)
    assert back.faces == mesh.faces
    np.testing.assert_array_equal(back.vertices, mesh.vertices)
    np.testing.assert_array_equal(back.vertex_colors, mesh.vertex_colors)
    # per-corner texcoord comes back as distinct uvs in order of first use
    np.testing.assert_array_equal(back.uvs[back.uv_faces.indices], mesh.uvs[mesh.uv_faces.indices])
    used = np.unique(mesh.uv_faces.indices)
    assert back.uvs.shape[0] == used.size
    if not uniform:
        assert_same_mesh(mesh, back)  # the fixture lists uvs in order of first use


def _big_endian_ply(faces: list[list[int]], vertices: np.ndarray, texcoord=False) -> bytes:
    head = [
        "ply",
        "format binary_big_endian 1.0",
        "comment hand made",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        f"element face {len(faces)}",
        "property uchar flags",
        "property list uchar uint vertex_index",
    ]
    if texcoord:
        head.append("property list int float texcoord")
    head += ["element edge 1", "property int vertex1", "property int vertex2", "end_header"]
    vdt = np.dtype([("p", ">f4", 3), ("c", "u1", 3)])
    v = np.zeros(len(vertices), dtype=vdt)
    v["p"] = vertices
    v["c"] = [[255, 0, 51]] * len(vertices)
    body = v.tobytes()
    for k, f in enumerate(faces):
        body += np.array([7, len(f)], ">u1").tobytes() + np.array(f, ">u4").tobytes()
        if texcoord:
            uv = (np.arange(2 * len(f)) / 4 + k).astype(">f4")
            body += np.array([2 * len(f)], ">i4").tobytes() + uv.tobytes()
    body += np.array([0, 1], ">i4").tobytes()
    return ("\n".join(head) + "\n").encode() + body


@pytest.mark.parametrize("texcoord", [False, True])
def test_ply_big_endian_mixed_faces(tmp_path, texcoord):
    vertices = np.arange(18, dtype=np.float32).reshape(6, 3) / 2
    faces = [[0, 1, 2], [1, 3, 4, 2], [2, 4, 5], [0, 2, 5, 4, 3]]
    path = tmp_path / "be.ply"
    path.write_bytes(_big_endian_ply(faces, vertices, texcoord))
    m = read_ply(path)
    np.testing.assert_array_equal(m.vertices, vertices)
    assert m.faces == Polygons.from_list(faces)
    np.testing.assert_allclose(m.vertex_colors, [[1.0, 0.0, 0.2]] * 6)
    if texcoord:
        expected = np.concatenate([np.arange(2 * len(f)) / 4 + k for k, f in enumerate(faces)])
        np.testing.assert_array_equal(m.uvs[m.uv_faces.indices].ravel(), expected)
    else:
        assert m.uvs is None


def test_ply_ascii_reader_details(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nobj_info made by hand\nelement vertex 4\n"
        "property double x\nproperty double y\nproperty double z\n"
        "property float texture_u\nproperty float texture_v\n"
        "element face 2\nproperty uchar flags\nproperty list int int vertex_indices\n"
        "end_header\n"
        "0 0 0 0 0\n1 0 0 1 0\n1 1 0 1 1\n0 1 0 0 1\n"
        "7 3 0 1 2\n7 4 0 1 2 3\n"
    )
    m = read_ply(path)
    assert m.faces == Polygons.from_list([[0, 1, 2], [0, 1, 2, 3]])
    np.testing.assert_array_equal(m.uvs, [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert m.uv_faces == m.faces


PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
PLY_HEAD += "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
PLY_VERTS = "0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize(
    "text, line, message",
    [
        ("plx\nformat ascii 1.0\n", 1, "not a PLY file"),
        ("ply\nformat ascii 2.0\nend_header\n", 2, "unsupported PLY version"),
        ("ply\nformat utf8 1.0\nend_header\n", 2, "unsupported PLY format"),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\nend_header\n",
            4,
            "unknown PLY property type 'flot'",
        ),
        ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", 3, "before any element"),
        ("ply\nformat ascii 1.0\nelement vertex x\nend_header\n", 3, "bad element line"),
        ("ply\nformat ascii 1.0\nelemnt vertex 1\nend_header\n", 3, "unknown PLY header line"),
        (PLY_HEAD + "0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", 11, "non-finite coordinate"),
        (PLY_HEAD + PLY_VERTS + "3 0 1 3\n", 13, "refers to vertex 3 but the file has 3 vertices"),
        (PLY_HEAD + PLY_VERTS + "3 0 1 2 4\n", 13, "does not match its properties"),
        (PLY_HEAD + PLY_VERTS + "2 0 1\n", 13, "2 corners"),
        (PLY_HEAD + "0 0 0\n1 0 0\n0 x 0\n3 0 1 2\n", 12, "non-numeric value 'x'"),
        (PLY_HEAD + PLY_VERTS, 13, "file ends after 0 of 1 'face' records"),
    ],
    ids=[
        "magic",
        "version",
        "format",
        "type",
        "orphan property",
        "count",
        "keyword",
        "nan",
        "index",
        "extra values",
        "short face",
        "non-numeric",
        "missing records",
    ],
)
def test_ply_malformed(tmp_path, text, line, message):
    path = tmp_path / "broken.ply"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        read_ply(path)
    msg = str(info.value)
    assert f"broken.ply:{line}: " in msg
    assert message in msg


def test_ply_header_without_end(tmp_path):
    path = tmp_path / "h.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 1\n")
    with pytest.raises(InputError, match="h.ply: PLY header has no end_header"):
        read_ply(path)


@pytest.mark.parametrize("uniform", [True, False])
@pytest.mark.parametrize("cut", [1, 9, 40])
def test_ply_truncated_binary(tmp_path, uniform, cut):
    mesh = mixed_mesh(normals=False, groups=False, materials=False)
    if uniform:
        mesh = Mesh(vertices=mesh.vertices, faces=mesh.faces[mesh.faces.sizes == 3])
    path = tmp_path / "cut.ply"
    write_ply(path, mesh)
    path.write_bytes(path.read_bytes()[:-cut])
    with pytest.raises(InputError, match="cut.ply: binary data is truncated"):
        read_ply(path)


def test_ply_binary_nan(tmp_path):
    mesh = Mesh(vertices=np.eye(3), faces=[[0, 1, 2]])
    path = tmp_path / "nan.ply"
    write_ply(path, mesh)
    data = bytearray(path.read_bytes())
    body = data.index(b"end_header\n") + len(b"end_header\n")
    data[body + 8 : body + 16] = np.array([np.nan]).tobytes()  # y of vertex 0
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="nan.ply: vertex 0 has a non-finite coordinate"):
        read_ply(path)


def test_ply_without_vertices(tmp_path):
    path = tmp_path / "none.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nend_header\n")
    with pytest.raises(InputError, match="none.ply: PLY file has no vertices"):
        read_ply(path)


# ---------------------------------------------------------------------------- dispatch
def test_read_write_mesh_dispatch(tmp_path):
    mesh = mixed_mesh(normals=False, groups=False, materials=False)
    for name in ("a.OBJ", "b.Ply"):
        path = tmp_path / name
        write_mesh(path, mesh)
        back = read_mesh(path)
        assert back.faces == mesh.faces
        np.testing.assert_array_equal(back.vertices, mesh.vertices)
    assert (tmp_path / "a.OBJ").read_bytes().startswith(b"#")
    assert (tmp_path / "b.Ply").read_bytes().startswith(b"ply\nformat binary_little_endian")
    with pytest.raises(InputError, match="c.stl: unsupported mesh file extension '.stl'"):
        read_mesh(tmp_path / "c.stl")
    with pytest.raises(InputError, match="c.stl"):
        write_mesh(tmp_path / "c.stl", mesh)


# ---------------------------------------------------------------------------- topology
def test_edges_cube():
    e = edges(Polygons.from_array(CUBE_QUADS))
    assert e.shape == (12, 2) and e.dtype == np.int64
    assert np.all(e[:, 0] < e[:, 1])
    assert np.array_equal(e, np.unique(e, axis=0))  # sorted lexicographically
    np.testing.assert_array_equal(edges(CUBE_QUADS), e)  # plain (F, k) arrays work too


def test_edges_two_triangles():
    e = edges(np.array([[0, 1, 2], [2, 1, 3]]))
    np.testing.assert_array_equal(e, [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]])


def test_edges_mixed_polygons():
    e = edges(Polygons.from_list([[0, 1, 2, 3], [1, 4, 2], [4, 5, 6, 7, 2]]))
    expected = {(0, 1), (1, 2), (2, 3), (0, 3), (1, 4), (2, 4), (4, 5), (5, 6), (6, 7), (2, 7)}
    assert set(map(tuple, e.tolist())) == expected and len(e) == len(expected)


def test_vertex_adjacency():
    e = edges(Polygons.from_array(CUBE_QUADS))
    indptr, indices = vertex_adjacency(e, 9)  # vertex 8 is isolated
    assert indptr.shape == (10,) and indices.shape == (24,)
    assert indptr[8] == indptr[9]
    np.testing.assert_array_equal(np.diff(indptr)[:8], [3] * 8)
    rows = np.repeat(np.arange(9), np.diff(indptr))
    pairs = set(zip(rows.tolist(), indices.tolist(), strict=True))
    assert pairs == {(a, b) for a, b in pairs if (b, a) in pairs}  # symmetric
    assert {(a, b) for a, b in pairs if a < b} == set(map(tuple, e.tolist()))
    for v in range(9):
        nb = indices[indptr[v] : indptr[v + 1]]
        assert np.all(np.diff(nb) > 0)
    np.testing.assert_array_equal(indices[indptr[0] : indptr[1]], [1, 3, 4])


def test_boundary_edges_oriented():
    b = boundary_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    np.testing.assert_array_equal(b, [[0, 1], [2, 0], [1, 3], [3, 2]])
    assert boundary_edges(CUBE_QUADS).shape == (0, 2)
    assert boundary_loops(CUBE_QUADS) == []


def test_boundary_loops_grid_with_hole():
    faces = grid(4, hole=(1, 3))  # 4 x 4 cells without the central 2 x 2
    loops = boundary_loops(faces)
    assert sorted(len(loop) for loop in loops) == [8, 16]
    outer = next(loop for loop in loops if len(loop) == 16)
    hole = next(loop for loop in loops if len(loop) == 8)

    def ring(lo, hi):
        """Vertices (5 per grid row) on the border of the square lo..hi."""
        return {5 * i + j for i in range(lo, hi + 1) for j in range(lo, hi + 1)} - {
            5 * i + j for i in range(lo + 1, hi) for j in range(lo + 1, hi)
        }

    assert set(outer.tolist()) == ring(0, 4)
    assert set(hole.tolist()) == ring(1, 3)
    for loop in loops:  # consecutive loop vertices are boundary edges, closing the loop
        be = set(map(tuple, boundary_edges(faces).tolist()))
        assert all((a, b) in be for a, b in zip(loop, np.roll(loop, -1), strict=True))
        assert loop[0] == loop.min()
    assert boundary_loops(grid(3)) and len(boundary_loops(grid(3))) == 1


def test_boundary_loops_touching_at_a_vertex():
    loops = boundary_loops(np.array([[0, 1, 2], [0, 3, 4]]))  # a bow tie: two loops share 0
    assert [loop.tolist() for loop in loops] == [[0, 1, 2], [0, 3, 4]]


# ---------------------------------------------------------------------------- ICT FaceKit
@pytest.mark.ict
def test_ict_neutral_mesh(ict_path, tmp_path):
    """The real ICT-FaceKit neutral mesh (``ict_path``: conftest, ../shared/ict-facekit).

    Skipped when the kit is missing unless REQUIRE_ICT=1, which turns that into a failure.
    """
    ict_neutral = ict_path / "FaceXModel" / "generic_neutral_mesh.obj"
    t0 = time.perf_counter()
    mesh = read_obj(ict_neutral)
    full = time.perf_counter() - t0
    assert mesh.n_vertices == 26719
    assert mesh.uvs.shape == (28911, 2)
    assert mesh.n_faces == 26384
    sizes = mesh.faces.sizes
    assert (sizes == 4).sum() == 25836 and (sizes == 3).sum() == 548
    assert mesh.uv_faces.sizes.tolist() == sizes.tolist()
    assert len(mesh.materials) == 12 and mesh.materials[0] == "M_Face"
    assert all(m.startswith("M_") for m in mesh.materials)
    assert mesh.materials[mesh.face_materials[0]] == "M_Face"
    assert mesh.mtllib == "ICTFaceModelMaterial.mtl"
    assert full < 2.0  # generous: ~0.1 s on a laptop

    t0 = time.perf_counter()
    fast = read_obj(ict_neutral, vertices_only=True)
    assert time.perf_counter() - t0 < 1.0
    np.testing.assert_array_equal(fast.vertices, mesh.vertices)

    path = tmp_path / "ict.ply"
    write_ply(path, mesh)
    back = read_ply(path)
    assert back.faces == mesh.faces
    np.testing.assert_array_equal(back.vertices, mesh.vertices)
    np.testing.assert_array_equal(back.uvs[back.uv_faces.indices], mesh.uvs[mesh.uv_faces.indices])


def test_obj_without_final_line_end_after_other_statements(tmp_path):
    """Only geometry records must end with a newline: a trailing comment or group may not."""
    path = tmp_path / "ok.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n# exported")
    assert len(read_obj(path).faces) == 1
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3")
    with pytest.raises(InputError, match=r"ok.obj:4: the file ends inside a record"):
        read_obj(path, vertices_only=True)
