"""Polygon faces of any size and the :class:`Mesh` container.

Faces are stored in compressed-sparse-row form (:class:`Polygons`): one flat array of corner
indices and an offsets array, so triangles, quads and n-gons live side by side without padding
and every operation stays vectorised.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np


def _int_array(values, name: str) -> np.ndarray:
    """``values`` as a contiguous 1-D int64 array, refusing non-integral input."""
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.dtype.kind not in "iub":
        if arr.size == 0:
            arr = arr.astype(np.int64)
        elif arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


class Polygons:
    """Polygon faces of any size in CSR form.

    Face ``i`` has the corners ``indices[offsets[i]:offsets[i + 1]]``.

    Parameters
    ----------
    indices : (N,) int
        Flat corner indices of all faces, face after face.
    offsets : (F + 1,) int
        Start of every face in ``indices``; ``offsets[0] == 0``, ``offsets[-1] == N`` and
        non-decreasing.

    Raises
    ------
    ValueError
        When the arrays are not 1-D integers, ``offsets`` is not a valid non-decreasing
        partition of ``indices``, or an index is negative.
    """

    __slots__ = ("indices", "offsets")
    __hash__ = None  # mutable arrays: equality is by value, so no hashing

    def __init__(self, indices, offsets):
        indices = _int_array(indices, "indices")
        offsets = _int_array(offsets, "offsets")
        if offsets.size == 0:
            raise ValueError("offsets must have at least one entry (offsets[0] == 0)")
        if offsets[0] != 0:
            raise ValueError(f"offsets[0] must be 0, got {offsets[0]}")
        if offsets[-1] != indices.size:
            raise ValueError(
                f"offsets[-1] must equal the number of corners {indices.size}, got {offsets[-1]}"
            )
        if offsets.size > 1 and np.any(np.diff(offsets) < 0):
            raise ValueError("offsets must be non-decreasing")
        if indices.size and indices.min() < 0:
            raise ValueError(f"corner indices must be >= 0, found {indices.min()}")
        self.indices = indices
        self.offsets = offsets

    # ------------------------------------------------------------ construction
    @classmethod
    def from_list(cls, faces: Sequence[Sequence[int]]) -> Polygons:
        """Build from a sequence of corner sequences, e.g. ``[[0, 1, 2], [2, 1, 3, 4]]``."""
        sizes = np.fromiter((len(f) for f in faces), dtype=np.int64, count=len(faces))
        offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        if offsets[-1]:
            indices = np.concatenate([np.asarray(f, dtype=np.int64).ravel() for f in faces])
        else:
            indices = np.zeros(0, dtype=np.int64)
        return cls(indices, offsets)

    @classmethod
    def from_array(cls, faces) -> Polygons:
        """Build from an (F, k) int array of equal-size faces."""
        arr = np.asarray(faces)
        if arr.ndim != 2:
            raise ValueError(f"faces array must be 2-D (F, k), got shape {arr.shape}")
        n_faces, k = arr.shape
        return cls(arr.reshape(-1), np.arange(n_faces + 1, dtype=np.int64) * k)

    @classmethod
    def empty(cls) -> Polygons:
        """No faces."""
        return cls(np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64))

    @classmethod
    def coerce(cls, faces) -> Polygons:
        """``faces`` itself when it is a :class:`Polygons`, else ``from_array`` / ``from_list``."""
        if isinstance(faces, Polygons):
            return faces
        if isinstance(faces, np.ndarray):
            return cls.from_array(faces)
        return cls.from_list(faces)

    # ------------------------------------------------------------ basics
    @property
    def sizes(self) -> np.ndarray:
        """(F,) int64 number of corners of every face."""
        return np.diff(self.offsets)

    @property
    def n_corners(self) -> int:
        """Total number of corners N."""
        return int(self.indices.size)

    def __len__(self) -> int:
        return int(self.offsets.size - 1)

    def __getitem__(self, key):
        """Face ``key`` as a (k,) view for an integer; a :class:`Polygons` subset otherwise.

        A slice, an integer array or a boolean mask of length F selects faces (in the given
        order) and returns them as a new :class:`Polygons`.
        """
        n_faces = len(self)
        if isinstance(key, (int, np.integer)):
            i = int(key)
            if i < 0:
                i += n_faces
            if not 0 <= i < n_faces:
                raise IndexError(f"face {key} out of range for {n_faces} faces")
            return self.indices[self.offsets[i] : self.offsets[i + 1]]
        sel = np.arange(n_faces)[key]
        sizes = self.sizes[sel]
        offsets = np.zeros(sel.size + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        # corner c of the new face j comes from offsets_old[sel[j]] + (c - offsets_new[j])
        src = np.repeat(self.offsets[sel] - offsets[:-1], sizes) + np.arange(offsets[-1])
        return Polygons(self.indices[src], offsets)

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(np.split(self.indices, self.offsets[1:-1]) if len(self) else [])

    def __eq__(self, other) -> bool:
        if not isinstance(other, Polygons):
            return NotImplemented
        return np.array_equal(self.offsets, other.offsets) and np.array_equal(
            self.indices, other.indices
        )

    def __repr__(self) -> str:
        sizes = self.sizes
        values, counts = np.unique(sizes, return_counts=True)
        desc = ", ".join(
            f"{c} with {k} corners" for k, c in zip(values.tolist(), counts.tolist(), strict=True)
        )
        return f"Polygons({len(self)} faces: {desc or 'none'})"

    def copy(self) -> Polygons:
        """Deep copy."""
        return Polygons(self.indices.copy(), self.offsets.copy())

    def with_indices(self, indices) -> Polygons:
        """Same face structure with other corner indices, shape (N,)."""
        return Polygons(indices, self.offsets)

    # ------------------------------------------------------------ conversions
    def to_array(self) -> np.ndarray:
        """(F, k) int64 array; raises ValueError unless every face has the same size k."""
        sizes = self.sizes
        if sizes.size == 0:
            return np.zeros((0, 0), dtype=np.int64)
        if np.any(sizes != sizes[0]):
            found = ", ".join(str(int(s)) for s in np.unique(sizes))
            raise ValueError(f"faces have different sizes ({found}); cannot make an (F, k) array")
        return self.indices.reshape(len(self), int(sizes[0]))

    def corner_faces(self) -> np.ndarray:
        """(N,) int64 face index of every corner."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.sizes)

    def _fan(self) -> tuple[np.ndarray, np.ndarray]:
        """Source face (T,) and local fan step (T,) of every fan triangle."""
        n_tris = np.maximum(self.sizes - 2, 0)
        tri_face = np.repeat(np.arange(len(self), dtype=np.int64), n_tris)
        first = np.cumsum(n_tris) - n_tris
        step = np.arange(tri_face.size, dtype=np.int64) - np.repeat(first, n_tris)
        return tri_face, step

    def triangulate(self) -> np.ndarray:
        """Fan triangulation ``(c0, ci, ci+1)`` of every face.

        Faces with fewer than 3 corners contribute no triangle.

        Returns
        -------
        (T, 3) int64
            ``T = sum(max(k - 2, 0))``, triangles in face order.
        """
        tri_face, step = self._fan()
        base = self.offsets[tri_face]
        tris = np.empty((tri_face.size, 3), dtype=np.int64)
        tris[:, 0] = self.indices[base]
        tris[:, 1] = self.indices[base + step + 1]
        tris[:, 2] = self.indices[base + step + 2]
        return tris

    def triangle_faces(self) -> np.ndarray:
        """(T,) int64 source face of every triangle of :meth:`triangulate`."""
        return self._fan()[0]

    def next_corners(self) -> np.ndarray:
        """(N,) int64 position of the next corner in the same face (wrapping around)."""
        nxt = np.arange(1, self.indices.size + 1, dtype=np.int64)
        sizes = self.sizes
        nonempty = sizes > 0
        nxt[self.offsets[1:][nonempty] - 1] = self.offsets[:-1][nonempty]
        return nxt


