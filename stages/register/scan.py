"""Reading and validating one raw scan folder: mesh, textures and optional landmarks.

Layout: ``<scan_dir>/scan.obj`` (or ``scan.ply``, ``scan.glb``, ``scan.gltf``; ``scan.off`` and
``scan.stl`` are read but carry no UVs; :mod:`stages.mesh.meshlab`), ``albedo.<ext>`` (RGB: EXR
or float TIFF as linear values; 8- or 16-bit PNG, JPEG or TIFF as sRGB, decoded to linear on
reading; without one, the base colour image a glTF or GLB mesh embeds, else the texture image
the mesh's material names),
``displacement.<ext>`` (one channel, model units along the normal, + outward) and an optional
``landmarks.json`` ``{"convention": "ibug68", "points": [[x, y, z], ...68]}`` in the scan frame
(or ``landmarks.pp``, MeshLab's picked points, or ``landmarks.txt`` / ``.csv``, one point per
line: :func:`read_landmarks`),
an optional ``edit_mask.<ext>`` in the scan's atlas (the artist's edit layer: texels to
repair, any nonzero first channel; usually only beside the neutral scan), and an optional
``scan.json`` (:mod:`stages.register.metadata`: units, axes, colour spaces, the displacement's
unit, scale and midlevel).
Before the checks, pymeshlab's clean-up filters repair the mesh's triangles (duplicate and
unreferenced vertices, duplicate and zero-area faces, non-manifold edges; :attr:`Scan.cleanup`).
Every problem is one :class:`stages.errors.InputError` naming the file.
"""

from __future__ import annotations

import json
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from stages.errors import InputError
from stages.imageio import is_display_encoded, read_image
from stages.mesh.gltf import embedded_base_colour
from stages.mesh.meshlab import (
    NO_UV_EXTENSIONS,
    SCAN_MESH_EXTENSIONS,
    clean_triangles,
    describe_cleanup,
    read_scan_mesh,
)
from stages.mesh.topology import edge_face_counts

from .metadata import ScanMetadata, read_metadata

__all__ = ["Scan", "check_atlas_uvs", "find_file", "load_scan", "read_landmarks"]

#: Scan mesh names, in the order they are looked for (lower-case extensions first).
MESH_NAMES = tuple(f"scan{e}" for e in SCAN_MESH_EXTENSIONS) + tuple(
    f"scan{e.upper()}" for e in SCAN_MESH_EXTENSIONS
)
TEXTURE_EXTENSIONS = (".exr", ".tif", ".tiff", ".png", ".jpg", ".jpeg")


@dataclass
class Scan:
    """One raw scan in its own frame and topology.

    Attributes
    ----------
    vertices : (N, 3) float64
        Scan frame.
    tris : (K, 3) int64
        Triangles (polygons fan-triangulated, degenerate ones dropped).
    uvs : (T, 2) float64
        The scan's own atlas (tile 1001).
    uv_tris : (K, 3) int64
        UV index of every triangle corner.
    albedo : (H, W, 3) float32
    displacement : (H', W') float32
    landmarks : (68, 3) float64 or None
        Scan frame.
    edit : (H'', W'') float32 or None
        The artist's edit layer in [0, 1] (1 = repair this texel).
    paths : dict of str -> str
        ``mesh``, ``albedo``, ``displacement``, ``landmarks``, ``edit`` and ``metadata`` (when
        present).
    meta : ScanMetadata or None
        ``scan.json`` (or its defaults). The vertices and landmarks are already turned into the
        model's axes, the albedo is linear and the displacement decoded (midlevel, scale); its
        unit is converted when baking.
    cleanup : dict of str -> int
        What pymeshlab's clean-up removed (:func:`stages.mesh.meshlab.clean_triangles`):
        ``duplicate_vertices``, ``duplicate_faces``, ``zero_area_faces``,
        ``non_manifold_faces``, ``unreferenced_vertices``; all 0 for a clean mesh.
    """

    vertices: np.ndarray
    tris: np.ndarray
    uvs: np.ndarray
    uv_tris: np.ndarray
    albedo: np.ndarray
    displacement: np.ndarray
    landmarks: np.ndarray | None = None
    edit: np.ndarray | None = None
    paths: dict = field(default_factory=dict)
    meta: ScanMetadata | None = None
    cleanup: dict = field(default_factory=dict)


#: How far (in UV units) a scan UV may lie outside [0, 1] (rounding of an atlas edge).
UV_TOLERANCE = 1e-3


