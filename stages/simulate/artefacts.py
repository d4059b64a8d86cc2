"""Scan artefacts an artist would clean, composed in model UV with an exact binary mask.

Hair strands at the hairline, temples, ears and scalp (thin dark curves, raised), stubble on the
neck (some identities), isolated speckle texels everywhere (fewer on the face) and a few
specular blobs on the face (bright albedo). The raw textures equal the true ones outside the
mask, bit for bit.

Artefacts are identity-specific, as the paper's cleanup assumes (the fine mask learned from an
identity's neutral scan cleans its expression scans): every scan of an identity carries the
same artefacts at the same model-UV texels, except a few hair strands that move between scans,
and those only outside the coarse (hockey + neck) region that the wrinkle maps use.
"""

from __future__ import annotations

import cv2
import numpy as np

from .skin import MASK_ZONES, Identity

_Z = {name: i for i, name in enumerate(MASK_ZONES)}


def _strands(g, zone: np.ndarray, count: int, length: float, width: int) -> np.ndarray:
    """Mask of ``count`` thin curved strands starting inside ``zone``, (S, S) bool."""
    S = zone.shape[0]
    starts = np.flatnonzero(zone.reshape(-1))
    mask = np.zeros((S, S), np.uint8)
    if count <= 0 or starts.size == 0:
        return mask.astype(bool)
    n_pts = 8
    start = g.choice(starts, size=count)
    y0, x0 = np.divmod(start, S)
    heading = g.uniform(0, 2 * np.pi, count)[:, None] + np.cumsum(
        g.normal(0, 0.25, (count, n_pts - 1)), axis=1
    )
    step = (length * g.uniform(0.4, 1.2, count) / (n_pts - 1))[:, None]
    xs = x0[:, None] + np.concatenate(
        [np.zeros((count, 1)), np.cumsum(step * np.cos(heading), 1)], 1
    )
    ys = y0[:, None] + np.concatenate(
        [np.zeros((count, 1)), np.cumsum(step * np.sin(heading), 1)], 1
    )
    pts = np.stack([xs, ys], axis=-1).round().astype(np.int32)
    cv2.polylines(mask, list(pts), False, 255, thickness=width, lineType=cv2.LINE_8)
    return mask > 0


def _stubble(g, neck: np.ndarray, hockey: np.ndarray, width: int) -> np.ndarray:
    """Stubble dots on the neck outside the hockey mask, (S, S) bool."""
    S = neck.shape[0]
    cand = np.flatnonzero((neck & ~hockey).reshape(-1))
    dots = np.zeros(S * S, np.uint8)
    dots[cand[g.random(cand.size, dtype=np.float32) < 0.03]] = 1
    dots = cv2.dilate(dots.reshape(S, S), np.ones((width, width), np.uint8)) > 0
    return dots & neck & ~hockey


def _speckle(g, covered: np.ndarray, hockey: np.ndarray) -> np.ndarray:
    """Speckle: isolated texels, 4x sparser inside the hockey mask, (S, S) bool."""
    S = covered.shape[0]
    cand = np.flatnonzero(covered.reshape(-1))
    picks = cand[g.random(cand.size, dtype=np.float32) < 3e-4]
    picks = picks[~hockey.reshape(-1)[picks] | (g.random(picks.size) < 0.25)]
    speckle = np.zeros(S * S, bool)
    speckle[picks] = True
    return speckle.reshape(S, S)


def _specular_blobs(g, hockey: np.ndarray, area: int, k: float) -> np.ndarray:
    """Strength of a few specular blobs on the face, (S, S) float32 (zero off the blobs)."""
    S = hockey.shape[0]
    blobs = np.zeros((S, S), np.float32)
    face_texels = np.flatnonzero(hockey.reshape(-1))
    if face_texels.size > 0.05 * area:  # tiles that hold the face, not a seam sliver
        n_blobs = int(g.integers(2, 6))
        yy, xx = np.divmod(g.choice(face_texels, n_blobs), S)
        for y, x, r in zip(yy, xx, g.uniform(3, 9, n_blobs) * k, strict=True):  # a few blobs
            y0, y1 = max(0, int(y - 3 * r)), min(S, int(y + 3 * r) + 1)
            x0, x1 = max(0, int(x - 3 * r)), min(S, int(x + 3 * r) + 1)
            gy, gx = np.mgrid[y0:y1, x0:x1]
            blob = np.exp(-((gy - y) ** 2 + (gx - x) ** 2) / (2 * r * r)).astype(
                np.float32, copy=False
            )
            blobs[y0:y1, x0:x1] = np.maximum(blobs[y0:y1, x0:x1], blob)
    return blobs


