"""One identity's model-UV tiles: its neutral skin, and each scan's textures tile by tile.

:func:`identity_skin` samples an identity and builds its neutral skin in every model-UV tile;
:func:`scan_tile` synthesises one scan's true and raw textures in one tile, writes the tile's
truth and resamples the tile into the scan's own atlas (a :class:`ScanAtlas`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from stages.imageio import BackgroundWriter

from .artefacts import artefact_layers
from .config import rng
from .fields import sample_bilinear, smooth_noise, tile_atlases, uv_to_pixel
from .skin import MASK_ZONES, P_HAIR, P_PHASE, P_SCAN, sample_identity, tile_base
from .truth import write_json
from .wrinkles import expression_textures, tile_wrinkles

#: The scan mesh holds the true surface smoothed over this scale (cm, Gaussian sigma); finer
#: relief (pores, furrow profiles) is only in its displacement map.
MESH_DETAIL_CM = 0.15


@dataclass
class IdentitySkin:
    """The model-UV state every scan of one identity reads.

    Attributes
    ----------
    model : FaceModel
    person : Identity
    seed, index : int
        Config seed and identity index (they key every random generator).
    size : int
        Texels per edge of every model-UV tile.
    tiles : list of int
        The model's skin tiles, in the order every scan synthesises them.
    neutral_vertices : (V, 3) float64
        The identity's neutral model vertices.
    atlases : dict of int -> TileAtlas
    bases : dict of int -> TileBase
    warps : dict of int -> (S, S, 2) float32
        Per tile, the identity's smooth offset field of the furrow phase (texels).
    modulations : dict of int -> (S, S) float32
        Per tile, the identity's furrow amplitude modulation, in ``[0.3, 1.6]``.
    """

    model: object
    person: object
    seed: int
    index: int
    size: int
    tiles: list
    neutral_vertices: np.ndarray
    atlases: dict
    bases: dict
    warps: dict
    modulations: dict


@dataclass
class ScanAtlas:
    """One scan's UV atlas while its textures are resampled from the model's tiles.

    Attributes
    ----------
    size : int
        Texels per edge of the scan atlas.
    tri : (size * size,) int
        Scan triangle of every texel, -1 where none covers it.
    covered : (M,) int32
        Flat indices of the covered texels.
    texel_model_uv : (M, 2) float64
        Model UV of every covered texel.
    texel_tile : (M,) int16
        Model UDIM tile of every covered texel (that of its triangle).
    bary : (M, 3) float32 or None
        Barycentric coordinates of the covered texels in their triangle; released once the
        mesh offset is removed from the displacement.
    vertex_tile : (N,) int
        Model UDIM tile of every scan vertex.
    vertex_displacement : (N,) float32
        Smoothed true displacement at the scan vertices, filled tile by tile.
    albedo : (size * size, 3) float32
    displacement : (size * size, 1) float32
    artefacts : (size * size, 1) float32
        Raw scan textures and artefact share, filled tile by tile.
    """

    size: int
    tri: np.ndarray
    covered: np.ndarray
    texel_model_uv: np.ndarray
    texel_tile: np.ndarray
    bary: np.ndarray | None
    vertex_tile: np.ndarray
    vertex_displacement: np.ndarray
    albedo: np.ndarray
    displacement: np.ndarray
    artefacts: np.ndarray


@dataclass(frozen=True)
class ScanSinks:
    """Where the scans of one identity put what outlives a single scan.

    Attributes
    ----------
    writer : BackgroundWriter
        Encodes and writes every texture.
    neutral_textures : dict of int -> (albedo, displacement)
        The neutral's true textures per tile: filled by the neutral, read by expressions.
    preview : dict
        Small preview panels, filled as scans provide them.
    """

    writer: BackgroundWriter
    neutral_textures: dict
    preview: dict


@dataclass(frozen=True)
class TileTextures:
    """One scan's textures in one model-UV tile.

    Attributes
    ----------
    albedo, disp : ndarray
        True textures of the tile.
    raw_a, raw_d, mask : ndarray
        Raw textures with artefacts, and the artefact mask.
    """

    albedo: np.ndarray
    disp: np.ndarray
    raw_a: np.ndarray
    raw_d: np.ndarray
    mask: np.ndarray


def preview_tile(img: np.ndarray, size: int = 256) -> np.ndarray:
    """A small RGB float32 copy of a texture for ``preview.png``, ``(size, size, 3)``."""
    img = np.asarray(img, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def identity_skin(
    model,
    identity: str,
    root: str,
    *,
    seed: int,
    index: int,
    expressions: dict,
    size: int,
    progress,
) -> IdentitySkin:
    """Sample one identity and build its neutral skin in every model-UV tile.

    Writes ``truth/identity.json`` and reports the identity in one progress line.

    Parameters
    ----------
    model : FaceModel
    identity : str
    root : str or None
        The identity's partial folder (None: nothing is written).
    seed, index : int
    expressions : dict
        The posed expressions (counted in the progress line).
    size : int
        Texels per model-UV tile edge.
    progress : callable

    Returns
    -------
    IdentitySkin
    """
    person = sample_identity(model, seed, index)
    tiles = list(model.skin_tiles)
    neutral_v = model.vertices(identity=person.coefficients)
    if root is not None:
        write_json(
            os.path.join(root, "truth", "identity.json"), {"identity": identity, **person.to_json()}
        )
    progress(
        f"{identity}: age {person.age:.0f}, tone {np.round(person.tone, 3).tolist()}, "
        f"{len(expressions)} expressions, {size} px, tiles {tiles}"
    )
    atlases = tile_atlases(model, size)
    bases = {t: tile_base(model, person, atlases[t], neutral_v, seed, index) for t in tiles}
    k = size / 1024.0
    warps, mods = {}, {}
    for t in tiles:
        g = rng(seed, index, P_PHASE, t, 1)
        spacing_px = person.wrinkle_spacing / bases[t].cm_per_texel
        warps[t] = 1.5 * spacing_px * smooth_noise(g, size, 200 * k, 2)
        mods[t] = np.clip(1.0 + 0.3 * smooth_noise(g, size, 40 * k)[..., 0], 0.3, 1.6)
    return IdentitySkin(
        model=model,
        person=person,
        seed=seed,
        index=index,
        size=size,
        tiles=tiles,
        neutral_vertices=neutral_v,
        atlases=atlases,
        bases=bases,
        warps=warps,
        modulations=mods,
    )


def scan_tile(
    skin: IdentitySkin,
    sinks: ScanSinks,
    tile: int,
    si: int,
    vfields,
    geo,
    atlas: ScanAtlas,
    tdir: str,
) -> tuple[dict, float, int]:
    """Synthesise one scan's textures in one model-UV tile and resample them into its atlas.

    Parameters
    ----------
    skin : IdentitySkin
    sinks : ScanSinks
    tile : int
    si : int
        Index of the scan (0: the neutral).
    vfields : (V, 5) float32 or None
        The expression's per-vertex fields (:func:`~stages.simulate.wrinkles.vertex_fields`);
        None for the neutral.
    geo : ScanGeometry
    atlas : ScanAtlas
        Receives the tile's vertex displacement and scan texels.
    tdir : str
        The scan's truth folder.

    Returns
    -------
    stats : dict
        Artefact statistics of the tile.
    sq_sum : float
        Sum of squared true wrinkle displacement over the tile's hockey-mask and neck texels.
    sq_n : int
        Number of those texels.
    """
    person, base, atlas_t = skin.person, skin.bases[tile], skin.atlases[tile]
    wr = None
    if vfields is not None:
        wr = tile_wrinkles(
            atlas_t,
            vfields,
            skin.warps[tile],
            depth=person.wrinkle_depth,
            spacing_px=person.wrinkle_spacing / base.cm_per_texel,
            modulation=skin.modulations[tile],
        )
    albedo, disp = expression_textures(base, wr)
    raw_a, raw_d, mask, stats = artefact_layers(
        rng(skin.seed, skin.index, P_SCAN, si, tile),
        person,
        base.masks,
        atlas_t.covered,
        albedo,
        disp,
        hair=rng(skin.seed, skin.index, P_HAIR, tile),
    )
    tex = TileTextures(albedo=albedo, disp=disp, raw_a=raw_a, raw_d=raw_d, mask=mask)
    sq_sum, sq_n = _write_tile_truth(skin, sinks, tile, si, wr, tex, tdir)
    _resample_tile(skin, tile, geo, atlas, tex)
    return stats, sq_sum, sq_n


def _write_tile_truth(
    skin: IdentitySkin,
    sinks: ScanSinks,
    tile: int,
    si: int,
    wr,
    tex: TileTextures,
    tdir: str,
) -> tuple[float, int]:
    """Write one tile's true, raw and (for an expression) wrinkle textures.

    Parameters
    ----------
    skin : IdentitySkin
    sinks : ScanSinks
        The neutral records its textures in ``sinks.neutral_textures``.
    tile, si : int
    wr : TileWrinkles or None
        The expression's wrinkles in this tile; None for the neutral.
    tex : TileTextures
    tdir : str

    Returns
    -------
    sq_sum : float
    sq_n : int
        See :func:`scan_tile` (zero for the neutral).
    """
    writer, preview, albedo, disp = sinks.writer, sinks.preview, tex.albedo, tex.disp
    sq_sum, sq_n = 0.0, 0
    writer.write(os.path.join(tdir, f"albedo.{tile}.exr"), albedo)
    writer.write(os.path.join(tdir, f"displacement.{tile}.exr"), disp)
    writer.write(os.path.join(tdir, f"raw_albedo.{tile}.exr"), tex.raw_a)
    writer.write(os.path.join(tdir, f"raw_displacement.{tile}.exr"), tex.raw_d)
    writer.write(os.path.join(tdir, f"artefacts.{tile}.png"), tex.mask)
    if wr is None:
        sinks.neutral_textures[tile] = (albedo, disp)
    else:
        na, nd = sinks.neutral_textures[tile]
        wrinkle_d = disp - nd
        zone = skin.bases[tile].masks[..., [MASK_ZONES.index("hockey"), MASK_ZONES.index("neck")]]
        zone = zone.any(axis=-1) & skin.atlases[tile].covered
        sq_sum += float(np.square(wrinkle_d[zone], dtype=np.float64).sum())
        sq_n += int(zone.sum())
        writer.write(os.path.join(tdir, f"wrinkle_displacement.{tile}.exr"), wrinkle_d)
        writer.write(os.path.join(tdir, f"wrinkle_albedo.{tile}.exr"), albedo - na)
        comp = np.concatenate([wr.compression[..., None], wr.direction], axis=-1)
        writer.write(os.path.join(tdir, f"compression.{tile}.exr"), comp, dtype="float")
        if si == 1 and "wrinkle" not in preview:  # small copies only: bounded memory
            depth = max(float(np.abs(wrinkle_d).max()), 1e-6)
            preview["wrinkle"] = (preview_tile(wrinkle_d), depth)
        del wrinkle_d
    if tile == skin.tiles[0] and si == 0:
        preview["clean"] = preview_tile(albedo)
    return sq_sum, sq_n


def _resample_tile(skin: IdentitySkin, tile: int, geo, atlas: ScanAtlas, tex: TileTextures) -> None:
    """Sample one model-UV tile at the scan vertices and scan texels that fall in it.

    The true displacement, smoothed over :data:`MESH_DETAIL_CM`, goes to the vertices; the
    raw textures and the artefact mask go to the scan atlas.

    Parameters
    ----------
    skin : IdentitySkin
    tile : int
    geo : ScanGeometry
    atlas : ScanAtlas
        Filled in place.
    tex : TileTextures
        The tile's true displacement, raw textures and artefact mask.
    """
    size = skin.size
    sel = np.flatnonzero(atlas.vertex_tile == tile)
    col, row = uv_to_pixel(geo.vertex_model_uv[sel], size, tile)
    sigma = MESH_DETAIL_CM / skin.bases[tile].cm_per_texel
    atlas.vertex_displacement[sel] = sample_bilinear(
        cv2.GaussianBlur(tex.disp, (0, 0), sigma)[..., None], col, row
    )[:, 0]
    tsel = np.flatnonzero(atlas.texel_tile == tile)
    col, row = uv_to_pixel(atlas.texel_model_uv[tsel], size, tile)
    dst = atlas.covered[tsel]
    atlas.albedo[dst] = sample_bilinear(tex.raw_a, col, row)
    atlas.displacement[dst] = sample_bilinear(tex.raw_d, col, row)
    atlas.artefacts[dst] = sample_bilinear(tex.mask.astype(np.float32, copy=False), col, row)