@dataclasses.dataclass(eq=False)
class Mesh:
    """A polygon mesh with optional texture coordinates, normals, groups and materials.

    Attributes
    ----------
    vertices : (V, 3) float64
    faces : Polygons
        Vertex index of every face corner; an (F, k) int array is accepted and converted.
    uvs : (T, 2) float64 or None
        Texture coordinates, indexed by ``uv_faces`` (their own index, so seams may split UVs).
    uv_faces : Polygons or None
        Same face sizes as ``faces``. Defaults to ``faces`` when ``uvs`` has V rows.
    normals : (Nn, 3) float64 or None
    normal_faces : Polygons or None
        Same face sizes as ``faces``. Defaults to ``faces`` when ``normals`` has V rows.
    face_groups : (F,) int64 or None
        Index into ``groups`` of every face.
    groups : list of str
    face_materials : (F,) int64 or None
        Index into ``materials`` of every face.
    materials : list of str
    mtllib : str or None
        Material library named by an OBJ file.
    vertex_colors : (V, 3) float64 or None
        RGB in [0, 1].
    texture : str or None
        The texture image the file's material names, relative to the mesh file's folder: a
        PLY ``comment TextureFile`` (:func:`~stages.mesh.read_ply`), an OBJ material's
        ``map_Kd`` or a glTF base colour image (:func:`stages.mesh.meshlab.read_scan_mesh`).
    """

    vertices: np.ndarray
    faces: Polygons
    uvs: np.ndarray | None = None
    uv_faces: Polygons | None = None
    normals: np.ndarray | None = None
    normal_faces: Polygons | None = None
    face_groups: np.ndarray | None = None
    groups: list[str] = dataclasses.field(default_factory=list)
    face_materials: np.ndarray | None = None
    materials: list[str] = dataclasses.field(default_factory=list)
    mtllib: str | None = None
    vertex_colors: np.ndarray | None = None
    texture: str | None = None

    def __post_init__(self):
        self.vertices = _float_rows(self.vertices, 3, "vertices")
        self.faces = Polygons.coerce(self.faces)
        n_v = self.vertices.shape[0]
        if self.faces.indices.size and self.faces.indices.max() >= n_v:
            raise ValueError(
                f"faces refer to vertex {self.faces.indices.max()} but there are {n_v} vertices"
            )
        self.uvs, self.uv_faces = self._attribute("uvs", self.uvs, self.uv_faces, 2)
        self.normals, self.normal_faces = self._attribute(
            "normals", self.normals, self.normal_faces, 3
        )
        self.face_groups, self.groups = self._per_face("groups", self.face_groups, self.groups)
        self.face_materials, self.materials = self._per_face(
            "materials", self.face_materials, self.materials
        )
        if self.vertex_colors is not None:
            self.vertex_colors = _float_rows(self.vertex_colors, 3, "vertex_colors")
            if self.vertex_colors.shape[0] != n_v:
                raise ValueError(
                    f"vertex_colors has {self.vertex_colors.shape[0]} rows for {n_v} vertices"
                )

    def _attribute(self, name, values, faces, dim):
        """Validate a separately indexed per-corner attribute (uvs or normals)."""
        if values is None:
            if faces is not None:
                raise ValueError(f"{name} faces given without {name}")
            return None, None
        values = _float_rows(values, dim, name)
        if faces is None:
            if values.shape[0] != self.vertices.shape[0]:
                raise ValueError(
                    f"{name} has {values.shape[0]} rows, not one per vertex, "
                    "so its faces must be given"
                )
            faces = self.faces
        faces = Polygons.coerce(faces)
        if not np.array_equal(faces.offsets, self.faces.offsets):
            raise ValueError(f"{name} faces must have the same face sizes as faces")
        if faces.indices.size and faces.indices.max() >= values.shape[0]:
            raise ValueError(
                f"{name} faces refer to row {faces.indices.max()} but {name} has "
                f"{values.shape[0]} rows"
            )
        return values, faces

    def _per_face(self, name, per_face, names):
        names = [str(n) for n in names]
        if per_face is None:
            return None, names
        per_face = _int_array(np.asarray(per_face).reshape(-1), f"face_{name}")
        if per_face.size != len(self.faces):
            raise ValueError(f"face_{name} has {per_face.size} entries for {len(self.faces)} faces")
        if per_face.size and (per_face.min() < 0 or per_face.max() >= len(names)):
            raise ValueError(f"face_{name} refers to entries outside the {len(names)} {name}")
        return per_face, names

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces F."""
        return len(self.faces)

    def triangles(self) -> np.ndarray:
        """(T, 3) int64 fan triangulation of the faces."""
        return self.faces.triangulate()


def _float_rows(values, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (n, {dim}), got {arr.shape}")
    return np.ascontiguousarray(arr)
