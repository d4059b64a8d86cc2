"""The child process side of :mod:`stages.mesh.meshlab`: the only module that imports pymeshlab.

    python -m stages.mesh.meshlab_worker <request.npz> <result.npz>

pymeshlab ships its own, older Embree library: imported into a process before ``bpy``, it makes
``bpy`` fail to load. It also changes the working directory while it loads a file and can crash
the process on a malformed one (an OBJ face index past the last vertex). So it runs here, in a
process of its own; :mod:`stages.mesh.meshlab` starts it and exchanges arrays with it through
two ``.npz`` files. ``import pymeshlab`` sits inside the functions, so importing this module
(as the parent does, to name it) loads nothing.

The request holds an ``op`` (``read``, ``clean`` or ``write``), a JSON ``params`` string and the
op's arrays; the result holds the op's arrays, or an ``error`` string and its ``kind``
(``input``: pymeshlab refused the file; ``internal``: anything else, with its traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback

import numpy as np

#: Formats whose files may hold several meshes: loaded into one, with their node transforms.
_SINGLE_LAYER = (".gltf", ".glb")

#: What MeshLab names a texture it could not find (it substitutes a placeholder image).
_PLACEHOLDER = "dummy.png"


class Refused(Exception):
    """The file is not one pymeshlab's reading can use (reported to the parent as bad input)."""


#: The clean-up filters in the order they run, with the report key of what each removes.
CLEANUP_FILTERS = (
    ("meshing_remove_duplicate_vertices", "duplicate_vertices", {}),
    ("meshing_remove_duplicate_faces", "duplicate_faces", {}),
    ("meshing_remove_null_faces", "zero_area_faces", {}),
    ("meshing_repair_non_manifold_edges", "non_manifold_faces", {"method": "Remove Faces"}),
    ("meshing_remove_unreferenced_vertices", "unreferenced_vertices", {}),
)


def _texture_names(mesh, folder: str) -> list[str]:
    """Texture files the mesh's material names (without MeshLab's placeholder)."""
    names = list(mesh.textures().keys())
    return [
        n for n in names if n != _PLACEHOLDER or os.path.exists(os.path.join(folder, _PLACEHOLDER))
    ]


def read(params: dict, arrays: dict) -> dict:
    """Load ``params["path"]``: vertices, triangles, per-corner UVs (if any), texture names."""
    import pymeshlab  # heavy: only in the worker process, for the one op it runs

    path = os.path.abspath(params["path"])
    ms = pymeshlab.MeshSet()
    kwargs = {"load_in_a_single_layer": True} if path.lower().endswith(_SINGLE_LAYER) else {}
    ms.load_new_mesh(path, **kwargs)
    if ms.mesh_number() != 1:
        raise Refused(f"the file holds {ms.mesh_number()} meshes; expected one")
    mesh = ms.current_mesh()
    if not mesh.is_compact():
        mesh.compact()
    tris = mesh.face_matrix().astype(np.int64)
    out = {
        "vertices": np.asarray(mesh.transformed_vertex_matrix(), dtype=np.float64),
        "tris": tris,
        "textures": np.array(_texture_names(mesh, os.path.dirname(path)), dtype=str),
    }
    # OFF's per-vertex texture coordinates come back uninitialised from MeshLab's importer
    if not path.lower().endswith(".off"):
        if mesh.has_wedge_tex_coord():
            out["corner_uvs"] = np.asarray(mesh.wedge_tex_coord_matrix(), dtype=np.float64)
        elif mesh.has_vertex_tex_coord():
            out["corner_uvs"] = np.asarray(mesh.vertex_tex_coord_matrix())[tris.reshape(-1)]
    return out


def clean(params: dict, arrays: dict) -> dict:
    """Run :data:`CLEANUP_FILTERS` on ``vertices`` / ``tris``.

    Returns the cleaned ``vertices`` and ``tris``, ``source`` (the input triangle every output
    triangle was, corners in the same order) and ``removed`` (per filter, in order).
    """
    import pymeshlab  # heavy: only in the worker process, for the one op it runs

    tris = arrays["tris"]
    mesh = pymeshlab.Mesh(vertex_matrix=arrays["vertices"], face_matrix=tris.astype(np.int32))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(mesh, "scan")
    mesh = ms.current_mesh()
    # a per-face attribute follows every face through the filters' deletions and compaction
    mesh.add_face_custom_scalar_attribute(np.arange(len(tris), dtype=np.float64), "source")
    removed = []
    for name, _, kwargs in CLEANUP_FILTERS:
        n_v, n_f = mesh.vertex_number(), mesh.face_number()
        ms.apply_filter(name, **kwargs)
        mesh = ms.current_mesh()
        if not mesh.is_compact():
            mesh.compact()
        # a filter that removes vertices may also drop the faces they collapsed
        removed.append((n_v - mesh.vertex_number(), n_f - mesh.face_number()))
    source = mesh.face_custom_scalar_attribute_array("source")
    return {
        "vertices": np.asarray(mesh.vertex_matrix(), dtype=np.float64),
        "tris": mesh.face_matrix().astype(np.int64),
        "source": np.rint(source).astype(np.int64),
        "removed": np.array(removed, dtype=np.int64).reshape(-1, 2),
    }


def write(params: dict, arrays: dict) -> dict:
    """Save ``vertices`` / ``tris`` (and ``corner_uvs``, an optional texture name) to a file."""
    import pymeshlab  # heavy: only in the worker process, for the one op it runs

    kwargs = {}
    if "corner_uvs" in arrays:
        kwargs["w_tex_coords_matrix"] = arrays["corner_uvs"]
    mesh = pymeshlab.Mesh(
        vertex_matrix=arrays["vertices"], face_matrix=arrays["tris"].astype(np.int32), **kwargs
    )
    ms = pymeshlab.MeshSet()
    ms.add_mesh(mesh, "mesh")
    path = os.path.abspath(params["path"])
    if params.get("texture"):
        os.chdir(os.path.dirname(path))  # MeshLab looks the texture up from the working folder
        ms.set_texture_per_mesh(textname=params["texture"])
    ms.save_current_mesh(path, save_textures=False)
    return {}


OPS = {"read": read, "clean": clean, "write": write}


def main(argv: list[str]) -> int:
    """Answer one request; 0 when the result holds the op's arrays, 1 when it holds an error."""
    ap = argparse.ArgumentParser(
        prog="python -m stages.mesh.meshlab_worker",
        description="Run one pymeshlab request (read, clean or write a mesh) for "
        "stages.mesh.meshlab, in a process of its own.",
    )
    ap.add_argument("request", help="the request .npz (op, params, arrays)")
    ap.add_argument("result", help="the result .npz to write (arrays, or an error)")
    args = ap.parse_args(argv)
    request, result = args.request, args.result
    with np.load(request, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    op = str(arrays.pop("op"))
    params = json.loads(str(arrays.pop("params")))
    try:
        out = OPS[op](params, arrays)
    except Exception as exc:  # noqa: BLE001 - every failure goes back to the parent
        bad_file = isinstance(exc, Refused) or type(exc).__name__ == "PyMeshLabException"
        kind = "input" if bad_file else "internal"
        text = " ".join(str(exc).split()) if kind == "input" else traceback.format_exc()
        np.savez(result, error=np.array(text), kind=np.array(kind))
        return 1
    np.savez(result, **out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
