"""What is wrong with iBUG-68 landmarks that do not fit a face: :func:`diagnose_order`.

A file in another package's order, mirrored left/right, or from another scan cannot be brought
onto the model's landmarks by any similarity (the convention: :mod:`stages.landmarks`).

How: the landmarks-only similarity (Umeyama) gives each point's distance to the model's point
of the same label (the worst are named). The left/right mirror order of the file is tried as is.
Then the order is searched for without labels: from 24 axis-aligned starting rotations of the
two centred, scale-normalised point sets, alternate a one-to-one assignment of the file's
points to the model's (``scipy.optimize.linear_sum_assignment``) and a similarity of the
assigned pairs; the assignment with the smallest residual names the label of every file point.
A search result counts only when it fits as well as a correct file would (``bound``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from stages.landmarks import IBUG_GROUPS, IBUG_MIRROR, point_name

from .rigid import Similarity, proper_axis_maps, umeyama


def point_residuals(model: np.ndarray, points: np.ndarray, diag: float) -> np.ndarray:
    """Distance of each file point to its model point after the landmarks-only similarity.

    Parameters
    ----------
    model : (68, 3) the model's landmarks (model units)
    points : (68, 3) the file's landmarks (scan units)
    diag : float
        The face diagonal in model units: distances are percent of it.
    """
    T = umeyama(model, points)
    if not T.scale > 0:
        return np.full(len(model), np.inf)
    return 100 * np.linalg.norm(T.apply(model) - points, axis=1) / T.scale / diag


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(d**2)))


def search_order(model: np.ndarray, points: np.ndarray, diag: float, iterations: int = 30):
    """The labels that fit best: ``(labels, rms)``, ``points[k]`` is model point ``labels[k]``.

    Assignment and similarity alternate from 24 starting rotations (see the module docstring);
    deterministic.
    """
    m = model - model.mean(0)
    p = points - points.mean(0)
    m = m / np.sqrt((m**2).sum(1).mean())
    p = p / np.sqrt((p**2).sum(1).mean())
    starts = proper_axis_maps()
    _, vm = np.linalg.eigh(np.cov(m.T))
    _, vp = np.linalg.eigh(np.cov(p.T))
    vm *= np.sign(np.linalg.det(vm))
    vp *= np.sign(np.linalg.det(vp))
    best = (None, np.inf)
    for P in starts:  # 24 starting rotations; a few dozen 68x68 assignments each
        T = Similarity(1.0, vp @ P @ vm.T, np.zeros(3))
        labels = None
        for _ in range(iterations):
            rows, cols = linear_sum_assignment(cdist(p, T.apply(m)))
            new = cols[np.argsort(rows)]
            if labels is not None and (new == labels).all():
                break
            labels = new
            T = umeyama(m[labels], p)
        rms = _rms(point_residuals(model[labels], points, diag))
        if rms < best[1]:
            best = (labels, rms)
    return best


def _describe_labels(labels: np.ndarray) -> str:
    """How the file's order relates to iBUG-68, for a message.

    Whole groups count as moved when each group's points fill one run of the file, in any
    order within it: a search between closely spaced points (the inner lip of a closed mouth,
    the lid points of a closed eye) may swap labels inside a group.
    """
    if (labels == IBUG_MIRROR).all():
        return "the file lists the points in left/right mirrored order"
    blocks = []
    for group, a, b in IBUG_GROUPS:
        where = np.flatnonzero((labels >= a) & (labels < b))
        if len(where) != b - a or where[-1] - where[0] != b - a - 1:
            blocks = None  # the group is split up: not a reordering of whole groups
            break
        blocks.append((int(where[0]), int(where[-1]), group, a))
    if blocks and any(k0 != a for k0, _, _, a in blocks):
        listed = ", ".join(f"{g} at {k0}-{k1}" for k0, k1, g, _ in sorted(blocks))
        return f"the file lists whole iBUG groups in another order ({listed})"
    for k in range(1, len(labels)):
        if (labels == np.roll(np.arange(len(labels)), k)).all():
            return f"every label is shifted by {k} (file point k is iBUG point k - {k})"
    wrong = np.flatnonzero(labels != np.arange(len(labels)))
    shown = ", ".join(f"{k} is iBUG {labels[k]}" for k in wrong[:6])
    more = f" and {len(wrong) - 6} more" if len(wrong) > 6 else ""
    return f"{len(wrong)} points carry another label (file point {shown}{more})"


def diagnose_order(model: np.ndarray, points: np.ndarray, diag: float, bound: float) -> str:
    """One sentence on why ``points`` do not fit ``model`` (both iBUG-68, (68, 3)).

    Names the three worst points, then what fits instead: the mirror order, another order
    found by :func:`search_order` (described by :func:`_describe_labels`), or nothing (the
    landmarks are then of another scan, or in other units or axes than the mesh).

    Parameters
    ----------
    model, points : (68, 3)
    diag : float
        Face diagonal in model units (residuals are percent of it).
    bound : float
        RMS residual (percent) under which an order counts as fitting.
    """
    d = point_residuals(model, points, diag)
    worst = np.argsort(-d)[:3]
    text = "worst points " + ", ".join(f"{k} ({point_name(k)}) {d[k]:.2g}%" for k in worst)
    mirrored = _rms(point_residuals(model, points[IBUG_MIRROR], diag))
    if mirrored <= bound:
        return (
            f"{text}; in left/right mirrored order they fit ({mirrored:.2g}% RMS): the file "
            "lists the points mirrored (or the scan is mirrored)"
        )
    labels, rms = search_order(model, points, diag)
    if labels is not None and rms <= bound:
        return (
            f"{text}; in another order they fit ({rms:.2g}% RMS): {_describe_labels(labels)}; "
            "write them in iBUG-68 order"
        )
    return (
        f"{text}; no order of the 68 points fits either (best {rms:.2g}% RMS): landmarks of "
        "another scan, or in other units or axes than the mesh"
    )
