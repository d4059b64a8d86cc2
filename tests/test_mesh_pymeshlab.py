"""Scan meshes through pymeshlab in a child process (stages.mesh.meshlab).

Round trips through pymeshlab's writers and back through the scan reader; glTF / GLB read by
pymeshlab; the clean-up's counts, and UVs that stay with their corners; a scan folder made from
the ICT-FaceKit head; bad files as one InputError naming them; and the parent process that
never imports pymeshlab (so ``bpy`` still loads after it).
"""

from __future__ import annotations

import base64
import json
import os
import struct
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from stages.errors import InputError
from stages.imageio import srgb_to_linear, write_image
from stages.mesh import Mesh, Polygons, read_obj, write_ply
from stages.mesh.meshlab import (
    CLEANUP_KEYS,
    clean_triangles,
    needs_cleanup,
    read_meshlab,
    read_scan_mesh,
    write_meshlab,
)
from stages.mesh.topology import edge_face_counts
from stages.register.scan import load_scan
from tests.conftest import ROOT

QUIET = {"progress": lambda *_: None}
UV_TOL = 1e-6  # MeshLab keeps texture coordinates in single precision


def grid(n: int = 4):
    """An n x n vertex grid, gently curved, as triangles: vertices (n*n, 3), tris (K, 3)."""
    ys, xs = np.divmod(np.arange(n * n), n)
    v = np.c_[xs, ys, 0.1 * np.sin(xs) * ys].astype(np.float64) / (n - 1)
    i, j = np.divmod(np.arange((n - 1) ** 2), n - 1)
    a = i * n + j
    quads = np.c_[a, a + 1, a + n + 1, a + n]
    return v, np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]].astype(np.int64)


def textured_grid(n: int = 4) -> Mesh:
    """:func:`grid` with UVs split at every corner (each corner its own UV)."""
    v, tris = grid(n)
    uvs = np.random.default_rng(3).random((tris.size, 2))
    uv_faces = Polygons.from_array(np.arange(tris.size).reshape(-1, 3))
    return Mesh(vertices=v, faces=Polygons.from_array(tris), uvs=uvs, uv_faces=uv_faces)


def corner_uvs(mesh: Mesh) -> np.ndarray:
    return mesh.uvs[mesh.uv_faces.triangulate().reshape(-1)]


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("ext", [".obj", ".ply"])
def test_round_trip_with_uvs(tmp_path, ext):
    """Written by pymeshlab, read back by the scan reader (hand-written) and by pymeshlab."""
    mesh = textured_grid()
    path = tmp_path / f"scan{ext}"
    write_meshlab(path, mesh)
    for back in (read_scan_mesh(path), read_meshlab(path)):
        np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(back.faces.triangulate(), mesh.faces.triangulate())
        np.testing.assert_allclose(corner_uvs(back), corner_uvs(mesh), rtol=0, atol=UV_TOL)


def test_wedge_uvs_are_deduplicated(tmp_path):
    """Per-corner UVs come back as the distinct UVs with an index: one UV per grid vertex."""
    v, tris = grid()
    uv = v[:, :2].copy()
    mesh = Mesh(vertices=v, faces=Polygons.from_array(tris), uvs=uv, uv_faces=tris)
    write_meshlab(tmp_path / "a.ply", mesh)
    back = read_meshlab(tmp_path / "a.ply")
    assert len(back.uvs) == len(v)
    np.testing.assert_allclose(corner_uvs(back), uv[tris.reshape(-1)], atol=UV_TOL)


@pytest.mark.parametrize("ext", [".stl", ".off"])
def test_round_trip_geometry_only(tmp_path, ext):
    """STL and OFF keep the triangles (STL in single precision) but give no UVs."""
    mesh = textured_grid()
    path = tmp_path / f"scan{ext}"
    write_meshlab(path, mesh)
    back = read_scan_mesh(path)
    corners = mesh.vertices[mesh.faces.triangulate()]
    np.testing.assert_allclose(back.vertices[back.faces.triangulate()], corners, atol=1e-6)
    assert back.uvs is None and back.uv_faces is None


