"""The iBUG-68 landmark convention, and what is wrong with landmarks that do not fit a face.

``landmarks.json`` lists 68 points in the iBUG 300-W order (0-based here): jaw 0-16, brows
17-26, nose 27-35, eyes 36-47, lips 48-67, "right" being the subject's right. A file in another
package's order, mirrored left/right, or from another scan cannot be brought onto the model's
landmarks by any similarity; :func:`diagnose_order` says which of these it is.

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

#: iBUG-68 groups: name and 0-based point range (``right`` is the subject's right).
IBUG_GROUPS = (
    ("jaw", 0, 17),
    ("right_brow", 17, 22),
    ("left_brow", 22, 27),
    ("nose_bridge", 27, 31),
    ("nose_base", 31, 36),
    ("right_eye", 36, 42),
    ("left_eye", 42, 48),
    ("outer_lip", 48, 60),
    ("inner_lip", 60, 68),
)

#: ``points[IBUG_MIRROR]`` is the left/right mirror order of iBUG-68 points.
IBUG_MIRROR = np.r_[
    16:-1:-1,  # jaw
    26:21:-1, 21:16:-1,  # brows
    27:31, 35:30:-1,  # nose bridge (on the midline), nose base
    [45, 44, 43, 42, 47, 46], [39, 38, 37, 36, 41, 40],  # eyes
    [54, 53, 52, 51, 50, 49, 48], [59, 58, 57, 56, 55],  # outer lip
    [64, 63, 62, 61, 60], [67, 66, 65],  # inner lip
]  # fmt: skip


def point_name(i: int) -> str:
    """``'right_eye 1'``-style name of iBUG-68 point ``i`` (0-based; 1-based within its group)."""
    for group, a, b in IBUG_GROUPS:
        if a <= i < b:
            return f"{group} {i - a + 1}"
    raise ValueError(f"iBUG-68 has points 0-67, not {i}")


def point_residuals(model: np.ndarray, points: np.ndarray, diag: float) -> np.ndarray:
    """Distance of each file point to its model point after the landmarks-only similarity.

    Parameters
    ----------
    model : (68, 3) the model's landmarks (model units)
    points : (68, 3) the file's landmarks (scan units)
    diag : float
        The face diagonal in model units: distances are percent of it.
    """
    from stages.register.rigid import umeyama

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
    from stages.register.rigid import Similarity, proper_axis_maps, umeyama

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
