"""The face model every stage reads: template, linear bases, landmarks, eyelids, regions, UVs.

A :class:`FaceModel` is a linear model ``v = template + sum_i a_i I_i + sum_j w_j X_j`` over a
fixed polygon topology with a UV layout that may span several UDIM tiles. It is written once by
``stages.facemodel`` as ``results/model/face_model.npz`` and every later stage reads only that
file through :func:`load`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from stages.errors import InputError
from stages.io import atomic_path
from stages.mesh import Mesh, Polygons, edges

#: Region names every face model defines (boolean masks over vertices).
REGION_NAMES = ("face", "hockey", "neck", "eyes", "lips", "brows", "skin")
#: Eyelid polyline names: vertex index chains ordered from the inner to the outer eye corner.
EYELID_NAMES = ("upper_L", "lower_L", "upper_R", "lower_R")
#: Suffix ``_L`` is the subject's left (ICT-FaceKit and ARKit convention): +x in model space.
FORMAT_VERSION = 1


@dataclass
class FaceModel:
    """A linear face model over one polygon topology.

    Attributes
    ----------
    name : str
        Model name (``demo``, ``ict``, ...).
    template : (V, 3) float64
        Neutral mean shape.
    faces : Polygons
        Polygon faces (any size), vertex indices.
    uvs : (T, 2) float64
        UV coordinates; UDIM tile ``1001 + floor(u) + 10 * floor(v)``.
    uv_faces : Polygons
        UV indices per face corner, same sizes as ``faces``.
    identity_basis : (I, V, 3) float32
        Identity shape deltas (one unit coefficient = one mode).
    identity_names : list of str
    expression_basis : (X, V, 3) float32
        Expression blendshape deltas, weight 1 = full shape.
    expression_names : list of str
        ARKit/ICT style names (``eyeBlink_L``, ``jawOpen``, ...).
    landmarks : (68,) int64
        iBUG 68-point landmark vertex indices.
    eyelids : dict of str -> (n,) int64
        ``upper_L``, ``lower_L``, ``upper_R``, ``lower_R`` vertex chains, inner to outer corner.
    regions : dict of str -> (V,) bool
        Vertex masks named in :data:`REGION_NAMES`.
    face_materials : (F,) int64
        Material index per face into ``materials``.
    materials : list of str
    skin_materials : list of str
        Materials that carry skin textures (get wrinkle maps).
    meta : dict
        Free-form provenance (source path, units, build parameters).
    """

    name: str
    template: np.ndarray
    faces: Polygons
    uvs: np.ndarray
    uv_faces: Polygons
    identity_basis: np.ndarray
    identity_names: list
    expression_basis: np.ndarray
    expression_names: list
    landmarks: np.ndarray
    eyelids: dict
    regions: dict
    face_materials: np.ndarray
    materials: list
    skin_materials: list
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.template = np.asarray(self.template, dtype=np.float64)
        V = self.n_vertices
        if self.template.ndim != 2 or self.template.shape[1] != 3:
            raise ValueError(f"template must be (V, 3), got {self.template.shape}")
        self.identity_basis = np.asarray(self.identity_basis, dtype=np.float32).reshape(-1, V, 3)
        self.expression_basis = np.asarray(self.expression_basis, dtype=np.float32).reshape(
            -1, V, 3
        )
        self.identity_names = [str(n) for n in self.identity_names]
        self.expression_names = [str(n) for n in self.expression_names]
        if len(self.identity_names) != len(self.identity_basis):
            raise ValueError("identity_names and identity_basis differ in length")
        if len(self.expression_names) != len(self.expression_basis):
            raise ValueError("expression_names and expression_basis differ in length")
        if len(set(self.expression_names)) != len(self.expression_names):
            raise ValueError("expression names are not unique")
        self.landmarks = np.asarray(self.landmarks, dtype=np.int64)
        if self.landmarks.shape != (68,):
            raise ValueError(f"landmarks must be 68 vertex indices, got {self.landmarks.shape}")
        self.eyelids = {k: np.asarray(self.eyelids[k], dtype=np.int64) for k in EYELID_NAMES}
        missing = [r for r in REGION_NAMES if r not in self.regions]
        if missing:
            raise ValueError(f"regions missing: {missing}")
        self.regions = {k: np.asarray(v, dtype=bool) for k, v in self.regions.items()}
        for k, v in self.regions.items():
            if v.shape != (V,):
                raise ValueError(f"region {k!r} must be a (V,) mask, got {v.shape}")
        self.uvs = np.asarray(self.uvs, dtype=np.float64)
        self.face_materials = np.asarray(self.face_materials, dtype=np.int64)
        if len(self.face_materials) != len(self.faces):
            raise ValueError("face_materials must have one entry per face")
        for arr in (self.landmarks, *self.eyelids.values()):
            if arr.size and (arr.min() < 0 or arr.max() >= V):
                raise ValueError("landmark or eyelid index out of range")
        self._edges = None

    # ------------------------------------------------------------------ shape
    @property
    def n_vertices(self) -> int:
        return int(self.template.shape[0])

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected edges of the polygon topology."""
        if self._edges is None:
            self._edges = edges(self.faces)
        return self._edges

    def expression_index(self, name: str) -> int:
        try:
            return self.expression_names.index(name)
        except ValueError:
            raise InputError(
                f"unknown expression shape {name!r}; the {self.name} model has: "
                + ", ".join(self.expression_names)
            ) from None

    def _coefficients(self, coeffs, names: Sequence[str], kind: str) -> np.ndarray:
        n = len(names)
        if coeffs is None:
            return np.zeros(n, dtype=np.float64)
        if isinstance(coeffs, Mapping):
            out = np.zeros(n, dtype=np.float64)
            for key, w in coeffs.items():
                if key not in names:
                    raise InputError(
                        f"unknown {kind} {key!r}; the {self.name} model has: " + ", ".join(names)
                    )
                out[names.index(key)] = float(w)
            return out
        arr = np.asarray(coeffs, dtype=np.float64)
        if arr.shape[-1] != n:
            raise ValueError(f"{kind} coefficients must have length {n}, got shape {arr.shape}")
        return arr

    def vertices(self, identity=None, expression=None) -> np.ndarray:
        """Model vertices for identity and expression coefficients.

        Parameters
        ----------
        identity : None, (..., I) array_like or dict of name -> weight
        expression : None, (..., X) array_like or dict of name -> weight
            Leading axes broadcast, giving a batch of meshes.

        Returns
        -------
        (..., V, 3) float64
        """
        a = self._coefficients(identity, self.identity_names, "identity mode")
        w = self._coefficients(expression, self.expression_names, "expression shape")
        out = self.template + np.tensordot(a, self.identity_basis, axes=([-1], [0]))
        return out + np.tensordot(w, self.expression_basis, axes=([-1], [0]))

    # ------------------------------------------------------------------ uv
    @property
    def face_tiles(self) -> np.ndarray:
        """(F,) int64 UDIM tile of every face (from the mean UV of its corners)."""
        corner_uv = self.uvs[self.uv_faces.indices]
        sums = np.add.reduceat(corner_uv, self.uv_faces.offsets[:-1], axis=0)
        mean = sums / self.uv_faces.sizes[:, None]
        return (1001 + np.floor(mean[:, 0]) + 10 * np.floor(mean[:, 1])).astype(np.int64)

    @property
    def skin_tiles(self) -> list:
        """Sorted UDIM tiles used by skin materials."""
        skin = np.isin(np.asarray(self.materials)[self.face_materials], self.skin_materials)
        return sorted(int(t) for t in np.unique(self.face_tiles[skin]))

    def mesh(self, vertices=None) -> Mesh:
        """The model as a :class:`stages.mesh.Mesh` (template or given vertices)."""
        return Mesh(
            vertices=self.template if vertices is None else np.asarray(vertices, dtype=np.float64),
            faces=self.faces,
            uvs=self.uvs,
            uv_faces=self.uv_faces,
            face_materials=self.face_materials,
            materials=list(self.materials),
        )

    # ------------------------------------------------------------------ io
    def save(self, path) -> None:
        """Write the model as a compressed ``.npz`` atomically."""
        arrays = {
            "template": self.template,
            "faces_indices": self.faces.indices,
            "faces_offsets": self.faces.offsets,
            "uvs": self.uvs,
            "uv_faces_indices": self.uv_faces.indices,
            "uv_faces_offsets": self.uv_faces.offsets,
            "identity_basis": self.identity_basis,
            "expression_basis": self.expression_basis,
            "landmarks": self.landmarks,
            "face_materials": self.face_materials,
        }
        for k in EYELID_NAMES:
            arrays[f"eyelid_{k}"] = self.eyelids[k]
        for k, v in self.regions.items():
            arrays[f"region_{k}"] = v
        header = {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "identity_names": self.identity_names,
            "expression_names": self.expression_names,
            "materials": list(self.materials),
            "skin_materials": list(self.skin_materials),
            "regions": list(self.regions),
            "meta": self.meta,
        }
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)