def _compose(albedo, displacement, hair_colour, gens, layers: dict, blobs):
    """The true textures of a tile with every artefact layer composed in.

    Parameters
    ----------
    albedo : (S, S, 3) float32
    displacement : (S, S) float32
    hair_colour : (3,) float
        The identity's hair colour.
    gens : (Generator, Generator)
        The scan's generator (strand colours) and the identity's (speckle values).
    layers : dict of str -> (S, S) bool
        ``strands``, ``stubble``, ``speckle`` and ``specular`` texels.
    blobs : (S, S) float32
        Strength of the specular blobs.

    Returns
    -------
    raw_albedo : (S, S, 3) float32
    raw_displacement : (S, S) float32
    """
    scan_g, g = gens
    strands, stubble, speckle, specular = (
        layers[k] for k in ("strands", "stubble", "speckle", "specular")
    )
    raw_a = albedo.copy()
    raw_d = displacement.copy()
    hair_rgb = hair_colour.astype(np.float32, copy=False)
    # strand colours per scan: their count varies (moved strands), so they must not shift the
    # identity stream that draws the speckle values below
    raw_a[strands] = hair_rgb * scan_g.uniform(0.7, 1.3, (int(strands.sum()), 1)).astype(
        np.float32, copy=False
    )
    raw_d[strands] += 0.02
    raw_a[stubble] *= 0.35
    raw_d[stubble] += 0.004
    n_sp = int(speckle.sum())
    raw_a[speckle] = g.uniform(0.0, 1.0, (n_sp, 1)).astype(np.float32, copy=False) * np.ones(
        3, np.float32
    )
    raw_d[speckle] += g.normal(0.0, 0.03, n_sp).astype(np.float32, copy=False)
    raw_a[specular] += (0.6 * blobs[specular])[:, None]
    raw_d[specular] += (0.004 * blobs[specular]).astype(np.float32, copy=False)
    return raw_a, raw_d


def artefact_layers(
    g: np.random.Generator,
    identity: Identity,
    masks: np.ndarray,
    covered: np.ndarray,
    albedo: np.ndarray,
    displacement: np.ndarray,
    hair: np.random.Generator,
):
    """Raw textures of one tile: the true ones with artefacts composed in.

    Parameters
    ----------
    g : Generator
        Per-scan draws (only the few strands that move between scans).
    identity : Identity
    masks : (S, S, 3) bool
        Rasterised :data:`stages.simulate.skin.MASK_ZONES`.
    covered : (S, S) bool
    albedo : (S, S, 3) float32
    displacement : (S, S) float32
        True textures.
    hair : Generator
        Per-identity draws: the same in every scan of the identity (hair, stubble, speckle,
        specular blobs and the artefact values).

    Returns
    -------
    raw_albedo : (S, S, 3) float32
    raw_displacement : (S, S) float32
    mask : (S, S) bool
    stats : dict of str -> int
        Texel counts per artefact kind.
    """
    S = covered.shape[0]
    k = S / 1024.0
    width = max(1, int(round(k)))
    hair_zone = masks[..., _Z["hair"]] & covered
    neck = masks[..., _Z["neck"]] & covered
    hockey = masks[..., _Z["hockey"]] & covered
    area = max(int(covered.sum()), 1)

    # hair strands: the identity's own strands plus a few that moved in this scan
    n_hair = int(identity.hair_density * 700 * hair_zone.sum() / float(S * S))
    strands = _strands(hair, hair_zone, n_hair, 60 * k, width)
    moved = _strands(g, hair_zone, max(n_hair // 10, 1), 60 * k, width) & ~neck
    strands = (strands | moved) & covered & ~hockey
    scan_g, g = g, hair  # every draw below is the identity's own
    stubble = np.zeros_like(covered)
    if identity.stubble:
        stubble = _stubble(g, neck, hockey, width)
    speckle = _speckle(g, covered, hockey)
    blobs = _specular_blobs(g, hockey, area, k)
    specular = (blobs > 0.15) & covered

    layers = {"strands": strands, "stubble": stubble, "speckle": speckle, "specular": specular}
    raw_a, raw_d = _compose(albedo, displacement, identity.hair_colour, (scan_g, g), layers, blobs)
    n_sp = int(speckle.sum())
    mask = strands | stubble | speckle | specular
    stats = {
        "hair": int(strands.sum()),
        "stubble": int(stubble.sum()),
        "speckle": int(n_sp),
        "specular": int(specular.sum()),
        "total": int(mask.sum()),
        "inside_hockey": int((mask & hockey).sum()),
        "skin_texels": area,
    }
    return raw_a, raw_d, mask, stats