def test_ply_texture_file_comment(tmp_path):
    """The texture name goes out as MeshLab's ``comment TextureFile`` and comes back."""
    cv2.imwrite(str(tmp_path / "skin.png"), np.zeros((4, 4, 3), np.uint8))
    mesh = textured_grid()
    mesh.texture = "skin.png"
    write_meshlab(tmp_path / "a.ply", mesh)
    assert b"comment TextureFile skin.png" in (tmp_path / "a.ply").read_bytes()[:300]
    assert read_scan_mesh(tmp_path / "a.ply").texture == "skin.png"
    assert read_meshlab(tmp_path / "a.ply").texture == "skin.png"


def test_obj_material_texture(tmp_path):
    """An OBJ's texture is the ``map_Kd`` of its first used material, options skipped."""
    (tmp_path / "m.mtl").write_text(
        "newmtl unused\nmap_Kd other.png\n"
        "newmtl skin\nKd 1 1 1\nmap_Kd -s 1 1 1 -bm 0.5 -clamp on tex/skin diffuse.png\n"
    )
    body = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
    (tmp_path / "a.obj").write_text("mtllib m.mtl\nusemtl skin\n" + body)
    assert read_scan_mesh(tmp_path / "a.obj").texture == "tex/skin diffuse.png"
    (tmp_path / "b.obj").write_text("mtllib missing.mtl\n" + body)
    assert read_scan_mesh(tmp_path / "b.obj").texture is None
    assert read_obj(tmp_path / "a.obj").texture is None  # the plain reader reads no MTL


# ---------------------------------------------------------------------------- glTF
def _gltf(v, tris, uv, image: str | None, embedded: bytes | None = None):
    """A glTF 2.0 document and its binary buffer (float32 positions and UVs, uint32 indices;
    with ``embedded``, a PNG in the buffer as the base colour image)."""
    chunks = [v.astype("<f4").tobytes(), uv.astype("<f4").tobytes(), tris.astype("<u4").tobytes()]
    if embedded is not None:
        chunks.append(embedded)
    offsets = np.cumsum([0] + [len(c) for c in chunks])
    views = [
        {"buffer": 0, "byteOffset": int(o), "byteLength": len(c)}
        for o, c in zip(offsets, chunks, strict=False)
    ]
    primitive = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [primitive]}],
        "bufferViews": views,
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
             "min": v.min(0).tolist(), "max": v.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(uv), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": tris.size, "type": "SCALAR"},
        ],
    }  # fmt: skip
    if image or embedded is not None:
        primitive["material"] = 0
        doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        doc["textures"] = [{"source": 0}]
        doc["images"] = [{"uri": image} if image else {"bufferView": 3, "mimeType": "image/png"}]
    return doc, b"".join(chunks)


def write_gltf(path, v, tris, uv, image=None) -> None:
    doc, data = _gltf(v, tris, uv, image)
    uri = "data:application/octet-stream;base64," + base64.b64encode(data).decode()
    doc["buffers"] = [{"byteLength": len(data), "uri": uri}]
    path.write_text(json.dumps(doc))


def write_glb(path, v, tris, uv, image=None, embedded=None) -> None:
    doc, data = _gltf(v, tris, uv, image, embedded)
    doc["buffers"] = [{"byteLength": len(data)}]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    data += b"\0" * (-len(data) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(data), b"BIN\0")
    body += data
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


@pytest.mark.parametrize("writer, ext", [(write_gltf, ".gltf"), (write_glb, ".glb")])
def test_gltf_through_pymeshlab(tmp_path, writer, ext):
    """glTF's UV origin is the image's top left: MeshLab flips ``v`` into the OBJ convention."""
    v, tris = grid()
    uv = np.random.default_rng(4).random((len(v), 2))
    cv2.imwrite(str(tmp_path / "base.png"), np.zeros((4, 4, 3), np.uint8))
    writer(tmp_path / f"a{ext}", v, tris, uv, image="base.png")
    back = read_scan_mesh(tmp_path / f"a{ext}")
    np.testing.assert_allclose(back.vertices, v, atol=1e-6)  # float32 in the file
    np.testing.assert_array_equal(back.faces.triangulate(), tris)
    flipped = np.c_[uv[:, 0], 1.0 - uv[:, 1]]
    np.testing.assert_allclose(corner_uvs(back), flipped[tris.reshape(-1)], atol=UV_TOL)
    assert back.texture == "base.png"


