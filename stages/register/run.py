"""Register one raw scan to the face model and bake its textures (the stage's entry points)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from stages.errors import InputError
from stages.facemodel import FaceModel, load
from stages.imageio import write_image
from stages.io import atomic_path, write_text

from .gate import FitEvidence, Gate, check_gate, check_on_fail, fit_metrics, pose_metrics
from .params import DEFAULT_PARAMS, check_params
from .phases import (
    Phases,
    bake_textures,
    model_fit,
    refine_fit,
    registration_report,
    rigid_alignment,
    setup_problem,
)
from .rigid import Similarity
from .scan import Scan, load_scan

__all__ = [
    "DEFAULT_PARAMS",
    "RegistrationOutputs",
    "RegistrationResult",
    "check_params",
    "read_registration",
    "register_scan",
    "run_register",
]


@dataclass
class RegistrationResult:
    """Everything :func:`register_scan` found.

    Attributes
    ----------
    vertices : (V, 3) float64
        Registered mesh, model frame and topology.
    fit_vertices : (V, 3) float64
        The model-span fit before refinement.
    identity : (I,) float64
    expression : (X,) float64
    identity_names, expression_names : list of str
    transform : Similarity
        Model -> scan, ``scan = s R x + t``.
    residuals : (V,) float64
        Distance to the scan (model units), NaN where uncovered.
    covered : (V,) bool
    textures : dict of tile -> dict (``albedo`` (S, S, 3), ``displacement`` (S, S, 1),
        ``coverage`` (S, S) bool, ``inside`` (S, S) bool)
    report : dict
    scan : Scan
    """

    vertices: np.ndarray
    fit_vertices: np.ndarray
    identity: np.ndarray
    expression: np.ndarray
    identity_names: list
    expression_names: list
    transform: Similarity
    residuals: np.ndarray
    covered: np.ndarray
    textures: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    scan: Scan | None = None


def read_registration(path) -> dict:
    """Read a registration ``.npz`` (InputError naming the file when unreadable)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("registration file does not exist", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any failure means an unreadable file
        raise InputError(f"not a readable registration .npz ({exc})", path) from exc


def _neutral_prior(model: FaceModel, identity_coeffs, neutral_npz):
    """Identity coefficients and per-vertex offsets of the registered neutral (or None)."""
    offsets = None
    if neutral_npz is not None:
        data = read_registration(neutral_npz)
        for key in ("identity", "vertices"):
            if key not in data:
                raise InputError(f"registration file lacks {key!r}", neutral_npz)
        if data["vertices"].shape != (model.n_vertices, 3):
            raise InputError(
                f"registered neutral has {data['vertices'].shape[0]} vertices, the model has "
                f"{model.n_vertices}: registered against another model?",
                neutral_npz,
            )
        if identity_coeffs is None:
            identity_coeffs = data["identity"]
        expr = data["expression"] if "expression" in data else None
        offsets = data["vertices"] - model.vertices(identity=data["identity"], expression=expr)
    a = np.asarray(identity_coeffs, dtype=np.float64)
    if a.shape != (len(model.identity_names),):
        raise InputError(
            f"identity coefficients must have length {len(model.identity_names)}, got {a.shape}",
            neutral_npz,
        )
    return a, offsets


@dataclass
class ScanInput:
    """What a registration starts from: the scan and, for an expression scan, the identity.

    Attributes
    ----------
    scan : Scan
    is_neutral : bool
        Neither identity coefficients nor a registered neutral were given.
    identity : (I,) float64 or None
        The held identity of an expression scan.
    offsets : (V, 3) float64 or None
        Per-vertex offsets of the registered neutral (None without one).
    seconds : float
        Time spent loading the scan.
    """

    scan: Scan
    is_neutral: bool
    identity: np.ndarray | None
    offsets: np.ndarray | None
    seconds: float


def _read_inputs(
    model: FaceModel, scan_dir, identity_coeffs, neutral_npz, progress=print
) -> ScanInput:
    """Load and check the scan, log its summary, then read and check the identity prior."""
    t0 = time.perf_counter()
    scan = load_scan(scan_dir, progress=progress)
    seconds = time.perf_counter() - t0
    progress(
        f"scan {scan.paths['mesh']}: {len(scan.vertices)} vertices, {len(scan.tris)} triangles, "
        f"albedo {scan.albedo.shape[1]}x{scan.albedo.shape[0]}, "
        f"landmarks {'yes' if scan.landmarks is not None else 'no'}"
    )
    is_neutral = identity_coeffs is None and neutral_npz is None
    identity = offsets = None
    if not is_neutral:
        identity, offsets = _neutral_prior(model, identity_coeffs, neutral_npz)
    return ScanInput(scan, is_neutral, identity, offsets, seconds)


def _check_rigid(checks: Gate, model, scan, problem, pose, base_landmarks) -> None:
    """The checks after the rigid alignment: the quality gate's pose and rigid landmark checks
    (landmarks in a wrong order also give a wrong scale: the gate names that cause first), then
    ``scan.json``'s declared unit against the pose's scale."""
    bound = checks.thresholds["max_rigid_landmark_residual_percent"]
    checks.check("rigid", pose_metrics(pose, base_landmarks, scan.landmarks, problem.diag, bound))
    if scan.meta is not None:
        scan.meta.check_scale(model.meta.get("units"), abs(pose.scale))


def register_scan(
    model: FaceModel,
    scan_dir,
    *,
    identity_coeffs=None,
    neutral_npz=None,
    texture_size: int = 1024,
    params: dict | None = None,
    gate: dict | None = None,
    on_fail: str | None = None,
    progress=print,
) -> RegistrationResult:
    """Fit the face model to one raw scan and bake its textures into the model's UVs.

    Parameters
    ----------
    model : FaceModel
    scan_dir : path
        Folder with ``scan.obj|ply``, ``albedo.*``, ``displacement.*``, optional
        ``landmarks.json``.
    identity_coeffs : (I,) array_like, optional
        Known identity: hold it fixed and solve expression coefficients.
    neutral_npz : path, optional
        The identity's registered neutral (its identity coefficients, and its per-vertex
        offsets as the starting shape when ``carry_neutral_offsets``). Without it and without
        ``identity_coeffs`` the scan is treated as a neutral scan: identity coefficients are
        solved with small, strongly regularised expression coefficients.
    texture_size : int
        Texels per tile edge of the baked textures (0 skips baking).
    params : dict, optional
        Overrides of :data:`DEFAULT_PARAMS`.
    gate : dict, optional
        Overrides of the quality gate's thresholds (``registration.gate``,
        :data:`~stages.register.gate.GATE_DEFAULTS`).
    on_fail : ``"refuse"`` or ``"warn"``, optional
        What a failed gate does (``registration.on_fail``; default ``"refuse"``).
    progress : callable

    Returns
    -------
    RegistrationResult
        Its report's ``gate`` entry holds the gate's verdict, metrics and thresholds.

    Raises
    ------
    InputError
        Bad input (named); :class:`~stages.register.gate.RegistrationRejected` (an InputError
        naming the scan mesh) when the quality gate fails and ``on_fail`` is ``"refuse"``.

    Notes
    -----
    The phases, in order: the scan in (:func:`_read_inputs`), the linear problem
    (:func:`~stages.register.phases.setup_problem`), rigid alignment
    (:func:`~stages.register.phases.rigid_alignment`), model fit
    (:func:`~stages.register.phases.model_fit`), refinement
    (:func:`~stages.register.phases.refine_fit`), bake
    (:func:`~stages.register.phases.bake_textures`) and the report
    (:func:`~stages.register.phases.registration_report`). The quality gate
    (:mod:`stages.register.gate`) checks the rigid pose and then the finished registration.
    """
    p = check_params(params)
    thresholds, mode = check_gate(gate), check_on_fail(on_fail)
    inputs = _read_inputs(model, scan_dir, identity_coeffs, neutral_npz, progress)
    scan = inputs.scan
    problem = setup_problem(model, p, inputs.is_neutral, inputs.identity, inputs.offsets)
    checks = Gate(thresholds, mode, scan.paths["mesh"], progress)
    rigid = rigid_alignment(model, scan, problem, p, progress)
    _check_rigid(checks, model, scan, problem, rigid.pose, problem.base[model.landmarks])
    fit = model_fit(model, scan, problem, rigid, p, progress)
    refined = refine_fit(model, problem, fit, p)
    textures, bake_seconds = bake_textures(
        model, scan, problem, fit, refined, rigid.flipped, texture_size, p, progress
    )
    times = {"load": inputs.seconds, "rigid": rigid.seconds, "fit": fit.seconds}
    times.update(refine=refined.seconds, bake=bake_seconds)
    phases = Phases(problem, rigid, fit, refined, textures, times)
    report = registration_report(model, scan, phases, p, progress)
    _check_fit(checks, model, scan, phases, report, p)
    return _result(model, scan, phases, report)


def _result(model: FaceModel, scan: Scan, phases: Phases, report: dict) -> RegistrationResult:
    """The registration's result from its phases and its report."""
    fit, refined = phases.fit, phases.refined
    return RegistrationResult(
        vertices=refined.vertices,
        fit_vertices=fit.vertices,
        identity=np.asarray(fit.identity, dtype=np.float64),
        expression=np.asarray(fit.expression, dtype=np.float64),
        identity_names=list(model.identity_names),
        expression_names=list(model.expression_names),
        transform=fit.pose,
        residuals=refined.residuals,
        covered=refined.covered,
        textures=phases.textures,
        report=report,
        scan=scan,
    )


def _check_fit(checks: Gate, model, scan, phases: Phases, report: dict, p: dict) -> None:
    """The quality gate's checks of the finished registration; its verdict goes into
    ``report["gate"]`` and the log."""
    problem, fit, refined = phases.problem, phases.fit, phases.refined
    evidence = FitEvidence(
        pose=fit.pose,
        fitted_landmarks=refined.vertices[model.landmarks],
        scan_landmarks=scan.landmarks,
        base_landmarks=problem.base[model.landmarks],
        scan_vertices=scan.vertices,
        skin_vertices=refined.vertices[refined.covered],
        n_covered_skin=int(refined.covered.sum()),
        covered_distance=p["covered_distance"] * problem.diag,
        diag=problem.diag,
    )
    bound = checks.thresholds["max_landmark_residual_percent"]
    checks.check("fit", fit_metrics(evidence, report, phases.textures, bound))
    report["gate"] = checks.as_dict()
    checks.progress(
        "quality gate: passed"
        if checks.passed
        else f"quality gate: FAILED ({', '.join(checks.failed)}); outputs are flagged"
    )


# ---------------------------------------------------------------------- outputs
def json_safe(obj):
    """``obj`` with every non-finite float (and numpy scalar or array) made JSON-safe: NaN
    and infinities become None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _splat(img, rows, cols, colours, radius=1):
    """Write colours at pixels (vectorised; later points win), squares of side 2r+1."""
    H, W = img.shape[:2]
    for dr in range(-radius, radius + 1):  # splat footprint offsets, not points
        for dc in range(-radius, radius + 1):
            r = rows + dr
            c = cols + dc
            ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            img[r[ok], c[ok]] = colours[ok]


def preview_image(model: FaceModel, result: RegistrationResult, size: int = 512) -> np.ndarray:
    """Front orthographic view: scan points (grey) under the registered mesh (green), and a
    residual heat map (blue 0 .. red at 1% of the face diagonal, black uncovered).

    Returns
    -------
    (size, 2 size, 3) float32 in [0, 1]
    """
    import cv2  # heavy: OpenCV, only for the preview figure

    skin = model.regions["skin"]
    verts = result.vertices[skin]
    scan_pts = result.transform.inverse_apply(result.scan.vertices)
    lo = verts[:, :2].min(axis=0)
    hi = verts[:, :2].max(axis=0)
    span = float((hi - lo).max()) * 1.08
    centre = 0.5 * (lo + hi)

    def pixels(pts):
        col = ((pts[:, 0] - centre[0]) / span + 0.5) * (size - 1)
        row = (0.5 - (pts[:, 1] - centre[1]) / span) * (size - 1)
        return np.round(row).astype(np.int64), np.round(col).astype(np.int64)

    left = np.zeros((size, size, 3), dtype=np.float32)
    order = np.argsort(scan_pts[:, 2])
    r, c = pixels(scan_pts[order])
    _splat(left, r, c, np.full((len(order), 3), 0.55, np.float32), radius=0)
    sub = np.flatnonzero(skin)
    order = sub[np.argsort(result.vertices[sub, 2])]
    r, c = pixels(result.vertices[order])
    z = result.vertices[order, 2]
    shade = 0.4 + 0.6 * (z - z.min()) / max(float(np.ptp(z)), 1e-12)
    colours = np.stack([0.1 * shade, shade, 0.2 * shade], 1).astype(np.float32)
    keep = np.arange(len(order)) % 2 == 0  # every other vertex: the scan shows through
    _splat(left, r[keep], c[keep], colours[keep], radius=0)

    right = np.zeros((size, size, 3), dtype=np.float32)
    diag = result.report.get("face_bbox_diagonal", 1.0)
    res = result.residuals[order]
    val = np.clip(np.nan_to_num(res, nan=0.0) / (0.01 * diag), 0, 1)
    heat = cv2.applyColorMap((val * 255).astype(np.uint8)[:, None], cv2.COLORMAP_JET)[:, 0]
    heat = heat[:, ::-1].astype(np.float32) / 255.0  # BGR -> RGB
    heat[~np.isfinite(res)] = 0.15
    _splat(right, r, c, heat, radius=1)
    return np.concatenate([left, right], axis=1)


@dataclass(frozen=True)
class RegistrationOutputs:
    """The files of one registration (see :func:`run_register`); None skips that output.

    Attributes
    ----------
    npz : path
    textures_dir : path or None
    report_json : path or None
    preview_png : path or None
    """

    npz: object
    textures_dir: object = None
    report_json: object = None
    preview_png: object = None


def write_outputs(
    model: FaceModel, result: RegistrationResult, outputs: RegistrationOutputs
) -> None:
    """Write the npz, baked textures, report and preview of a registration atomically.

    The report is strict JSON: non-finite numbers are written as ``null``.
    """
    out_npz, out_textures_dir = outputs.npz, outputs.textures_dir
    out_report_json, out_preview_png = outputs.report_json, outputs.preview_png
    T = result.transform
    gate = result.report.get("gate", {})
    with atomic_path(out_npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                vertices=result.vertices,
                fit_vertices=result.fit_vertices,
                identity=result.identity,
                expression=result.expression,
                identity_names=np.asarray(result.identity_names),
                expression_names=np.asarray(result.expression_names),
                scale=np.float64(T.scale),
                R=T.R,
                t=T.t,
                transform=np.concatenate([T.scale * T.R, T.t[:, None]], axis=1),
                residuals=result.residuals,
                covered=result.covered,
                model_name=np.asarray(model.name),
                gate_passed=np.bool_(gate.get("passed", True)),
                gate_failed=np.asarray(gate.get("failed", []), dtype=str),
            )
    if out_textures_dir is not None:
        os.makedirs(out_textures_dir, exist_ok=True)
        for tile, tex in result.textures.items():  # a handful of UDIM tiles
            d = os.fspath(out_textures_dir)
            write_image(os.path.join(d, f"albedo.{tile}.exr"), tex["albedo"])
            write_image(
                os.path.join(d, f"displacement.{tile}.exr"), tex["displacement"], dtype="float"
            )
            write_image(os.path.join(d, f"coverage.{tile}.png"), tex["coverage"].astype(np.float32))
            write_image(os.path.join(d, f"edit.{tile}.png"), tex["edit"])
    if out_report_json is not None:
        text = json.dumps(json_safe(result.report), indent=2, allow_nan=False)
        write_text(out_report_json, text + "\n")
    if out_preview_png is not None:
        write_image(out_preview_png, preview_image(model, result))


def run_register(
    model_path,
    scan_dir,
    outputs: RegistrationOutputs,
    *,
    neutral_npz=None,
    texture_size: int = 1024,
    params: dict | None = None,
    gate: dict | None = None,
    on_fail: str | None = None,
    progress=print,
) -> RegistrationResult:
    """Register ``scan_dir`` against the model file and write every output.

    Outputs (``outputs``): ``npz`` (``vertices``, ``fit_vertices``, ``identity``, ``expression``,
    ``identity_names``, ``expression_names``, ``scale``, ``R``, ``t``, ``transform`` (3, 4)
    ``[sR | t]``, ``residuals``, ``covered``, ``model_name``); in ``textures_dir``
    ``albedo.<tile>.exr``, ``displacement.<tile>.exr``, ``coverage.<tile>.png`` and
    ``edit.<tile>.png`` (the baked edit layer, black without one) per skin tile; the report JSON
    and the preview PNG. The npz also holds ``gate_passed`` and ``gate_failed`` (the quality
    gate's verdict, see :mod:`stages.register.gate`); a registration the gate refuses writes
    nothing.
    """
    model = load(model_path)
    result = register_scan(
        model,
        scan_dir,
        neutral_npz=neutral_npz,
        texture_size=texture_size,
        params=params,
        gate=gate,
        on_fail=on_fail,
        progress=progress,
    )
    write_outputs(model, result, outputs)
    progress(f"wrote {outputs.npz}, textures in {outputs.textures_dir}, {outputs.report_json}")
    return result
