"""The registration quality gate: refuse (or flag) a registration that is plausible but wrong.

A registration that converged to the wrong answer still writes a mesh, textures and a report
that look like any other; the gate checks each one twice, after the rigid alignment (so a
hopeless scan fails in seconds) and after the fit and the bake. Its thresholds are the
``registration.gate`` section of the config schema (``null`` switches a check off) and
``registration.on_fail`` says what a failure does: ``refuse`` raises
:class:`RegistrationRejected` (an :class:`~stages.errors.InputError` naming the scan file and
the failed checks, before any output is written), ``warn`` lets the registration write its
outputs with the failures in the report's ``gate`` entry (``passed``, ``failed``, ``messages``,
``metrics``) and ``gate_passed`` / ``gate_failed`` in the npz. A non-finite pose is refused in
both modes (nothing downstream can use it).

The checks (distances are percentages of the model's face bounding-box diagonal):

``pose``
    The pose's scale is finite and positive, its rotation and translation finite, the rotation
    proper (``det R > 0``): a negative scale is a reflection (a mirrored scan).
``scale_ratio``
    With landmarks: the pose's scale against the landmarks-only Umeyama scale of the model's
    landmarks onto ``landmarks.json``, within ``1 / max_scale_ratio .. max_scale_ratio``.
``landmark_residual``
    With landmarks, after the rigid alignment: the RMS landmark distance left by a
    landmarks-only similarity of the starting shape's landmarks (the model's mean face, or the
    identity's registered neutral) onto ``landmarks.json``, at most
    ``max_rigid_landmark_residual_percent``; a wrong label order fails here, before the fit,
    and the message names the worst points and what fits instead (the mirror order, whole
    groups moved, shifted labels: :func:`stages.register.landmark_order.diagnose_order`).
    After the fit: the RMS landmark distance left by a landmarks-only similarity (Umeyama) of
    the fitted mesh's 68 landmarks onto ``landmarks.json``, at most
    ``max_landmark_residual_percent``. Landmarks in another label order, mirrored or from
    another scan cannot be brought onto the fitted face by any similarity.
``face_coverage``
    The share of face vertices with a scan point within ``covered_distance``, at least
    ``min_face_coverage``.
``texture_coverage``, ``albedo_signal``
    (When textures are baked.) The share of island texels the bake covers, all skin tiles
    together, at least ``min_texture_coverage``; the share of the covered texels whose albedo
    is not black, at least ``min_albedo_signal``.
``residual``
    The median (at most ``max_residual_median_percent``) and 95th percentile (at most
    ``max_residual_p95_percent``) distance of the covered face vertices to the scan; a NaN
    residual (nothing covered) always fails.
``scan_density``
    The scan vertices near the registered skin per covered skin vertex, at least
    ``min_scan_density``: a small fragment of a scan, stretched by a wrong scale over the
    whole face, covers it with few points.

The defaults were chosen on the simulated demo library (6 identities, 24 scans, at 64, 128 and
512 px) and ICT-FaceKit library (4 identities, 12 scans, at 64 and 512 px), every posed
expression of one identity of each, libraries without landmarks and with one subdivision less
(134 good registrations, all pass), and on broken copies of good scans (each fails at least
one check; ranges are of the scans where that check fails):

=====================  ===================  ==============================  ===============
check                  good scans           broken scans                    default
=====================  ===================  ==============================  ===============
``scale_ratio``        0.92 - 1.06          0 - 0.80, 1.27 - 5.6            1/1.25 - 1.25
``landmark_residual``  0.33 - 0.54 %        1.6 % and more (label order:    1.5 %
                                            2.8 % and more)
rigid, mean face       0.44 - 2.05 %        mirrored order 14 - 26 %,       5 %
                                            groups reordered 38 - 127 %
``face_coverage``      0.70 - 0.97          0 - 0.49                        0.5
``texture_coverage``   0.55 - 0.81          0 - 0.46                        0.3
``albedo_signal``      0.998 - 1            0 (a black albedo)              0.9
``residual`` median    0.002 - 0.011 %      NaN (nothing covered), 0.15 %   0.1 %
``residual`` p95       0.007 - 0.041 %      up to 1.25 %                    0.5 %
``scan_density``       1.0 - 4.1            0 - 0.037 (fragments)           0.25
=====================  ===================  ==============================  ===============
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stages.errors import InputError
from stages.schema import defaults, merged, section

from .rigid import Similarity, umeyama

__all__ = [
    "FitEvidence",
    "GATE_DEFAULTS",
    "ON_FAIL",
    "Gate",
    "RegistrationRejected",
    "check_gate",
    "check_on_fail",
    "fit_metrics",
    "pose_metrics",
]

#: Thresholds of the gate; their meanings and bounds are ``registration.gate`` in the schema.
GATE_DEFAULTS: dict = defaults("registration", "gate")
#: What a failed gate does: ``registration.on_fail``.
ON_FAIL: tuple = tuple(section("registration", "on_fail")["enum"])
ON_FAIL_DEFAULT: str = section("registration", "on_fail")["default"]


class RegistrationRejected(InputError):
    """A registration the quality gate refused.

    Attributes
    ----------
    path : str
        The scan mesh.
    failed : list of str
        The failed checks.
    messages : list of str
    metrics : dict
    """

    def __init__(self, path, failed, messages, metrics, on_fail: str = "refuse"):
        self.failed = list(failed)
        self.messages = list(messages)
        self.metrics = dict(metrics)
        hint = " (registration.on_fail: warn writes it flagged instead)"
        super().__init__(
            "registration refused by the quality gate (registration.gate): "
            + "; ".join(self.messages)
            + (hint if on_fail == "refuse" else ""),
            path,
        )


def check_gate(gate: dict | None) -> dict:
    """Defaults merged with ``gate``; unknown keys or values out of the schema's bounds are an
    InputError naming the key."""
    out = merged(GATE_DEFAULTS, gate, "registration.gate")
    props = section("registration", "gate")["properties"]
    for key, value in out.items():
        if value is None:
            continue
        lo, hi = props[key].get("minimum", -math.inf), props[key].get("maximum", math.inf)
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (ok and math.isfinite(value) and lo <= value <= hi):
            raise InputError(
                f"registration.gate.{key} must be null or a number in [{lo}, {hi}], got {value!r}"
            )
        out[key] = float(value)
    return out


def check_on_fail(on_fail: str | None) -> str:
    """``registration.on_fail``: ``refuse`` (the default) or ``warn``."""
    mode = ON_FAIL_DEFAULT if on_fail is None else on_fail
    if mode not in ON_FAIL:
        raise InputError(
            f"registration.on_fail must be one of {', '.join(ON_FAIL)}, got {on_fail!r}"
        )
    return mode


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _landmark_fit(src: np.ndarray, dst: np.ndarray, diag: float) -> tuple[Similarity, float]:
    """Umeyama of ``src`` (model frame) onto ``dst`` (scan frame) and the RMS landmark
    distance it leaves, percent of ``diag`` (model units)."""
    T = umeyama(src, dst)
    d = np.linalg.norm(T.apply(src) - dst, axis=1) / abs(T.scale)
    return T, float(100 * np.sqrt(np.mean(d**2)) / diag)


def _diagnosis(model_landmarks, scan_landmarks, diag, residual, bound) -> str | None:
    """:func:`stages.register.landmark_order.diagnose_order` when ``residual`` exceeds ``bound``."""
    if bound is None or residual is None or residual <= bound:
        return None
    from .landmark_order import diagnose_order  # heavy: scipy.optimize, only for a bad order

    return diagnose_order(np.asarray(model_landmarks), np.asarray(scan_landmarks), diag, bound)


def pose_metrics(
    pose: Similarity, base_landmarks, scan_landmarks, diag: float, diagnose_above=None
) -> dict:
    """Metrics of a pose (model -> scan): its scale and validity, and with landmarks the
    landmarks-only Umeyama scale of ``base_landmarks`` (68, 3) onto ``scan_landmarks`` and the
    RMS landmark distance it leaves.

    ``diagnose_above``: a residual (percent) above which ``landmark_diagnosis`` says what is
    wrong with the landmarks (:func:`stages.register.landmark_order.diagnose_order`).

    Returns
    -------
    dict with ``scale``, ``pose_finite``, ``pose_proper``, ``landmark_scale``,
    ``scale_ratio``, ``landmark_rigid_residual_percent`` and ``landmark_diagnosis`` (None
    without landmarks)
    """
    R, t, s = np.asarray(pose.R, float), np.asarray(pose.t, float), float(pose.scale)
    finite = bool(np.isfinite(R).all() and np.isfinite(t).all() and math.isfinite(s))
    proper = bool(finite and s > 0 and np.linalg.det(R) > 0)
    out = {
        "scale": _finite(s),
        "pose_finite": finite,
        "pose_proper": proper,
        "landmark_scale": None,
        "scale_ratio": None,
        "landmark_rigid_residual_percent": None,
        "landmark_diagnosis": None,
    }
    if scan_landmarks is not None:
        T, res = _landmark_fit(base_landmarks, scan_landmarks, diag)
        out["landmark_scale"] = _finite(T.scale)
        out["landmark_rigid_residual_percent"] = _finite(res)
        out["landmark_diagnosis"] = _diagnosis(
            base_landmarks, scan_landmarks, diag, _finite(res), diagnose_above
        )
        if finite and T.scale > 0:
            out["scale_ratio"] = _finite(s / T.scale)
    return out


@dataclass(frozen=True)
class FitEvidence:
    """The finished registration as the gate's fit checks see it.

    Attributes
    ----------
    pose : Similarity
        The fitted pose (model -> scan).
    fitted_landmarks : (68, 3)
        The fitted mesh's landmark vertices (model frame).
    scan_landmarks : (68, 3) or None
        Scan frame.
    base_landmarks : (68, 3)
        The starting shape's landmark vertices (model frame).
    scan_vertices : (N, 3)
        Scan frame.
    skin_vertices : (S, 3)
        The registered mesh's covered skin vertices, model frame.
    n_covered_skin : int
    covered_distance, diag : float
        Model units.
    """

    pose: Similarity
    fitted_landmarks: np.ndarray
    scan_landmarks: np.ndarray | None
    base_landmarks: np.ndarray
    scan_vertices: np.ndarray
    skin_vertices: np.ndarray
    n_covered_skin: int
    covered_distance: float
    diag: float


def fit_metrics(evidence: FitEvidence, report: dict, textures: dict, diagnose_above=None) -> dict:
    """Every metric of the finished registration (see the module docstring).

    Parameters
    ----------
    evidence : FitEvidence
        Pose, landmarks, scan and covered skin vertices, distances.
    report : dict
        :func:`~stages.register.phases.registration_report`'s report (residuals, coverage).
    textures : dict of tile -> dict
        The baked tiles (empty when nothing was baked).
    diagnose_above : float, optional
        Fitted landmark residual (percent) above which ``landmark_diagnosis`` says what is
        wrong with the landmarks.
    """
    e = evidence
    pose, diag, scan_landmarks, fitted_landmarks = (
        e.pose,
        e.diag,
        e.scan_landmarks,
        e.fitted_landmarks,
    )
    out = pose_metrics(pose, e.base_landmarks, scan_landmarks, diag)
    out["landmark_residual_percent"] = None
    if scan_landmarks is not None:
        _, res = _landmark_fit(fitted_landmarks, scan_landmarks, diag)
        out["landmark_residual_percent"] = _finite(res)
        out["landmark_diagnosis"] = _diagnosis(
            fitted_landmarks, scan_landmarks, diag, _finite(res), diagnose_above
        )
    out["face_coverage"] = _finite(report["coverage_face"])
    # the report's distances take the sign of the pose's scale (a reflection makes them negative)
    out["residual_median_percent"] = _finite(abs(report["residual_median_percent"]))
    out["residual_p95_percent"] = _finite(abs(report["residual_p95_percent"]))
    if textures:
        cov = sum(int(d["coverage"].sum()) for d in textures.values())
        inside = sum(int(d["inside"].sum()) for d in textures.values())
        lit = sum(
            int((d["albedo"][d["coverage"]].max(axis=-1) > 0).sum()) for d in textures.values()
        )
        out["texture_coverage"] = cov / max(inside, 1)
        out["albedo_signal"] = lit / cov if cov else 0.0
    density = 0.0
    if out["pose_finite"] and e.n_covered_skin and len(e.skin_vertices):
        pts = pose.inverse_apply(e.scan_vertices)
        from scipy.spatial import cKDTree  # heavy: scipy, only once a registration is done

        d, _ = cKDTree(e.skin_vertices).query(pts, distance_upper_bound=e.covered_distance)
        density = float(np.count_nonzero(np.isfinite(d)) / e.n_covered_skin)
    out["scan_density"] = density
    return out


#: The bounded checks: (check, metric, threshold key, what, format, the bound is a maximum).
_BOUNDS = [
    ("face_coverage", "face_coverage", "min_face_coverage", "face coverage", "{:.1%}", False),
    ("texture_coverage", "texture_coverage", "min_texture_coverage",
     "texture coverage of the skin tiles", "{:.1%}", False),
    ("albedo_signal", "albedo_signal", "min_albedo_signal",
     "non-black share of the covered albedo texels (black: a black albedo, or UVs outside the "
     "scan's own atlas)", "{:.1%}", False),
    ("residual", "residual_median_percent", "max_residual_median_percent",
     "median face residual", "{:.3g}%", True),
    ("residual", "residual_p95_percent", "max_residual_p95_percent",
     "95th-percentile face residual", "{:.3g}%", True),
    ("scan_density", "scan_density", "min_scan_density",
     "scan vertices per covered skin vertex (a fragment stretched over the face?)", "{:.3g}",
     False),
]  # fmt: skip


def _judge_landmarks(m: dict, g: dict) -> list[tuple[str, str]]:
    """The landmark residual: against the starting shape (rigid) or the fitted face (fit)."""
    if m["landmark_scale"] is None:
        return []
    if "landmark_residual_percent" in m:
        res, key, what = m["landmark_residual_percent"], "max_landmark_residual_percent", "fitted"
    else:
        res, key = m["landmark_rigid_residual_percent"], "max_rigid_landmark_residual_percent"
        what = "starting shape's"
    bound = g[key]
    if bound is None or (res is not None and res <= bound):
        return []
    shown = "NaN" if res is None else f"{res:.3g}%"
    found = m.get("landmark_diagnosis") or (
        "landmarks in another label order, mirrored, or of another scan"
    )
    return [
        ("landmark_residual", f"the landmarks lie {shown} of the face diagonal (RMS) from the "
         f"{what} landmarks after a landmarks-only similarity, above registration.gate.{key} "
         f"{bound:.3g}%: {found}")
    ]  # fmt: skip


def _judge(m: dict, g: dict) -> list[tuple[str, str]]:
    """``[(check, message)]`` of the failed checks of metrics ``m`` under thresholds ``g``."""
    fails = []
    if not m["pose_finite"]:
        fails.append(("pose", "the pose is not finite (NaN or infinite scale, rotation or shift)"))
        return fails
    if not m["pose_proper"]:
        fails.append(
            ("pose", f"the pose is a reflection (scale {m['scale']:.5g}, or det R < 0): a "
             "mirrored scan or mirrored landmarks")
        )  # fmt: skip
    bound, ratio = g["max_scale_ratio"], m["scale_ratio"]
    if bound is not None and m["landmark_scale"] is not None:
        if ratio is None or not 1 / bound <= ratio <= bound:
            shown = "undefined" if ratio is None else f"{ratio:.3g}x"
            fails.append(
                ("scale_ratio", f"the pose's scale {m['scale']:.5g} is {shown} the landmarks-only "
                 f"(Umeyama) scale {m['landmark_scale']:.5g}, outside 1/{bound:.3g}x to "
                 f"{bound:.3g}x (registration.gate.max_scale_ratio)")
            )  # fmt: skip
    fails += _judge_landmarks(m, g)
    for check, metric, key, what, fmt, is_max in _BOUNDS:
        if metric not in m:  # a later stage's metric, or nothing baked
            continue
        value, bound = m[metric], g[key]
        if value is None:
            if check == "residual" and all(name != "residual" for name, _ in fails):
                fails.append((check, f"{what} is NaN: no face vertex is covered by the scan"))
            continue
        if bound is not None and ((value > bound) if is_max else (value < bound)):
            rel = "above" if is_max else "below"
            fails.append(
                (check, f"{what} {fmt.format(value)} is {rel} registration.gate.{key} "
                 f"{fmt.format(bound)}")
            )  # fmt: skip
    return fails


@dataclass
class Gate:
    """The gate of one registration: thresholds, mode, the scan file, what failed so far.

    :meth:`check` records failed checks; in ``refuse`` mode (and for a non-finite pose in
    either mode) it raises :class:`RegistrationRejected` at once.
    """

    thresholds: dict
    on_fail: str
    path: str
    progress: object = print
    failed: list = field(default_factory=list)
    messages: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)

    def check(self, stage: str, metrics: dict) -> None:
        """Record ``metrics`` of ``stage`` (``rigid``, ``fit``) and judge them."""
        self.metrics[stage] = metrics
        fails = []
        for name, message in _judge(metrics, self.thresholds):
            if name not in self.failed:  # a check fails once (the first stage, the first bound)
                self.failed.append(name)
                self.messages.append(f"{name} ({stage}): {message}")
                fails.append(name)
        if fails and (self.on_fail == "refuse" or not metrics["pose_finite"]):
            raise RegistrationRejected(
                self.path, self.failed, self.messages, self.metrics, self.on_fail
            )
        for message in self.messages[len(self.messages) - len(fails) :]:
            self.progress(f"warning: quality gate: {message}")

    @property
    def passed(self) -> bool:
        return not self.failed

    def as_dict(self) -> dict:
        """The report's ``gate`` entry."""
        return {
            "passed": self.passed,
            "failed": list(self.failed),
            "messages": list(self.messages),
            "on_fail": self.on_fail,
            "metrics": self.metrics,
            "thresholds": dict(self.thresholds),
        }