# ---------------------------------------------------------------------------- clean-up
def flawed_grid():
    """:func:`grid` with two duplicated vertices, an unreferenced vertex, a zero-area triangle
    and a large flap on an inner edge (three triangles on it)."""
    v, tris = grid()
    v = np.r_[v, v[[5, 6]], [[9.0, 9.0, 9.0]], [[0.5, 0.5, 3.0]]]  # 16, 17 copy 5, 6; 18; 19
    for src, dup in ((5, 16), (6, 17)):  # every other use of 5 and 6 moves to its copy
        uses = np.flatnonzero(tris.reshape(-1) == src)[1::2]
        tris.reshape(-1)[uses] = dup
    zero_area = [0, 1, 2]  # three vertices of the first row: collinear
    flap = [5, 10, 19]  # on the inner edge 5-10, whose two grid triangles are smaller
    return v, np.r_[tris, [zero_area, flap]]


def test_cleanup_counts_and_uvs_stay_with_their_corners():
    v, tris = flawed_grid()
    uv_tris = np.arange(tris.size).reshape(-1, 3)  # UV k belongs to input corner k
    assert needs_cleanup(v, tris) and not needs_cleanup(*grid())
    out = clean_triangles(v, tris, uv_tris, "flawed.ply")
    assert out.report == {
        "duplicate_vertices": 2,
        "duplicate_faces": 0,
        "zero_area_faces": 1,
        "non_manifold_faces": 1,  # the smaller grid triangle on 5-10: MeshLab removes smallest
        "unreferenced_vertices": 1,
    }
    assert len(out.vertices) == len(v) - 3 and len(out.tris) == len(tris) - 2
    assert edge_face_counts(out.tris, len(out.vertices))[1].max() <= 2
    source = out.uv_tris[:, 0] // 3
    np.testing.assert_array_equal(out.uv_tris, 3 * source[:, None] + np.arange(3))
    np.testing.assert_array_equal(out.vertices[out.tris], v[tris[source]])


def test_cleanup_of_a_clean_mesh_changes_nothing():
    """Forced through pymeshlab, a mesh :func:`needs_cleanup` calls clean comes back as it was."""
    v, tris = grid()
    out = clean_triangles(v, tris, tris, "grid.ply", force=True)
    assert out.report == dict.fromkeys(CLEANUP_KEYS, 0)
    np.testing.assert_array_equal(out.vertices, v)
    np.testing.assert_array_equal(out.tris, tris)
    np.testing.assert_array_equal(out.uv_tris, tris)


# ---------------------------------------------------------------------------- scan folders
def _textures(folder, albedo: str | None = "albedo.png") -> None:
    if albedo:
        cv2.imwrite(str(folder / albedo), np.full((16, 16, 3), 128, np.uint8))
    write_image(folder / "displacement.exr", np.zeros((16, 16), np.float32))


def test_scan_folder_with_gltf(tmp_path):
    """``scan.gltf`` is found, read through pymeshlab, its duplicated seam vertices merged,
    and its material's image is the albedo when the folder has no ``albedo.<ext>``."""
    v, tris = grid()
    v = np.r_[v, v[:1]]  # a seam: vertex 0 twice, with another UV on one triangle
    tris[0, 0] = len(v) - 1
    uv = np.r_[v[:-1, :2], [[0.9, 0.9]]]
    write_gltf(tmp_path / "scan.gltf", v, tris, uv, image="skin.png")
    _textures(tmp_path, albedo="skin.png")
    lines = []
    scan = load_scan(tmp_path, progress=lines.append)
    assert scan.paths["mesh"] == str(tmp_path / "scan.gltf")
    assert scan.paths["albedo"] == str(tmp_path / "skin.png")
    assert scan.cleanup["duplicate_vertices"] == 1 and len(scan.vertices) == len(v) - 1
    assert len(lines) == 1 and "merged 1 duplicate vertex" in lines[0], lines
    np.testing.assert_allclose(scan.uvs[scan.uv_tris[0, 0]], [0.9, 0.1], atol=UV_TOL)