def check_atlas_uvs(uv: np.ndarray, path) -> None:
    """Refuse UVs (M, 2) outside the scan's own atlas, the unit square of tile 1001.

    The scan's textures are one image over [0, 1]; a UV outside it (an atlas scaled or moved
    into another UDIM tile) samples the image's clamped border, and the bake comes out black.
    """
    uv = np.asarray(uv, dtype=np.float64)
    out = ((uv < -UV_TOLERANCE) | (uv > 1 + UV_TOLERANCE)).any(axis=1)
    if not out.any():
        return
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    tiles = np.unique(1001 + np.floor(uv[out, 0]) + 10 * np.floor(uv[out, 1])).astype(int)
    shown = ", ".join(str(t) for t in tiles[:4]) + (", ..." if len(tiles) > 4 else "")
    raise InputError(
        f"scan UVs lie outside the atlas [0, 1] of its textures: {int(out.sum())} of {len(uv)} "
        f"UV corners (u in [{lo[0]:.4g}, {hi[0]:.4g}], v in [{lo[1]:.4g}, {hi[1]:.4g}], UDIM "
        f"tile(s) {shown}); the albedo and displacement images are the scan's tile 1001",
        path,
    )


def find_file(folder: str, stem: str, extensions=TEXTURE_EXTENSIONS) -> str:
    """The first ``<folder>/<stem><ext>`` that exists; InputError naming the folder if none."""
    for ext in extensions:
        p = os.path.join(folder, stem + ext)
        if os.path.exists(p):
            return p
    raise InputError(
        f"no {stem} file ({', '.join(stem + e for e in extensions)}) in the scan folder", folder
    )


#: Landmark files a scan folder may hold, in the order they are looked for.
LANDMARK_NAMES = ("landmarks.json", "landmarks.pp", "landmarks.txt", "landmarks.csv")


