"""Softmax aggregation of expression textures into expanded and compressed wrinkle maps.

The paper (Sec. "Tension-Weighted Wrinkle Maps") uses "the tension at each vertex as weights in
a linear combination of the cleaned textures across expressions, with zero tension
corresponding to the neutral textures", the tension maps "normalized using the softmax".
Per texel, for the X expression tension values ``c_j`` in ``[0, 1]`` (compression for the
compressed map, expansion for the expanded map) and temperature ``T > 0``::

    a_0 = 1                       (the neutral: zero tension, logit 0)
    a_j = c_j * exp(c_j / T)      (expression j: logit c_j / T + log c_j)
    w_j = a_j / (a_0 + sum_k a_k),  j = 0..X         (sum_j w_j = 1 exactly up to rounding)
    map = w_0 * neutral + sum_j w_j * texture_j

This is the softmax over the X expressions plus the neutral of ``c / T``, with each expression's
term weighted by its own tension (a prior mass ``c_j``; the neutral's mass is 1). Why the extra
factor: the plain softmax ``exp(c_j / T) / (1 + sum_k exp(c_k / T))`` gives an expression with
*zero* tension the same weight as the neutral, so a texel where nothing moves would get the mean
of all textures (not the neutral) and a single expression would get weight 1/2 wherever it does
not compress. The mass factor makes zero tension mean "not taking part", as the paper says.

Limits (what ``T`` does):

* ``T -> 0`` (small temperature, *sharp*): a hard maximum. Each texel takes the texture of the
  expression with the largest tension there, and the neutral where no expression has tension
  (precisely: an expression wins over the neutral once ``c exp(c / T) >> 1``, i.e. for
  ``c`` above a few ``T``). With a single expression the compressed map is that expression's
  texture where it compresses and the neutral where it does not.
* ``T -> inf`` (large temperature, *soft*): ``w_j = c_j / (1 + sum_k c_k)``, the plain
  tension-weighted linear combination with the neutral at weight 1.

Larger temperatures therefore blend the expressions that compress (expand) one texel more
evenly and keep more of the neutral where tensions are small; smaller temperatures pick the
single most compressed (expanded) expression per texel.

Memory: the maps are computed in blocks of rows, so at most a few ``(X, rows, S, C)`` float32
blocks are alive whatever the texture size; inputs are read through *row sources* (in-memory
arrays or image files read scanline block by scanline block, :mod:`stages.wrinkles.rows`).
"""

from __future__ import annotations

import functools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from stages.errors import InputError

from .rows import ArrayRows, as_rows

__all__ = ["DEFAULT_BLOCK_ROWS", "softmax_weights", "aggregate", "aggregate_rows"]

#: Rows per block: 64 rows of a 4096 px tile with 10 RGB expressions are 31 MiB per block.
DEFAULT_BLOCK_ROWS = 64


def check_temperature(temperature) -> float:
    """A finite positive float, else InputError (a ValueError) naming wrinkles.temperature."""
    try:
        t = float(temperature)
    except (TypeError, ValueError):
        raise InputError(
            f"wrinkles.temperature must be a positive number, got {temperature!r}"
        ) from None
    if not math.isfinite(t) or t <= 0:
        raise InputError(
            f"wrinkles.temperature must be a positive finite number, got {temperature!r}"
        )
    return t


def softmax_weights(tension, temperature) -> tuple[np.ndarray, np.ndarray]:
    """Per-texel softmax weights of the neutral and the expressions (see the module docstring).

    Parameters
    ----------
    tension : (X, ...) float
        Compression (or expansion) weights of X expressions, clipped to ``[0, 1]``.
    temperature : float
        T > 0.

    Returns
    -------
    neutral : (...) float32
        ``w_0``.
    expressions : (X, ...) float32
        ``w_j``; ``neutral + expressions.sum(0) == 1``. Exactly ``w_0 = 1`` and ``w_j = 0``
        where every tension is zero.
    """
    inv_t = 1.0 / check_temperature(temperature)
    c = np.clip(np.asarray(tension, dtype=np.float32), 0.0, 1.0)
    if c.ndim < 1:
        raise ValueError(f"tension must have an expression axis, got shape {c.shape}")
    with np.errstate(divide="ignore"):
        logit = np.log(c)  # -inf where c == 0: that expression takes no part
    logit += c * np.float32(inv_t)
    top = logit.max(axis=0) if len(c) else np.full(c.shape[1:], -np.inf, np.float32)
    np.maximum(top, 0.0, out=top)  # the neutral's logit is 0
    logit -= top
    np.exp(logit, out=logit)  # a_j / exp(top), each <= 1: no overflow at any T
    a0 = np.exp(-top)
    z = a0 + logit.sum(axis=0)
    logit /= z
    a0 /= z
    return a0, logit


def _blend_rows(t_block, textures, neutrals, outs, rows, inv_t):
    """Blend rows ``rows`` (a slice into the block) of every texture with both weight maps.

    t_block : (X, n, S, 2); textures[i] : (X, n, S, C_i); neutrals[i] : (n, S, C_i);
    outs[i] : ((n, S, C_i) compressed, (n, S, C_i) expanded) views into the outputs.
    """
    X = t_block.shape[0]
    for m in (0, 1):  # compression, expansion
        w0, w = softmax_weights(t_block[:, rows, :, m], 1.0 / inv_t)
        active = [j for j in range(X) if w[j].any()]  # skip expressions silent in these rows
        for tex, neu, out in zip(textures, neutrals, outs, strict=True):
            o = out[m][rows]
            np.multiply(neu[rows], w0[..., None], out=o)
            tmp = np.empty_like(o)
            for j in active:  # loop over expressions, vectorised over texels
                np.multiply(tex[j, rows], w[j][..., None], out=tmp)
                o += tmp