def test_glb_with_an_embedded_base_colour_image(tmp_path):
    """A GLB that embeds its texture (no albedo file beside it): the embedded PNG is the albedo,
    decoded from sRGB like an albedo.png, and the scan names the GLB as its source."""
    v, tris = grid()
    rgb = np.random.default_rng(2).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb[..., ::-1])[1].tobytes()
    write_glb(tmp_path / "scan.glb", v, tris, v[:, :2], embedded=png)
    _textures(tmp_path, albedo=None)
    scan = load_scan(tmp_path, **QUIET)
    assert scan.paths["albedo"] == str(tmp_path / "scan.glb")
    np.testing.assert_allclose(scan.albedo, srgb_to_linear(rgb / 255.0), atol=1e-6)
    # the same image as albedo.png beside a plain mesh reads the same
    other = tmp_path / "other"
    other.mkdir()
    write_glb(other / "scan.glb", v, tris, v[:, :2])
    cv2.imwrite(str(other / "albedo.png"), rgb[..., ::-1])
    _textures(other, albedo=None)
    np.testing.assert_array_equal(load_scan(other, **QUIET).albedo, scan.albedo)
    # an embedded image that is not an image: one message naming the GLB (pymeshlab's reader
    # refuses it first)
    write_glb(tmp_path / "scan.glb", v, tris, v[:, :2], embedded=b"not a png")
    with pytest.raises(InputError, match="cannot decode image data") as err:
        load_scan(tmp_path, **QUIET)
    assert err.value.path == str(tmp_path / "scan.glb")


def test_gltf_data_uri_image_and_bad_types(tmp_path):
    from stages.mesh.gltf import embedded_base_colour

    v, tris = grid()
    png = cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()
    uri = "data:image/png;base64," + base64.b64encode(png).decode()
    write_gltf(tmp_path / "a.gltf", v, tris, v[:, :2], image=uri)
    assert embedded_base_colour(tmp_path / "a.gltf") == (png, ".png")
    write_gltf(tmp_path / "b.gltf", v, tris, v[:, :2], image="skin.png")
    assert embedded_base_colour(tmp_path / "b.gltf") is None  # a file of its own
    write_gltf(tmp_path / "c.gltf", v, tris, v[:, :2])
    assert embedded_base_colour(tmp_path / "c.gltf") is None  # no material
    write_gltf(tmp_path / "d.gltf", v, tris, v[:, :2], image="data:image/webp;base64,AAAA")
    with pytest.raises(InputError, match="'image/webp' \\(PNG or JPEG\\)"):
        embedded_base_colour(tmp_path / "d.gltf")
    (tmp_path / "e.glb").write_bytes(b"glTF" + b"\2\0\0\0" + b"\0" * 4 + b"\10\0\0\0JSON{")
    with pytest.raises(InputError, match="ends inside a chunk"):
        embedded_base_colour(tmp_path / "e.glb")


def test_scan_folder_with_stl_names_the_missing_uvs(tmp_path):
    write_meshlab(tmp_path / "scan.stl", textured_grid())
    _textures(tmp_path)
    with pytest.raises(InputError, match=r"no texture coordinates \(UVs\) \(an STL or OFF") as e:
        load_scan(tmp_path, **QUIET)
    assert e.value.path == str(tmp_path / "scan.stl")


def test_missing_material_texture_names_it(tmp_path):
    """Without ``albedo.<ext>``, a texture the material names but the folder lacks is named."""
    mesh = textured_grid()
    mesh.texture = "gone.png"
    write_ply(tmp_path / "scan.ply", mesh)
    _textures(tmp_path, albedo=None)
    with pytest.raises(InputError, match="no albedo file .*'gone.png'.*does not exist") as e:
        load_scan(tmp_path, **QUIET)
    assert e.value.path == str(tmp_path)


def test_no_scan_mesh_lists_the_formats(tmp_path):
    with pytest.raises(InputError, match=r"no scan\.obj or scan\.ply \(nor scan\.glb, .*stl\)"):
        load_scan(tmp_path, **QUIET)