def _landmark_points(path: str) -> list:
    """The points of a landmark file, by its format (see :func:`read_landmarks`)."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".pp":
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise InputError(f"cannot read MeshLab picked points ({exc})", path) from exc
        points = [p for p in root.iter("point") if p.get("active", "1") != "0"]
        try:
            return [[float(p.get(k)) for k in ("x", "y", "z")] for p in points]
        except (TypeError, ValueError) as exc:
            raise InputError(f"a picked point lacks a numeric x, y or z ({exc})", path) from None
    if ext in (".txt", ".csv"):
        try:
            with open(path, encoding="utf-8") as fh:
                rows = [ln.replace(",", " ").split() for ln in fh]
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read the landmark file ({exc})", path) from exc
        rows = [r for r in rows if r and not r[0].startswith("#")]
        try:
            return [[float(x) for x in r] for r in rows]
        except ValueError as exc:
            raise InputError(f"landmark rows must be 3 numbers each ({exc})", path) from None
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read landmarks JSON ({exc})", path) from exc
    if not isinstance(data, dict) or "points" not in data:
        raise InputError('landmarks JSON must be an object with a "points" list', path)
    conv = data.get("convention", "ibug68")
    if conv != "ibug68":
        raise InputError(f'landmark convention {conv!r} is not supported (only "ibug68")', path)
    return data["points"]


def read_landmarks(path: str) -> np.ndarray:
    """Read a scan's 68 finite 3D landmarks (iBUG-68 order), in the scan frame.

    Formats, by extension: ``landmarks.json`` (``{"convention": "ibug68", "points": [[x, y, z],
    ...]}``), ``landmarks.pp`` (MeshLab's PickedPoints XML: the active ``<point x= y= z=>``
    entries in file order) and ``landmarks.txt`` / ``landmarks.csv`` (one point per line, three
    numbers separated by spaces or commas; ``#`` starts a comment line).

    Returns
    -------
    (68, 3) float64
    """
    pts = _landmark_points(path)
    try:
        pts = np.asarray(pts, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"landmark points are not numeric ({exc})", path) from exc
    if pts.ndim != 2 or pts.shape != (68, 3):
        raise InputError(
            f"expected 68 landmark points of 3 coordinates, got shape {pts.shape}", path
        )
    if not np.isfinite(pts).all():
        raise InputError("landmark points hold NaN or infinite values", path)
    return pts


def _read_texture(path: str, what: str, allowed: tuple[int, ...]) -> np.ndarray:
    img = read_image(path)
    if img.shape[2] not in allowed:
        want = " or ".join(str(a) for a in allowed)
        raise InputError(f"{what} texture must have {want} channels, found {img.shape[2]}", path)
    if min(img.shape[:2]) < 2:
        raise InputError(f"{what} texture is too small ({img.shape[0]}x{img.shape[1]})", path)
    return img


def _find_mesh(scan_dir: str) -> str:
    """The scan folder's mesh file: the first of :data:`MESH_NAMES` that exists."""
    for name in MESH_NAMES:
        if os.path.exists(os.path.join(scan_dir, name)):
            return os.path.join(scan_dir, name)
    others = ", ".join("scan" + e for e in SCAN_MESH_EXTENSIONS[2:])
    raise InputError(f"no scan.obj or scan.ply (nor {others}) in the scan folder", scan_dir)


def _check_manifold(tris: np.ndarray, n_vertices: int, mesh_path: str, repaired: bool) -> None:
    e, counts = edge_face_counts(tris, n_vertices)
    over = counts > 2
    if over.any():
        a, b = e[np.argmax(over)]
        raise InputError(
            f"scan mesh is non-manifold: {int(over.sum())} edges are shared by more than "
            f"two faces (first: vertices {a}-{b}, {int(counts[over].max())} faces at most)"
            + (" after pymeshlab's repair" if repaired else ""),
            mesh_path,
        )


def _read_geometry(mesh_path: str, check_manifold: bool, progress):
    """The scan mesh's vertices, triangles, UVs, UV triangles, texture name and clean-up report.

    Polygons are fan-triangulated, MeshLab's clean-up runs (:func:`clean_triangles`), and the
    triangles that are still degenerate (a corner repeated, or nearly no area) are dropped.
    """
    mesh = read_scan_mesh(mesh_path)
    v = mesh.vertices
    if not np.isfinite(v).all():
        bad = int(np.argmin(np.isfinite(v).all(axis=1)))
        raise InputError(f"scan vertex {bad} has NaN or infinite coordinates", mesh_path)
    if len(mesh.faces) == 0:
        raise InputError("scan mesh has no faces", mesh_path)
    if mesh.uvs is None or mesh.uv_faces is None:
        hint = ""
        if os.path.splitext(mesh_path)[1].lower() in NO_UV_EXTENSIONS:
            hint = " (an STL or OFF file gives none: use OBJ, PLY, glTF or GLB)"
        raise InputError(f"scan mesh has no texture coordinates (UVs){hint}", mesh_path)
    tris = mesh.faces.triangulate()
    uv_tris = mesh.uv_faces.triangulate()
    if len(tris) == 0:
        raise InputError("scan mesh has no polygons with 3 or more corners", mesh_path)
    if not np.isfinite(mesh.uvs).all():
        raise InputError("scan UVs hold NaN or infinite values", mesh_path)
    v, tris, uv_tris, cleanup = clean_triangles(v, tris, uv_tris, mesh_path)
    if any(cleanup.values()):
        progress(f"scan {mesh_path}: pymeshlab clean-up {describe_cleanup(cleanup)}")
    p = v[tris]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    distinct = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])
    keep = distinct & (area2 > 1e-14 * max(float(np.ptp(v, axis=0).max()), 1e-30) ** 2)
    tris, uv_tris = tris[keep], uv_tris[keep]
    if len(tris) == 0:
        raise InputError("scan mesh has only degenerate triangles", mesh_path)
    check_atlas_uvs(mesh.uvs[uv_tris.reshape(-1)], mesh_path)
    if check_manifold:
        _check_manifold(tris, len(v), mesh_path, cleanup["non_manifold_faces"] > 0)
    return v, tris, mesh.uvs, uv_tris, mesh.texture, cleanup


def _has_albedo_file(scan_dir: str) -> bool:
    """Whether the folder holds ``albedo.<ext>`` in one of the texture formats."""
    return any(os.path.exists(os.path.join(scan_dir, "albedo" + e)) for e in TEXTURE_EXTENSIONS)


def _albedo_path(scan_dir: str, mesh_path: str, texture: str | None) -> str:
    """``albedo.<ext>`` of the folder, else the texture the mesh's material names."""
    if _has_albedo_file(scan_dir):
        return find_file(scan_dir, "albedo")
    if texture:
        path = os.path.join(os.path.dirname(mesh_path), texture)
        if os.path.isfile(path):
            return path
        wanted = ", ".join("albedo" + e for e in TEXTURE_EXTENSIONS)
        raise InputError(
            f"no albedo file ({wanted}) in the scan folder, and the texture {texture!r} that "
            f"the material of {os.path.basename(mesh_path)} names does not exist",
            scan_dir,
        )
    return find_file(scan_dir, "albedo")


