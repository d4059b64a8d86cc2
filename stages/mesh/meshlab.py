"""Scan meshes through pymeshlab, run in a child process: more input formats, and a clean-up.

:func:`read_scan_mesh` reads a scan mesh of any accepted format (:data:`SCAN_MESH_EXTENSIONS`)
into a :class:`~stages.mesh.Mesh`, with the texture image its material names;
:func:`clean_triangles` runs MeshLab's clean-up filters on its triangles before registration.

This process never imports pymeshlab: it ships an older Embree library than ``bpy`` and, loaded
first, makes ``bpy`` fail to import; it changes the working directory while it loads a file; and
a malformed file can crash it. :mod:`stages.mesh.meshlab_worker` runs it in a child Python
process; the arrays go there and back in two ``.npz`` files of a temporary folder. Starting the
child (Python, numpy, pymeshlab) costs about 0.25 s, 0.3 s with the read or the clean-up of a
25k-vertex mesh (tests/bench/bench_scan_mesh.py).

Which reader reads what
-----------------------
OBJ and PLY keep the hand-written readers (:mod:`stages.mesh.obj`, :mod:`stages.mesh.ply`).
They name the file and line of every malformed record, where pymeshlab's readers crash on an
OBJ face index past the last vertex (the process dies of SIGSEGV), drop a vertex with a NaN
coordinate and its faces without a word (OBJ and PLY), load a non-numeric coordinate or
a texture index out of range silently, skip a PLY ``texcoord`` list stored as doubles (what
:func:`~stages.mesh.write_ply` writes for polygons) and keep texture coordinates in single
precision. They also need no child process (0.07 to 0.1 s against 0.3 s through the child for a mesh of
23k to 27k vertices).
glTF / GLB, OFF and STL go through pymeshlab. glTF and GLB carry texture coordinates (their
``v`` is flipped into the OBJ convention by MeshLab; a file's meshes are merged into one, their
node transforms applied). STL has no texture coordinates, and those of MeshLab's OFF importer
come back uninitialised, so neither gives a scan its UVs; they are read for their geometry.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from typing import NamedTuple

import numpy as np

from stages.errors import InputError

from . import meshlab_worker
from .obj import read_obj
from .ply import _distinct_rows, read_ply
from .polygons import Mesh, Polygons
from .topology import edge_face_counts

__all__ = [
    "CLEANUP_KEYS",
    "MESHLAB_EXTENSIONS",
    "SCAN_MESH_EXTENSIONS",
    "Cleaned",
    "clean_triangles",
    "describe_cleanup",
    "material_texture",
    "needs_cleanup",
    "read_meshlab",
    "read_scan_mesh",
    "write_meshlab",
]

#: Formats read through pymeshlab.
MESHLAB_EXTENSIONS = (".glb", ".gltf", ".off", ".stl")
#: Every scan mesh format, in the order a scan folder is searched.
SCAN_MESH_EXTENSIONS = (".obj", ".ply", *MESHLAB_EXTENSIONS)
#: Formats that give no texture coordinates (a scan in one is refused for having no UVs).
NO_UV_EXTENSIONS = (".off", ".stl")
#: Keys of a clean-up report, in the order their filters run.
CLEANUP_KEYS = tuple(key for _, key, _ in meshlab_worker.CLEANUP_FILTERS)

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# ---------------------------------------------------------------------------- the child process
def _failure(op: str, path, proc: subprocess.CompletedProcess, result: str) -> Exception:
    """The error for a child that did not answer with arrays."""
    doing = {"read": "reading", "clean": "cleaning up", "write": "writing"}[op]
    if proc.returncode < 0:
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        return InputError(
            f"pymeshlab crashed ({name}) while {doing} the mesh: the file is malformed, or of a "
            "kind pymeshlab cannot handle",
            path,
        )
    if os.path.exists(result):
        with np.load(result, allow_pickle=False) as data:
            text, kind = str(data["error"]), str(data["kind"])
        if kind == "input":
            details = text.split("Error details:")[-1].strip()
            return InputError(f"pymeshlab cannot {op} the mesh: {details}", path)
        return RuntimeError(f"pymeshlab failed while {doing} {os.fspath(path)}:\n{text}")
    tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
    return RuntimeError(
        f"the pymeshlab child process exited with {proc.returncode} while {doing} "
        f"{os.fspath(path)}:\n{tail}"
    )


def _run(op: str, path, params: dict, arrays: dict) -> dict:
    """Run one :mod:`~stages.mesh.meshlab_worker` op in a child process; its result arrays.

    Raises
    ------
    InputError
        pymeshlab refused the file or crashed on it (naming ``path``).
    RuntimeError
        The child failed otherwise (pymeshlab missing, a bug).
    """
    folder = tempfile.mkdtemp(prefix="meshlab-")
    try:
        request = os.path.join(folder, "request.npz")
        result = os.path.join(folder, "result.npz")
        np.savez(request, op=np.array(op), params=np.array(json.dumps(params)), **arrays)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH")) if p)
        proc = subprocess.run(
            [sys.executable, "-m", meshlab_worker.__name__, request, result],
            cwd=folder,  # ``-m`` puts the working folder first on the child's path
            env=env,
            capture_output=True,
            encoding="utf-8",
            errors="replace",  # MeshLab's messages may quote a file's bytes
            check=False,
        )
        if proc.returncode != 0:
            raise _failure(op, path, proc, result)
        with np.load(result, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------- reading, writing
def _extension(path) -> str:
    return os.path.splitext(os.fspath(path))[1].lower()


def read_meshlab(path) -> Mesh:
    """Read a mesh file through pymeshlab (in a child process).

    Parameters
    ----------
    path : path-like
        Any format pymeshlab loads; :data:`MESHLAB_EXTENSIONS` are the ones scans use.

    Returns
    -------
    Mesh
        ``vertices`` (V, 3); ``faces``: triangles (MeshLab triangulates polygons); ``uvs`` /
        ``uv_faces`` when the file has texture coordinates (per corner in MeshLab, here the
        distinct ones in order of first use with their index); ``texture``: the first texture
        image the material names, when MeshLab found it.

    Raises
    ------
    InputError
        A missing file, one pymeshlab cannot read or crashes on, or one without vertices.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("file does not exist", path)
    out = _run("read", path, {"path": os.path.abspath(path)}, {})
    vertices, tris = out["vertices"], out["tris"]
    if len(vertices) == 0:
        raise InputError("file has no vertices", path)
    faces = Polygons.from_array(tris.reshape(-1, 3))
    uvs = uv_faces = None
    if "corner_uvs" in out:
        uvs, index = _distinct_rows(out["corner_uvs"])
        uv_faces = faces.with_indices(index)
    textures = [str(t) for t in out["textures"]]
    return Mesh(
        vertices=vertices,
        faces=faces,
        uvs=uvs,
        uv_faces=uv_faces,
        texture=textures[0] if textures else None,
    )


