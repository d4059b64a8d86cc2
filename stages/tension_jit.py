"""Compiled kernels of :mod:`stages.tension` (numba), with the pure-numpy code as the reference.

Why compiled code: the tension of one frame is a gather of both end points of every edge, a
length and a scatter of its ratio to both end points. In numpy each step is a separate pass
over ``(E, 3)`` temporaries, and the gathers of whole coordinate rows need a vertex-major
copy of the frames, so the numpy path spends most of its time moving memory. One fused loop
per frame keeps the frame (320 KB for the ICT mesh) in cache and touches every edge once;
frames run in parallel over numba's threads (``NUMBA_NUM_THREADS``, default: all cores). Each
frame is summed by one thread in edge order, so the result does not depend on the thread
count.

The kernels pay for themselves on large batches only: importing numba and loading the cached
kernels takes about half a second per process, and the numpy path does one ICT frame in about
0.6 ms. :func:`use_for` therefore picks them for batches of at least :data:`MIN_ELEMENTS`
vertex values (about 600 ICT frames; the pipeline's jobs, a few frames each, stay on numpy).
``TENSION_KERNEL`` in the environment overrides: ``numba`` always, ``numpy`` never, ``auto``
(the default) by size. numba is optional: without it :func:`available` is False and
:mod:`stages.tension` runs its numpy code, which the tests keep as the reference (the two
agree to float rounding).
"""

from __future__ import annotations

import functools
import os

import numpy as np

#: Environment variable that picks the kernels: ``auto`` (the default), ``numba`` or ``numpy``.
KERNEL_ENV = "TENSION_KERNEL"
#: Batches of at least this many vertex values (frames x vertices) use the compiled kernels.
MIN_ELEMENTS = 2**24


def _choice() -> str:
    choice = os.environ.get(KERNEL_ENV, "auto").strip().lower()
    if choice not in ("auto", "numba", "numpy"):
        raise ValueError(f"{KERNEL_ENV} must be 'auto', 'numba' or 'numpy', got {choice!r}")
    return choice


def use_for(n_elements: int) -> bool:
    """Whether a batch of ``n_elements`` vertex values runs the compiled kernels (numba is
    imported only when they do)."""
    choice = _choice()
    if choice == "numpy" or (choice == "auto" and n_elements < MIN_ELEMENTS):
        return False
    return available()


@functools.cache
def _kernels():
    """The compiled kernels, or None where numba is missing or ``TENSION_KERNEL=numpy``."""
    if _choice() == "numpy":
        return None
    try:
        from numba import njit, prange  # heavy: compiles on first use, kept out of the DAG load
    except ImportError:
        return None

    @njit(parallel=True, nogil=True, cache=True)
    def tension_frames(frames, e0, e1, inv_rest, inv_degree, out):  # pragma: no cover - jit
        for f in prange(frames.shape[0]):  # frames in parallel; edges in order within one
            x = frames[f]
            o = out[f]
            o[:] = 0
            for k in range(e0.shape[0]):
                a = e0[k]
                b = e1[k]
                dx = x[b, 0] - x[a, 0]
                dy = x[b, 1] - x[a, 1]
                dz = x[b, 2] - x[a, 2]
                ratio = np.sqrt(dx * dx + dy * dy + dz * dz) * inv_rest[k]
                o[a] += ratio
                o[b] += ratio
            for v in range(o.shape[0]):
                o[v] = 1 - o[v] * inv_degree[v] if inv_degree[v] > 0 else 0

    @njit(parallel=True, nogil=True, cache=True)
    def split(t, strength, bias, compression, expansion):  # pragma: no cover - jit
        for f in prange(t.shape[0]):
            for v in range(t.shape[1]):
                y = t[f, v] * strength + bias
                compression[f, v] = min(max(y, 0), 1)
                expansion[f, v] = min(max(-y, 0), 1)

    return {"tension_frames": tension_frames, "split": split}


def available() -> bool:
    """Whether the compiled kernels are in use."""
    return _kernels() is not None


def tension_frames(frames, e0, e1, inv_rest, inv_degree) -> np.ndarray:
    """``1 - sum_k inv_degree * |e_k| * inv_rest_k`` per vertex of every frame, ``(F, V)``.

    Parameters
    ----------
    frames : (F, V, 3) float, C-contiguous, the output's dtype
    e0, e1 : (E,) int end points of the edges
    inv_rest : (E,) 1 / rest length of each edge
    inv_degree : (V,) 1 / number of incident edges (0 for isolated vertices, whose tension is 0)
    """
    out = np.empty(frames.shape[:2], dtype=frames.dtype)
    _kernels()["tension_frames"](frames, e0, e1, inv_rest, inv_degree, out)
    return out


def split(t, strength: float, bias: float):
    """``clip(s t + b, 0, 1)`` and ``clip(-(s t + b), 0, 1)`` of a C-contiguous ``(F, V)`` array."""
    compression = np.empty_like(t)
    expansion = np.empty_like(t)
    kind = t.dtype.type
    _kernels()["split"](t, kind(strength), kind(bias), compression, expansion)
    return compression, expansion