def _read_albedo(scan_dir: str, mesh_path: str, texture: str | None) -> tuple:
    """``(albedo image, the file it came from, whether it is display-encoded)``.

    ``albedo.<ext>`` of the folder; else the base colour image a glTF/GLB mesh embeds; else the
    texture file the mesh's material names.
    """
    if not _has_albedo_file(scan_dir) and mesh_path.endswith((".glb", ".gltf")):
        embedded = embedded_base_colour(mesh_path)
        if embedded is not None:
            data, ext = embedded
            with tempfile.TemporaryDirectory(prefix="albedo-") as tmp:
                path = os.path.join(tmp, "albedo" + ext)
                with open(path, "wb") as fh:
                    fh.write(data)
                try:
                    img = _read_texture(path, "albedo", (3, 4))
                except InputError as exc:
                    detail = str(exc).split(": ", 1)[-1]
                    raise InputError(f"embedded base colour image: {detail}", mesh_path) from None
            return img, mesh_path, True  # PNG or JPEG: 8-bit sRGB
    path = _albedo_path(scan_dir, mesh_path, texture)
    return _read_texture(path, "albedo", (3, 4)), path, is_display_encoded(path)


def load_scan(scan_dir, check_manifold: bool = True, progress=print) -> Scan:
    """Read and validate a scan folder.

    Parameters
    ----------
    scan_dir : path
    check_manifold : bool
        Refuse meshes with edges shared by more than two triangles that pymeshlab's repair
        left (it removes triangles until every edge has at most two).
    progress : callable
        Receives one line when the clean-up changed the mesh.

    Returns
    -------
    Scan

    Raises
    ------
    InputError
        Missing or unreadable files, a mesh without faces or UVs, non-finite vertices, a
        non-manifold mesh, UVs outside the atlas [0, 1], malformed landmarks, textures of the
        wrong channel count.
    """
    scan_dir = os.fspath(scan_dir)
    if not os.path.isdir(scan_dir):
        raise InputError("scan folder does not exist", scan_dir)
    mesh_path = _find_mesh(scan_dir)
    meta = read_metadata(scan_dir)
    v, tris, uvs, uv_tris, texture, cleanup = _read_geometry(mesh_path, check_manifold, progress)
    albedo, albedo_path, display = _read_albedo(scan_dir, mesh_path, texture)
    disp_path = find_file(scan_dir, "displacement")
    # photographs' 8-bit colour is sRGB-encoded (scan.json may say otherwise)
    albedo = meta.decode_albedo(albedo[..., :3], display)
    disp = meta.decode_displacement(_read_texture(disp_path, "displacement", (1,))[..., 0])
    paths = {"mesh": mesh_path, "albedo": albedo_path, "displacement": disp_path}
    if meta.path is not None:
        paths["metadata"] = meta.path
    landmarks = None
    found = [n for n in LANDMARK_NAMES if os.path.exists(os.path.join(scan_dir, n))]
    if len(found) > 1:
        raise InputError(f"the scan folder holds {' and '.join(found)}: keep one", scan_dir)
    if found:
        lm_path = os.path.join(scan_dir, found[0])
        landmarks = read_landmarks(lm_path)
        paths["landmarks"] = lm_path
    turn = meta.rotation()
    if not np.array_equal(turn, np.eye(3)):  # scan.json: other axes than the model's
        v = np.asarray(v, dtype=np.float64) @ turn.T
        landmarks = None if landmarks is None else landmarks @ turn.T
    edit = None
    if any(os.path.exists(os.path.join(scan_dir, "edit_mask" + e)) for e in TEXTURE_EXTENSIONS):
        paths["edit"] = find_file(scan_dir, "edit_mask")
        edit = _read_texture(paths["edit"], "edit mask", (1, 2, 3, 4))[..., 0]
        edit = np.ascontiguousarray(np.clip(edit, 0.0, 1.0))
    return Scan(
        vertices=np.asarray(v, dtype=np.float64),
        tris=tris,
        uvs=np.asarray(uvs, dtype=np.float64),
        uv_tris=uv_tris,
        albedo=np.ascontiguousarray(albedo),
        displacement=np.ascontiguousarray(disp),
        landmarks=landmarks,
        edit=edit,
        paths=paths,
        meta=meta,
        cleanup=cleanup,
    )