def write_meshlab(path, mesh: Mesh) -> None:
    """Write ``mesh`` through pymeshlab (in a child process), in the format of the extension.

    Polygons are fan-triangulated; the UVs become MeshLab's per-corner texture coordinates
    (written where the format can hold them: OBJ, PLY); ``mesh.texture``, when set and present
    beside ``path``, becomes the material's texture (OBJ ``map_Kd``, PLY ``TextureFile``).
    """
    path = os.fspath(path)
    arrays = {"vertices": mesh.vertices, "tris": mesh.faces.triangulate()}
    if mesh.uvs is not None:
        arrays["corner_uvs"] = mesh.uvs[mesh.uv_faces.triangulate().reshape(-1)]
    params = {"path": os.path.abspath(path), "texture": mesh.texture}
    _run("write", path, params, arrays)


#: ``map_Kd`` options and the number of values each takes (up to; ``-o -s -t`` take 1 to 3).
_MAP_OPTIONS = {
    "-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
    "-imfchan": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1,
}  # fmt: skip


def _map_file(words: list[str]) -> str | None:
    """The file name of a ``map_Kd`` statement's words (after the keyword), options skipped."""
    i = 0
    while i < len(words) - 1 and words[i] in _MAP_OPTIONS:
        numeric = words[i] in ("-o", "-s", "-t")  # one to three numbers
        take, i = _MAP_OPTIONS[words[i]], i + 1
        for _ in range(take):
            if i < len(words) - 1 and (not numeric or _is_number(words[i])):
                i += 1
    return " ".join(words[i:]) or None


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def material_texture(obj_path, mesh: Mesh) -> str | None:
    """The diffuse texture (``map_Kd``) of the first material of an OBJ mesh that has one.

    The material library (``mtllib``) is looked up beside the OBJ file; a missing or unreadable
    library gives None (the texture is optional: a scan folder may hold ``albedo.<ext>``).
    Materials used by the faces come first, in order of first use; then the library's others.
    """
    if not mesh.mtllib:
        return None
    folder = os.path.dirname(os.fspath(obj_path))
    names = [mesh.mtllib] if os.path.exists(os.path.join(folder, mesh.mtllib)) else []
    names = names or mesh.mtllib.split()
    maps: dict[str, str] = {}
    for name in names:
        try:
            with open(os.path.join(folder, name), encoding="utf-8", errors="replace") as fh:
                lines = fh.read().splitlines()
        except OSError:
            continue
        material = None
        for line in lines:
            words = line.split()
            if words[:1] == ["newmtl"]:
                material = " ".join(words[1:])
            elif words[:1] == ["map_Kd"] and material is not None:
                found = _map_file(words[1:])
                if found:
                    maps.setdefault(material, found)
    used = [m for m in mesh.materials if m in maps]
    return maps[used[0]] if used else next(iter(maps.values()), None)


