"""Loader for the ICT-FaceKit face model (MIT licence) from its upstream folder layout.

Reads ``<root>/FaceXModel/generic_neutral_mesh.obj`` (topology, UVs, materials), one OBJ per
expression named in ``vertex_indices.json`` and ``identity*.obj`` (stored as deltas from the
neutral), the 68 landmark vertices from ``vertex_indices.json``, and derives eyelid chains and
regions. The files are read in place and never copied.

Upstream sub-meshes (README of ICT-FaceKit): the face is vertices 0-9408 (material ``M_Face``,
UDIM 1001), head and neck 9409-11247 (``M_BackHead``, UDIM 1002); the rest are sockets, teeth,
eyes and lashes.
"""

from __future__ import annotations

import glob
import json
import os
import time

import numpy as np

from stages.errors import InputError
from stages.facemodel.model import FaceModel
from stages.facemodel.regions import eyelid_chains, landmark_regions
from stages.mesh import edges as mesh_edges
from stages.mesh import read_obj

FACE_VERTICES = 9409  # vertices 0..9408: the face area
SKIN_VERTICES = 11248  # plus head and neck 9409..11247
SKIN_MATERIALS = ["M_Face", "M_BackHead"]


def _model_dir(root: str) -> str:
    root = os.fspath(root)
    folder = (
        os.path.join(root, "FaceXModel")
        if os.path.isdir(os.path.join(root, "FaceXModel"))
        else root
    )
    neutral = os.path.join(folder, "generic_neutral_mesh.obj")
    if not os.path.exists(neutral):
        raise InputError(
            "ICT-FaceKit model not found: expected FaceXModel/generic_neutral_mesh.obj "
            "(set model.path in the config to the ICT-FaceKit folder)",
            root,
        )
    return folder


def load_ict(root, expressions=None, progress=print) -> FaceModel:
    """Build a :class:`FaceModel` from an ICT-FaceKit folder.

    Parameters
    ----------
    root : path
        The ICT-FaceKit folder (holding ``FaceXModel/``) or ``FaceXModel`` itself.
    expressions : list of str, optional
        Subset of expression names to load (default: all in ``vertex_indices.json``).
    progress : callable
        Receives one line per step.
    """
    start = time.perf_counter()
    folder = _model_dir(root)
    index_path = os.path.join(folder, "vertex_indices.json")
    try:
        with open(index_path) as fh:
            index = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read the ICT vertex index file ({exc})", index_path) from exc
    neutral = read_obj(os.path.join(folder, "generic_neutral_mesh.obj"))
    V = neutral.n_vertices
    names = list(index["expressions"]) if expressions is None else list(expressions)
    unknown = sorted(set(names) - set(index["expressions"]))
    if unknown:
        raise InputError(f"unknown ICT expression(s) {unknown}", index_path)

    def deltas(paths, kind):
        out = np.empty((len(paths), V, 3), dtype=np.float32)
        for i, path in enumerate(paths):  # one file per shape
            verts = read_obj(path, vertices_only=True).vertices
            if verts.shape != (V, 3):
                raise InputError(
                    f"{kind} shape has {len(verts)} vertices, the neutral mesh has {V}", path
                )
            out[i] = verts - neutral.vertices
        progress(f"ict: read {len(paths)} {kind} shapes")
        return out

    expr = deltas([os.path.join(folder, f"{n}.obj") for n in names], "expression")
    id_paths = sorted(glob.glob(os.path.join(folder, "identity[0-9]*.obj")))
    if not id_paths:
        raise InputError("no identity*.obj shapes found", folder)
    ident = deltas(id_paths, "identity")
    landmarks = np.asarray(index["idx_to_landmark_verts"], dtype=np.int64)

    face = np.zeros(V, bool)
    face[:FACE_VERTICES] = True
    skin = np.zeros(V, bool)
    skin[:SKIN_VERTICES] = True
    regions = landmark_regions(neutral.vertices, landmarks, face, skin)
    # eyelids: edge paths through the lid landmarks, on the face surface
    eyelids = eyelid_chains(neutral.vertices, mesh_edges(neutral.faces), landmarks, allowed=face)
    model = FaceModel(
        name="ict",
        template=neutral.vertices,
        faces=neutral.faces,
        uvs=neutral.uvs,
        uv_faces=neutral.uv_faces,
        identity_basis=ident,
        identity_names=[os.path.splitext(os.path.basename(p))[0] for p in id_paths],
        expression_basis=expr,
        expression_names=names,
        landmarks=landmarks,
        eyelids=eyelids,
        regions=regions,
        face_materials=neutral.face_materials,
        materials=list(neutral.materials),
        skin_materials=SKIN_MATERIALS,
        meta={"source": "ICT-FaceKit", "units": "cm", "licence": "MIT"},
    )
    progress(f"ict: {V} vertices, {len(names)} expressions in {time.perf_counter() - start:.1f} s")
    return model
