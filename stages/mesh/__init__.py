"""Polygon meshes: the :class:`Mesh` container, OBJ / PLY input and output, and topology.

Faces keep their size (triangles, quads and n-gons side by side) in the CSR
:class:`Polygons` form; everything is vectorised with numpy. Scan meshes of more formats
(glTF, GLB, OFF, STL) and MeshLab's clean-up go through pymeshlab in a child process:
:mod:`stages.mesh.meshlab` (not imported here).
"""

from __future__ import annotations

import os

from stages.errors import InputError

from .normals import face_normals, vertex_normals
from .obj import read_obj, write_obj
from .ply import read_ply, write_ply
from .polygons import Mesh, Polygons
from .topology import boundary_edges, boundary_loops, edges, vertex_adjacency

__all__ = [
    "Mesh",
    "Polygons",
    "boundary_edges",
    "boundary_loops",
    "edges",
    "face_normals",
    "read_mesh",
    "read_obj",
    "read_ply",
    "vertex_adjacency",
    "vertex_normals",
    "write_mesh",
    "write_obj",
    "write_ply",
]


def _extension(path) -> str:
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in (".obj", ".ply"):
        raise InputError(
            f"unsupported mesh file extension {ext or '(none)'!r}; expected .obj or .ply", path
        )
    return ext


def read_mesh(path) -> Mesh:
    """Read an ``.obj`` or ``.ply`` file (extension case-insensitive) into a :class:`Mesh`."""
    return read_obj(path) if _extension(path) == ".obj" else read_ply(path)


def write_mesh(path, mesh: Mesh) -> None:
    """Write ``mesh`` as ``.obj`` or binary ``.ply`` according to the extension of ``path``."""
    if _extension(path) == ".obj":
        write_obj(path, mesh)
    else:
        write_ply(path, mesh)