def read_scan_mesh(path) -> Mesh:
    """Read a scan mesh of any :data:`SCAN_MESH_EXTENSIONS` format (extension case-insensitive).

    OBJ and PLY go through the hand-written readers, the others through pymeshlab (see the
    module docstring for why). ``Mesh.texture`` is the texture image the material names: OBJ
    ``map_Kd`` (from its ``mtllib``), PLY ``comment TextureFile``, a glTF material's base
    colour image (only when MeshLab finds the file).

    Raises
    ------
    InputError
        An unsupported extension, or any problem of the file (naming it).
    """
    ext = _extension(path)
    if ext == ".obj":
        mesh = read_obj(path)
        mesh.texture = material_texture(path, mesh)
        return mesh
    if ext == ".ply":
        return read_ply(path)
    if ext in MESHLAB_EXTENSIONS:
        return read_meshlab(path)
    raise InputError(
        f"unsupported scan mesh file extension {ext or '(none)'!r}; expected "
        + ", ".join(SCAN_MESH_EXTENSIONS),
        path,
    )


# ---------------------------------------------------------------------------- clean-up
class Cleaned(NamedTuple):
    """Triangles after :func:`clean_triangles`, and what the clean-up changed."""

    vertices: np.ndarray
    tris: np.ndarray
    uv_tris: np.ndarray
    report: dict


def needs_cleanup(vertices: np.ndarray, tris: np.ndarray) -> bool:
    """Whether one of MeshLab's clean-up filters would change the mesh (a superset, in numpy).

    True for vertices at the same position, vertices no triangle uses, triangles with a
    repeated corner or of zero area, and edges of more than two triangles (which duplicate
    triangles make too).
    """
    n = len(vertices)
    if n == 0 or len(tris) == 0:
        return False
    if np.bincount(tris.reshape(-1), minlength=n).min() == 0:
        return True
    if len(np.unique(vertices, axis=0)) < n:
        return True
    p = vertices[tris]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    repeated = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 2] == tris[:, 0])
    if (repeated | (area2 == 0)).any():
        return True
    return bool(edge_face_counts(tris, n)[1].max() > 2)


def clean_triangles(vertices, tris, uv_tris, path, force: bool = False) -> Cleaned:
    """MeshLab's clean-up of a scan's triangles, UVs kept with their corners.

    The filters, in order: merge vertices at the same position
    (``meshing_remove_duplicate_vertices``), remove all but one of triangles on the same three
    vertices (``meshing_remove_duplicate_faces``), remove zero-area triangles
    (``meshing_remove_null_faces``), make non-manifold edges manifold by removing the
    triangles on them, smallest first, until no edge has more than two
    (``meshing_repair_non_manifold_edges``, "Remove Faces"; its "Split Vertices" turned the
    ICT-FaceKit head's 26k vertices into a million), and remove vertices no triangle uses
    (``meshing_remove_unreferenced_vertices``: those of the file and those the removals left).
    The child process starts only when :func:`needs_cleanup` finds something to do (or
    ``force``).

    Parameters
    ----------
    vertices : (V, 3) float64
    tris : (K, 3) int
    uv_tris : (K, 3) int
        UV index of every triangle corner; the surviving triangles keep theirs.
    path : path-like
        The mesh file, named by errors.
    force : bool
        Run the filters even when nothing seems to need them.

    Returns
    -------
    Cleaned
        ``report`` maps each of :data:`CLEANUP_KEYS` to how many vertices (``*_vertices``) or
        triangles (``*_faces``) were removed; triangles a vertex merge collapses count as
        zero-area faces.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    uv_tris = np.asarray(uv_tris, dtype=np.int64).reshape(-1, 3)
    report = dict.fromkeys(CLEANUP_KEYS, 0)
    if not (force or needs_cleanup(vertices, tris)):
        return Cleaned(vertices, tris, uv_tris, report)
    out = _run("clean", path, {}, {"vertices": vertices, "tris": tris})
    removed = out["removed"]
    for i, key in enumerate(CLEANUP_KEYS):
        vertex_filter = key.endswith("_vertices")
        report[key] += int(removed[i, 0] if vertex_filter else removed[i, 1])
        if vertex_filter:
            report["zero_area_faces"] += int(removed[i, 1])
    return Cleaned(out["vertices"], out["tris"], uv_tris[out["source"]], report)


_DONE = {
    "duplicate_vertices": ("merged", "duplicate vertex", "duplicate vertices"),
    "duplicate_faces": ("removed", "duplicate face", "duplicate faces"),
    "zero_area_faces": ("removed", "zero-area face", "zero-area faces"),
    "non_manifold_faces": ("removed", "face on non-manifold edges", "faces on non-manifold edges"),
    "unreferenced_vertices": ("removed", "unreferenced vertex", "unreferenced vertices"),
}


def describe_cleanup(report: dict) -> str:
    """One line for a clean-up report: what was merged and removed, or that nothing was."""
    parts = []
    for key in CLEANUP_KEYS:
        n = int(report.get(key, 0))
        if n:
            verb, one, many = _DONE[key]
            parts.append(f"{verb} {n} {one if n == 1 else many}")
    return "; ".join(parts) if parts else "nothing to repair"