@pytest.fixture(scope="module")
def ict_scan(ict_path, tmp_path_factory):
    """A scan folder whose ``scan.ply`` pymeshlab exported from the ICT-FaceKit head: its faces
    in UV tile 1001 (the face and head skin) with their own UVs, its material naming the albedo."""
    folder = tmp_path_factory.mktemp("ict_scan")
    head = read_meshlab(ict_path / "FaceXModel" / "generic_neutral_mesh.obj")
    corner = head.uvs[head.uv_faces.to_array()]
    faces = head.faces[((corner >= 0) & (corner <= 1)).all(axis=(1, 2))]
    used = np.unique(faces.indices)
    index = np.zeros(head.n_vertices, dtype=np.int64)
    index[used] = np.arange(used.size)
    uv_faces = head.uv_faces[((corner >= 0) & (corner <= 1)).all(axis=(1, 2))]
    skin = Mesh(
        vertices=head.vertices[used],
        faces=faces.with_indices(index[faces.indices]),
        uvs=head.uvs,
        uv_faces=uv_faces,
        texture="skin.png",
    )
    _textures(folder, albedo="skin.png")
    write_meshlab(folder / "scan.ply", skin)
    return folder, skin, read_obj(ict_path / "FaceXModel" / "generic_neutral_mesh.obj")


def test_ict_head_scan_folder(ict_scan):
    folder, skin, head = ict_scan
    lines = []
    scan = load_scan(folder, progress=lines.append)
    assert scan.paths["albedo"] == str(folder / "skin.png")
    report = scan.cleanup
    assert report["duplicate_vertices"] > 0 and len(lines) == 1, (report, lines)
    assert (
        len(scan.vertices)
        == skin.n_vertices - report["duplicate_vertices"] - (report["unreferenced_vertices"])
    )
    removed = sum(report[k] for k in CLEANUP_KEYS if k.endswith("_faces"))
    assert len(scan.tris) == skin.n_faces - removed
    assert edge_face_counts(scan.tris, len(scan.vertices))[1].max() <= 2
    # every corner keeps the head's position and UV (the OBJ as the hand-written reader reads it)
    head_corners = np.c_[head.vertices[head.faces.indices], head.uvs[head.uv_faces.indices]]
    scan_corners = np.c_[scan.vertices[scan.tris.reshape(-1)], scan.uvs[scan.uv_tris.reshape(-1)]]
    dist, _ = cKDTree(head_corners).query(scan_corners)
    assert dist.max() < 1e-5, dist.max()


# ---------------------------------------------------------------------------- bad files
def test_pymeshlab_crash_is_one_input_error(tmp_path):
    """pymeshlab's OBJ reader dies (SIGSEGV) on a face index past the last vertex: the child
    process's death is one InputError naming the file (and why OBJ keeps its own reader)."""
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 999999\n")
    with pytest.raises(InputError, match="pymeshlab crashed") as e:
        read_meshlab(path)
    assert e.value.path == str(path)
    with pytest.raises(InputError, match="999999") as e:
        read_scan_mesh(path)
    assert e.value.path == str(path)


def test_truncated_stl_names_the_file(tmp_path):
    path = tmp_path / "scan.stl"
    write_meshlab(path, textured_grid())
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(InputError, match="pymeshlab cannot read the mesh") as e:
        read_scan_mesh(path)
    assert e.value.path == str(path)
    with pytest.raises(InputError, match="file does not exist"):
        read_scan_mesh(tmp_path / "none.glb")
    with pytest.raises(InputError, match="unsupported scan mesh file extension '.fbx'"):
        read_scan_mesh(tmp_path / "a.fbx")


# ---------------------------------------------------------------------------- isolation
def test_parent_never_imports_pymeshlab(tmp_path):
    """Importing, reading and cleaning leave pymeshlab out of this process, so bpy (which
    pymeshlab's older Embree breaks when it loads first) still imports afterwards."""
    import importlib.util

    v, tris = grid()
    write_gltf(tmp_path / "a.gltf", v, tris, v[:, :2])
    has_bpy = importlib.util.find_spec("bpy") is not None
    code = (
        "import sys\n"
        "from stages.register.scan import load_scan\n"
        "from stages.mesh.meshlab import clean_triangles, read_scan_mesh\n"
        "assert 'pymeshlab' not in sys.modules\n"
        "m = read_scan_mesh(sys.argv[1])\n"
        "clean_triangles(m.vertices, m.faces.to_array(), m.uv_faces.to_array(), 'a', True)\n"
        "assert 'pymeshlab' not in sys.modules\n"
        + ("import bpy\n" if has_bpy else "")
        + "print('ok')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "a.gltf")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-2000:]
    assert "pymeshlab" not in sys.modules