def load(path) -> FaceModel:
    """Read a face model written by :meth:`FaceModel.save`."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("face model file does not exist", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        header = json.loads(bytes(data["header"]).decode())
    except Exception as exc:  # noqa: BLE001 - any failure means an unreadable model file
        raise InputError(f"not a readable face model .npz ({exc})", path) from exc
    if header.get("format_version") != FORMAT_VERSION:
        raise InputError(
            f"face model format {header.get('format_version')} is not {FORMAT_VERSION}", path
        )
    return FaceModel(
        name=header["name"],
        template=data["template"],
        faces=Polygons(data["faces_indices"], data["faces_offsets"]),
        uvs=data["uvs"],
        uv_faces=Polygons(data["uv_faces_indices"], data["uv_faces_offsets"]),
        identity_basis=data["identity_basis"],
        identity_names=header["identity_names"],
        expression_basis=data["expression_basis"],
        expression_names=header["expression_names"],
        landmarks=data["landmarks"],
        eyelids={k: data[f"eyelid_{k}"] for k in EYELID_NAMES},
        regions={k: data[f"region_{k}"] for k in header["regions"]},
        face_materials=data["face_materials"],
        materials=header["materials"],
        skin_materials=header["skin_materials"],
        meta=header.get("meta", {}),
    )


def eye_aperture(vertices: np.ndarray, model: FaceModel, side: str, samples: int = 9) -> np.ndarray:
    """Mean gap between the upper and lower eyelid of one eye.

    Both lid polylines run from the inner to the outer corner; each is resampled at ``samples``
    interior points by normalised arc length and the mean distance between matching points is
    returned.

    Parameters
    ----------
    vertices : (..., V, 3) float
    side : ``"L"`` or ``"R"`` (subject's left / right)

    Returns
    -------
    (...,) float
    """
    up = resample_polyline(vertices[..., model.eyelids[f"upper_{side}"], :], samples)
    lo = resample_polyline(vertices[..., model.eyelids[f"lower_{side}"], :], samples)
    return np.linalg.norm(up - lo, axis=-1).mean(axis=-1)


def resample_polyline(points: np.ndarray, samples: int) -> np.ndarray:
    """Resample an open polyline at ``samples`` interior points of normalised arc length.

    Parameters
    ----------
    points : (..., n, d) float

    Returns
    -------
    (..., samples, d) float
    """
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=-2), axis=-1)
    cum = np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)
    total = cum[..., -1:]
    s = np.linspace(0, 1, samples + 2)[1:-1] * total  # (..., samples)
    flat_cum = cum.reshape(-1, cum.shape[-1])
    flat_s = s.reshape(-1, samples)
    flat_p = points.reshape(-1, *points.shape[-2:])
    # segment index of every sample: how many cumulative lengths lie at or below it, minus one
    idx = (flat_cum[:, None, :] <= flat_s[:, :, None]).sum(axis=-1) - 1
    idx = np.clip(idx, 0, points.shape[-2] - 2)
    rows = np.arange(len(flat_p))[:, None]
    c0 = flat_cum[rows, idx]
    c1 = flat_cum[rows, idx + 1]
    f = ((flat_s - c0) / np.maximum(c1 - c0, 1e-12))[..., None]
    out = flat_p[rows, idx] * (1 - f) + flat_p[rows, idx + 1] * f
    return out.reshape(*points.shape[:-2], samples, points.shape[-1])
