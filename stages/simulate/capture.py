"""One simulated scan: its geometry, its tiles resampled into its own atlas, its mesh and files.

:func:`simulate_scan` writes one scan of an identity (``<scan>/`` and ``truth/<scan>/``): the
scan mesh is the true surface smoothed over :data:`~stages.simulate.tiles.MESH_DETAIL_CM` plus
sensor noise (:func:`sensor_noise`), posed rigidly; its atlas holds the measured height above
that mesh and the raw albedo.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.mesh import Mesh, write_mesh
from stages.mesh.normals import vertex_normals
from stages.uvraster import barycentric_lookup, pad_islands

from .config import ScanCapture, rng
from .fields import uv_areas, uv_tile
from .scan import apply_pose, build_geometry, random_pose
from .skin import P_SCAN
from .tiles import IdentitySkin, ScanAtlas, ScanSinks, preview_tile, scan_tile
from .truth import write_json
from .wrinkles import vertex_fields

#: Height noise of the scan mesh along its normal (cm, standard deviation): a smooth waviness
#: of 4-12 mm wavelengths (reconstruction smooths a scanner's noise over several samples). The
#: displacement map is extracted relative to that mesh, as a scanner's is, so mesh plus map is
#: the measured surface and the noise only reaches what reads the mesh alone (rigid alignment,
#: model fit).
SENSOR_NOISE_CM = 0.01
SENSOR_NOISE_WAVELENGTH_CM = (0.4, 1.2)
LANDMARK_NOISE_CM = 0.08  # per axis: about 1.4 mm in 3D
#: A scan texel belongs to the artist's edit layer when artefacts make up at least this share.
EDIT_SHARE = 0.5


@dataclass(frozen=True)
class ScanJob:
    """What every scan of one identity shares besides its skin.

    Attributes
    ----------
    identity : str
        Identity name.
    root : str
        The identity's partial folder.
    capture : ScanCapture
        How the scanner delivers each scan.
    sinks : ScanSinks
    progress : callable
        Receives one line of text per step.
    """

    identity: str
    root: str
    capture: ScanCapture
    sinks: ScanSinks
    progress: Callable


def sensor_noise(g: np.random.Generator, points: np.ndarray, sigma: float, n_waves: int = 48):
    """Smooth random height field at ``points``, (N, 3) -> (N,) float64 with std ``sigma``.

    A sum of ``n_waves`` plane waves with random directions, phases and wavelengths in
    :data:`SENSOR_NOISE_WAVELENGTH_CM` (a band-limited Gaussian field, vectorised).
    """
    direction = g.normal(size=(n_waves, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    lo, hi = SENSOR_NOISE_WAVELENGTH_CM
    k = 2.0 * np.pi / g.uniform(lo, hi, n_waves)
    phase = g.uniform(0.0, 2.0 * np.pi, n_waves)
    waves = np.cos(np.asarray(points, np.float64) @ (direction * k[:, None]).T + phase)
    return waves.sum(axis=1) * (sigma * np.sqrt(2.0 / n_waves))


def scan_texture_size(model, geo, size: int, ratio: float) -> int:
    """Texels per edge of a scan atlas for a given density relative to the model UV.

    The density ratio of a scan triangle is its texel area in the scan atlas over its texel
    area in the model's ``size`` px tiles. For each skin tile the ratio is summed over the
    scan triangles in that tile; the coarsest tile must reach ``ratio`` (linear). The result
    is rounded up to a multiple of 64 and bounded to 8192 px. A model whose UV layout gives the
    skin more texels per cm (ICT-FaceKit) thus gets larger scan textures than the demo head
    for the same baked size. The simulator sizes every scan of an identity by its neutral's
    atlas (``geo``, a :class:`~stages.simulate.scan.ScanGeometry`).
    """
    scan_area = uv_areas(geo.uvs[geo.uv_tris])
    model_area = uv_areas(geo.corner_model_uv)
    tile = uv_tile(geo.corner_model_uv.mean(axis=1))
    per_unit = min(
        np.sqrt(scan_area[tile == t].sum() / max(model_area[tile == t].sum(), 1e-12))
        for t in model.skin_tiles
        if np.any(tile == t)
    )
    edge = float(ratio) * int(size) / max(float(per_unit), 1e-6)
    return int(min(8192, 64 * np.ceil(edge / 64.0)))


def simulate_scan(
    skin: IdentitySkin,
    job: ScanJob,
    si: int,
    name: str,
    weights: dict,
    scan_size: int | None,
) -> tuple[int, dict, float | None]:
    """Write one scan of an identity and its truth.

    Parameters
    ----------
    skin : IdentitySkin
    job : ScanJob
    si : int
        Index of the scan (0: the neutral).
    name : str
    weights : dict of str -> float
        Model expression weights; empty for the neutral.
    scan_size : int or None
        Scan atlas edge; None for the neutral, whose atlas fixes it for the identity.

    Returns
    -------
    scan_size : int
    stats : dict of str -> dict
        Artefact statistics per tile.
    energy : float or None
        RMS true wrinkle displacement (mm) over the hockey-mask and neck texels; None for
        the neutral.
    """
    model, person, identity = skin.model, skin.person, job.identity
    g = rng(skin.seed, skin.index, P_SCAN, si)
    verts = model.vertices(identity=person.coefficients, expression=weights or None)
    tdir = os.path.join(job.root, "truth", name)
    sdir = os.path.join(job.root, name)
    os.makedirs(sdir, exist_ok=True)
    os.makedirs(tdir, exist_ok=True)
    np.save(os.path.join(tdir, "vertices.npy"), verts.astype(np.float64))
    write_json(os.path.join(tdir, "expression.json"), {"name": name, "weights": weights})
    vfields = None
    if weights:
        t, vfields = vertex_fields(model, skin.neutral_vertices, verts)
        np.save(os.path.join(tdir, "tension.npy"), t.astype(np.float32, copy=False))
    geo = build_geometry(model, verts, g, levels=job.capture.subdivisions)
    if si == 0:  # every scan of the identity at the neutral's texel density
        scan_size = scan_texture_size(model, geo, skin.size, job.capture.scan_texel_ratio)
        job.progress(f"{identity}: scan atlas {scan_size} px")
    atlas = _scan_atlas(geo, scan_size)
    stats = {}
    sq_sum, sq_n = 0.0, 0
    for tile in skin.tiles:  # one tile at a time
        stats[str(tile)], tile_sq_sum, tile_sq_n = scan_tile(
            skin, job.sinks, tile, si, vfields, geo, atlas, tdir
        )
        sq_sum += tile_sq_sum
        sq_n += tile_sq_n
    energy = None
    if weights:
        energy = round(10.0 * float(np.sqrt(sq_sum / max(sq_n, 1))), 6)
    write_json(os.path.join(tdir, "artefacts.json"), stats)
    pose = _write_scan_mesh(model, verts, geo, atlas, g, tdir, sdir, job.capture)
    _write_scan_atlas(atlas, si, tdir, sdir, job.sinks)
    total = sum(s["total"] for s in stats.values())
    job.progress(
        f"{identity}/{name}: scan {len(geo.vertices)} vertices {len(geo.tris)} triangles, "
        f"scale {pose['scale']:.3g}, artefact texels {total}"
    )
    return scan_size, stats, energy


def _scan_atlas(geo, scan_size: int) -> ScanAtlas:
    """Locate every texel of a scan atlas in its triangle and in the model UV.

    Parameters
    ----------
    geo : ScanGeometry
    scan_size : int
        Texels per edge of the scan atlas.

    Returns
    -------
    ScanAtlas
        With zeroed textures and vertex displacement.
    """
    vtile = uv_tile(geo.vertex_model_uv)
    ttile = uv_tile(geo.corner_model_uv.mean(axis=1))
    vdisp = np.zeros(len(geo.vertices), np.float32)
    tri_s, bary_s = barycentric_lookup(geo.uvs, geo.uv_tris, scan_size, 1001)
    tri_s, bary_s = tri_s.reshape(-1), bary_s.reshape(-1, 3)
    covered_s = np.flatnonzero(tri_s >= 0).astype(np.int32)
    texel_muv = np.einsum(
        "nk,nkc->nc", bary_s[covered_s], geo.corner_model_uv[tri_s[covered_s]]
    )  # float64: model UVs need more than float32 at 4096 px texels of far tiles
    texel_tile = ttile[tri_s[covered_s]].astype(np.int16)
    bary_c = bary_s[covered_s].astype(np.float32)  # kept for the mesh offset
    del bary_s
    n_scan = scan_size * scan_size
    return ScanAtlas(
        size=scan_size,
        tri=tri_s,
        covered=covered_s,
        texel_model_uv=texel_muv,
        texel_tile=texel_tile,
        bary=bary_c,
        vertex_tile=vtile,
        vertex_displacement=vdisp,
        albedo=np.zeros((n_scan, 3), np.float32),
        displacement=np.zeros((n_scan, 1), np.float32),
        artefacts=np.zeros((n_scan, 1), np.float32),
    )


def _write_scan_mesh(
    model,
    verts: np.ndarray,
    geo,
    atlas: ScanAtlas,
    g: np.random.Generator,
    tdir: str,
    sdir: str,
    capture: ScanCapture,
) -> dict:
    """Displace, noise and pose one scan's mesh; write it, its pose and its landmarks.

    The mesh is displaced along its normals by the vertex displacement plus sensor noise;
    that offset is removed from the atlas displacement (which then holds the height above
    the noisy mesh) and the atlas's barycentric coordinates are released.

    Parameters
    ----------
    model : FaceModel
    verts : (V, 3) ndarray
        The scan's true model vertices.
    geo : ScanGeometry
    atlas : ScanAtlas
        Its displacement is corrected in place.
    g : numpy.random.Generator
        The scan's generator (sensor noise, pose, landmark noise, in that order).
    tdir, sdir : str
        The scan's truth and scan folders.
    capture : ScanCapture
        Its mesh format and whether landmarks are written.

    Returns
    -------
    dict
        The rigid pose (:func:`~stages.simulate.scan.random_pose`).
    """
    normals = vertex_normals(geo.vertices, geo.tris)
    offset = atlas.vertex_displacement.astype(np.float64) + sensor_noise(
        g, geo.vertices, SENSOR_NOISE_CM
    )
    pts = geo.vertices + normals * offset[:, None]
    # the map holds the height above the (noisy) mesh: remove the mesh's own offset
    tri_c = atlas.tri[atlas.covered]
    atlas.displacement[atlas.covered, 0] -= np.einsum(
        "nk,nk->n", atlas.bary, offset[geo.tris[tri_c]]
    ).astype(np.float32)
    atlas.bary = None
    del tri_c
    pose = random_pose(g)
    write_json(
        os.path.join(tdir, "transform.json"),
        {**pose, "convention": "scan = scale * R @ model + t"},
    )
    mesh = Mesh(vertices=apply_pose(pts, pose), faces=geo.tris, uvs=geo.uvs, uv_faces=geo.uv_tris)
    write_mesh(os.path.join(sdir, f"scan.{capture.mesh_format}"), mesh)
    if capture.write_landmarks:
        lm = verts[model.landmarks] + g.normal(0.0, LANDMARK_NOISE_CM, (68, 3))
        write_json(
            os.path.join(sdir, "landmarks.json"),
            {"convention": "ibug68", "points": np.round(apply_pose(lm, pose), 6).tolist()},
        )
    return pose


def _write_scan_atlas(atlas: ScanAtlas, si: int, tdir: str, sdir: str, sinks: ScanSinks) -> None:
    """Pad and write one scan's albedo and displacement, and its artefact texels.

    The neutral (``si`` 0) also writes the artist's edit layer and the raw preview panel.

    Parameters
    ----------
    atlas : ScanAtlas
    si : int
    tdir, sdir : str
        The scan's truth and scan folders.
    sinks : ScanSinks
    """
    writer, scan_size = sinks.writer, atlas.size
    cov = (atlas.tri >= 0).reshape(scan_size, scan_size)
    pad = max(4, scan_size // 128)
    alb_img = pad_islands(atlas.albedo.reshape(scan_size, scan_size, 3), cov, iterations=pad)
    disp_img = pad_islands(atlas.displacement.reshape(scan_size, scan_size, 1), cov, iterations=pad)
    writer.write(os.path.join(sdir, "albedo.exr"), alb_img)
    writer.write(os.path.join(sdir, "displacement.exr"), disp_img)
    scan_art = atlas.artefacts.reshape(scan_size, scan_size) >= EDIT_SHARE
    writer.write(os.path.join(tdir, "artefacts_scan.png"), scan_art)
    if si == 0:  # the artist marks the neutral's artefacts in the scan's own atlas
        writer.write(os.path.join(sdir, "edit_mask.png"), scan_art)
    if si == 0:
        sinks.preview["raw"] = preview_tile(alb_img)