def aggregate_rows(
    tension,
    textures,
    neutrals,
    temperature,
    *,
    block_rows: int = DEFAULT_BLOCK_ROWS,
    threads: int = 1,
    on_block=None,
    progress=None,
):
    """Aggregate several textures that share the same weights, reading inputs by row blocks.

    Parameters
    ----------
    tension : row source of shape (X, S, S, 2)
        Channel 0 compression, channel 1 expansion, per expression.
    textures : list of row sources, each (X, S, S, C_i)
        Expression textures (e.g. albedo C=3 and displacement C=1).
    neutrals : list of row sources, each (1, S, S, C_i)
        The neutral texture for each entry of ``textures``.
    temperature : float
    block_rows : int
        Rows read and blended at once.
    threads : int
        Worker threads splitting each block's rows (numpy releases the GIL).
    on_block : callable, optional
        ``on_block(r0, r1, tension_block (X, n, S, 2))`` after each block (previews).
    progress : callable, optional

    Returns
    -------
    list of (compressed (S, S, C_i), expanded (S, S, C_i)) float32
    """
    inv_t = 1.0 / check_temperature(temperature)
    X, H, W, nt = tension.shape
    if nt != 2:
        raise ValueError(f"tension must have 2 channels (compression, expansion), got {nt}")
    if len(textures) != len(neutrals):
        raise ValueError(f"{len(textures)} textures but {len(neutrals)} neutrals")
    for tex, neu in zip(textures, neutrals, strict=True):
        if tex.shape[:3] != (X, H, W):
            raise ValueError(f"texture stack {tex.shape} does not match tension {tension.shape}")
        if neu.shape != (1, H, W, tex.shape[3]):
            raise ValueError(f"neutral {neu.shape} does not match texture stack {tex.shape}")
    block_rows = max(1, int(block_rows))
    threads = max(1, int(threads))
    outs = [
        (np.empty((H, W, t.shape[3]), np.float32), np.empty((H, W, t.shape[3]), np.float32))
        for t in textures
    ]
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    try:
        for r0 in range(0, H, block_rows):  # row blocks bound the memory
            r1 = min(H, r0 + block_rows)
            t_block = tension.rows(r0, r1)
            tex_blocks = [t.rows(r0, r1) for t in textures]
            neu_blocks = [n.rows(r0, r1)[0] for n in neutrals]
            out_blocks = [(c[r0:r1], e[r0:r1]) for c, e in outs]
            n = r1 - r0
            parts = [slice(a, min(n, a + -(-n // threads))) for a in range(0, n, -(-n // threads))]
            args = (t_block, tex_blocks, neu_blocks, out_blocks)
            if pool is None or len(parts) == 1:
                _blend_rows(*args, slice(0, n), inv_t)
            else:
                list(pool.map(functools.partial(_blend_rows, *args, inv_t=inv_t), parts))
            if on_block is not None:
                on_block(r0, r1, t_block)
            del t_block, tex_blocks, neu_blocks
            if progress is not None and (r1 == H or (r0 // block_rows) % 16 == 15):
                progress(f"aggregated rows {r1}/{H}")
    finally:
        if pool is not None:
            pool.shutdown()
    return outs


def aggregate(
    compression_maps,
    expansion_maps,
    expr_textures,
    neutral_texture,
    temperature,
    *,
    block_rows: int = DEFAULT_BLOCK_ROWS,
    threads: int = 1,
):
    """Compressed and expanded wrinkle maps of one texture (one tile).

    Parameters
    ----------
    compression_maps, expansion_maps : (X, S, S) float
        Per-expression compression / expansion weights in ``[0, 1]`` (clipped).
    expr_textures : (X, S, S, C) float
        The cleaned expression textures.
    neutral_texture : (S, S, C) float
        The clean neutral texture (takes part with zero tension).
    temperature : float
        T > 0 of the softmax (module docstring): small = hard maximum, large = linear blend.
    block_rows : int
        Rows per block; results do not depend on it.
    threads : int
        Worker threads per block.

    Returns
    -------
    compressed, expanded : (S, S, C) float32
        ``w_0 * neutral + sum_j w_j * texture_j`` with the compression (expansion) weights.
    """
    comp = np.asarray(compression_maps)
    expa = np.asarray(expansion_maps)
    tex = np.asarray(expr_textures)
    neu = np.asarray(neutral_texture)
    if tex.ndim == 3:
        tex = tex[..., None]
    if neu.ndim == 2:
        neu = neu[..., None]
    if comp.ndim != 3 or comp.shape != expa.shape:
        raise ValueError(
            f"compression and expansion maps must be matching (X, S, S), got {comp.shape} "
            f"and {expa.shape}"
        )
    if tex.ndim != 4 or tex.shape[:3] != comp.shape:
        raise ValueError(
            f"expr_textures must be (X, S, S, C) = {comp.shape} + (C,), got {tex.shape}"
        )
    if neu.shape != tex.shape[1:]:
        raise ValueError(f"neutral_texture must be {tex.shape[1:]}, got {neu.shape}")
    tension = _StackedTension(comp, expa)
    [(compressed, expanded)] = aggregate_rows(
        tension,
        [as_rows(tex)],
        [ArrayRows(neu[None])],
        temperature,
        block_rows=block_rows,
        threads=threads,
    )
    return compressed, expanded


class _StackedTension:
    """Row source (X, S, S, 2) over separate compression and expansion arrays."""

    def __init__(self, comp, expa):
        self.comp, self.expa = comp, expa
        self.shape = comp.shape + (2,)

    def rows(self, r0, r1):
        return np.stack([self.comp[:, r0:r1], self.expa[:, r0:r1]], axis=-1).astype(
            np.float32, copy=False
        )
