"""The phases of one registration, on data in memory: the linear problem, rigid alignment,
model fit, refinement, bake and report.

:func:`stages.register.run.register_scan` reads the scan (and the registered neutral of an
expression scan) and calls these in order; each takes what the earlier ones returned and
returns its own result, with the seconds it took. Nothing here reads or writes files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from stages.facemodel import FaceModel
from stages.facemodel.surface import skin_triangles

from .bake import BakeMesh, BakeScan, bake_tile
from .fit import (
    FitSchedule,
    LinearModel,
    RefineSettings,
    correspondences,
    fit_model,
    measured_vertices,
    refine,
)
from .geometry import SurfaceQuery, vertex_normals
from .rigid import Similarity, coarse_alignment, umeyama
from .scan import Scan

__all__ = [
    "FitResult",
    "Phases",
    "Problem",
    "Refinement",
    "RigidResult",
    "bake_textures",
    "bbox_diagonal",
    "model_fit",
    "refine_fit",
    "registration_report",
    "rigid_alignment",
    "setup_problem",
]


def bbox_diagonal(points: np.ndarray) -> float:
    """Length of the diagonal of the axis-aligned bounding box of ``points`` (N, 3)."""
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


@dataclass
class Problem:
    """The linear models of one scan and the model vertices they are fitted on.

    Attributes
    ----------
    is_neutral : bool
        Identity and expression coefficients are solved (else expression only).
    n_identity : int
        Identity coefficients at the head of the fitted coefficients of a neutral scan.
    fixed_identity : (I,) float64 or None
        The held identity of an expression scan.
    base : (V, 3) float64
        The starting shape: template, or held identity plus carried neutral offsets.
    lin, polish_lin, rigid_lin : LinearModel
        First fit phase (free), polish (bounded), rigid alignment (no coefficients).
    skin_tris, skin_uv_tris : (F, 3) int
        Skin triangles of the model and their UV triangles.
    skin : (V,) bool
        Vertices of the skin triangles.
    fit_idx : (N,) int
        Vertices that take part in the fit (face and neck skin).
    diag : float
        Face bounding-box diagonal of ``base``: the unit of the distance parameters.
    """

    is_neutral: bool
    n_identity: int
    fixed_identity: np.ndarray | None
    base: np.ndarray
    lin: LinearModel
    polish_lin: LinearModel
    rigid_lin: LinearModel
    skin_tris: np.ndarray
    skin_uv_tris: np.ndarray
    skin: np.ndarray
    fit_idx: np.ndarray
    diag: float


@dataclass
class RigidResult:
    """Rigid alignment of the model to the scan.

    Attributes
    ----------
    pose : Similarity
        Model -> scan.
    how : str
        How the pose was initialised (for the log and the report).
    flipped : bool
        The scan is wound inwards and its normals were flipped.
    info : dict
        What :func:`~stages.register.fit.fit_model` returned about the iterations.
    surface : SurfaceQuery
        The scan mesh, normals oriented like the model's.
    seconds : float
    """

    pose: Similarity
    how: str
    flipped: bool
    info: dict
    surface: SurfaceQuery
    seconds: float


@dataclass
class FitResult:
    """Model-span fit of the scan (both phases).

    Attributes
    ----------
    pose : Similarity
        Model -> scan.
    info : dict
        Iteration info of the last phase, ``iterations`` summed over both.
    vertices : (V, 3) float64
        The fitted model mesh.
    identity, expression : ndarray
        The identity (fitted or held) and expression coefficients.
    surface : SurfaceQuery
        The surface fitted to: the measured surface, or the scan mesh.
    seconds : float
    """

    pose: Similarity
    info: dict
    vertices: np.ndarray
    identity: np.ndarray
    expression: np.ndarray
    surface: SurfaceQuery
    seconds: float


@dataclass
class Refinement:
    """Per-vertex refinement of the fit and its distances to the scan.

    Attributes
    ----------
    vertices, normals : (V, 3) float64
    covered : (V,) bool
        Skin vertices with a scan point within the covered distance.
    residuals : (V,) float64
        Distance to the scan, NaN where uncovered.
    seconds : float
    """

    vertices: np.ndarray
    normals: np.ndarray
    covered: np.ndarray
    residuals: np.ndarray
    seconds: float


def setup_problem(
    model: FaceModel, p: dict, is_neutral: bool, fixed_identity=None, offsets=None
) -> Problem:
    """The linear models and fit vertices of a neutral or an expression scan.

    Parameters
    ----------
    model : FaceModel
    p : dict
        Checked registration parameters.
    is_neutral : bool
    fixed_identity : (I,) float64, optional
        The held identity of an expression scan.
    offsets : (V, 3) float64, optional
        Per-vertex offsets of the registered neutral, added to the base when
        ``carry_neutral_offsets``.
    """
    n_id = len(model.identity_names)
    n_ex = len(model.expression_names)
    lo_ex, hi_ex = (-np.inf, np.inf) if p["expression_bounds"] is None else p["expression_bounds"]
    if is_neutral:
        base = model.template.copy()
        basis = np.concatenate(
            [model.identity_basis.astype(np.float64), model.expression_basis.astype(np.float64)]
        )
        reg = np.concatenate(
            [np.full(n_id, p["reg_identity"]), np.full(n_ex, p["reg_expression_neutral"])]
        )
        polish_reg = reg
        lower = np.concatenate([np.full(n_id, -np.inf), np.full(n_ex, float(lo_ex))])
        upper = np.concatenate([np.full(n_id, np.inf), np.full(n_ex, float(hi_ex))])
        fixed_identity = None
    else:
        base = model.vertices(identity=fixed_identity)
        if offsets is not None and p["carry_neutral_offsets"]:
            base = base + offsets
        basis = model.expression_basis.astype(np.float64)
        reg = np.full(n_ex, p["reg_expression"])
        polish_reg = np.full(n_ex, p["polish_reg_expression"])
        lower, upper = np.full(n_ex, float(lo_ex)), np.full(n_ex, float(hi_ex))
    if p["expression_bounds"] is None:
        lower = upper = None
    # the first phase is free: a coefficient held at a bound far from the solution lets others
    # compensate for it and ends in a local minimum that the polish cannot leave
    lin = LinearModel(base, basis, reg)
    polish_lin = LinearModel(base, basis, polish_reg, lower, upper)
    rigid_lin = LinearModel(base, np.zeros((0, model.n_vertices, 3)), np.zeros(0))

    skin_tris, skin_uv_tris = skin_triangles(model)
    skin = np.zeros(model.n_vertices, dtype=bool)
    skin[np.unique(skin_tris)] = True
    fit_mask = (model.regions["face"] | model.regions["neck"]) & skin & model.regions["skin"]
    return Problem(
        is_neutral=is_neutral,
        n_identity=n_id,
        fixed_identity=fixed_identity,
        base=base,
        lin=lin,
        polish_lin=polish_lin,
        rigid_lin=rigid_lin,
        skin_tris=skin_tris,
        skin_uv_tris=skin_uv_tris,
        skin=skin,
        fit_idx=np.flatnonzero(fit_mask),
        diag=bbox_diagonal(base[model.regions["face"]]),
    )


def rigid_alignment(
    model: FaceModel, scan: Scan, problem: Problem, p: dict, progress=print
) -> RigidResult:
    """Initial pose (landmarks, else a principal-axes search), normal orientation, then
    trimmed rigid ICP of the base shape to the scan mesh.
    """
    base, fit_idx, skin_tris, diag = problem.base, problem.fit_idx, problem.skin_tris, problem.diag
    surface = SurfaceQuery(scan.vertices, scan.tris)
    t0 = time.perf_counter()
    if scan.landmarks is not None:
        pose = umeyama(base[model.landmarks], scan.landmarks)
        how = "landmarks (Umeyama)"
    else:
        rng = np.random.default_rng(int(p["seed"]))
        pose, scores = coarse_alignment(
            scan.vertices,
            base[fit_idx],
            base[problem.skin],
            rng,
            n_samples=int(p["coarse_samples"]),
        )
        how = f"principal axes, best of {len(scores)} candidates"
    progress(f"rigid init from {how}: scale {pose.scale:.5g}")
    # orient the scan normals like the model's (a scan may be wound either way)
    x_normals = vertex_normals(base, skin_tris)
    probe = surface.query(pose.apply(base[fit_idx]))
    dots = np.einsum("ij,ij->i", probe["normal"] @ pose.R, x_normals[fit_idx])
    near = probe["distance"] / pose.scale < p["rigid_max_distance"] * diag
    flipped = bool(near.sum() > 16 and np.median(dots[near]) < 0)
    if flipped:
        surface.flip_normals()
        progress("scan faces are wound inwards: normals flipped")
    _, pose, rinfo = fit_model(
        problem.rigid_lin,
        skin_tris,
        fit_idx,
        surface,
        pose,
        np.zeros(0),
        FitSchedule(
            iterations=int(p["rigid_iterations"]),
            max_distance=p["rigid_max_distance"] * diag,
            min_distance=p["fit_max_distance"] * diag,
            keep=p["rigid_keep"],
            point_weight=p["point_weight"],
            tol=p["fit_tolerance"] * diag,
        ),
    )
    seconds = time.perf_counter() - t0
    progress(
        f"rigid: {rinfo['iterations']} iterations, median distance "
        f"{rinfo.get('median', float('nan')):.4f}, scale {pose.scale:.5g}"
    )
    return RigidResult(pose, how, flipped, rinfo, surface, seconds)


def model_fit(
    model: FaceModel, scan: Scan, problem: Problem, rigid: RigidResult, p: dict, progress=print
) -> FitResult:
    """Fit pose and coefficients from the rigid pose: the free first phase with landmarks and a
    shrinking rejection distance, then the bounded polish; against the measured surface when
    ``measured_surface``.
    """
    diag = problem.diag
    surface, pose = rigid.surface, rigid.pose
    t0 = time.perf_counter()
    if p["measured_surface"]:
        # the map is in model units: the rigid scale converts it (its error is a tiny fraction
        # of a height that is itself a fraction of a millimetre)
        measured = measured_vertices(
            scan,
            surface.vnormals,
            model_unit_displacement(model, scan, pose.scale),
            pose.scale,
            sigma=p["measured_blur"],
            ignore=scan.edit,
        )
        surface = SurfaceQuery(measured, scan.tris)
        if rigid.flipped:
            surface.flip_normals()
    landmarks = None if scan.landmarks is None else (model.landmarks, scan.landmarks)
    shared = {"min_distance": p["min_distance"] * diag, "point_weight": p["point_weight"]}
    coeffs, pose, finfo = fit_model(
        problem.lin,
        problem.skin_tris,
        problem.fit_idx,
        surface,
        pose,
        np.zeros(len(problem.lin.basis)),
        FitSchedule(
            iterations=int(p["fit_iterations"]),
            max_distance=p["fit_max_distance"] * diag,
            keep=p["fit_keep"],
            tol=p["fit_tolerance"] * diag,
            landmark_weight=p["landmark_weight"],
            **shared,
        ),
        landmarks=landmarks,
    )
    if int(p["polish_iterations"]) > 0:  # from the first fit, on pairs within min_distance
        polish_landmarks = "polish_landmark_weight" + ("_neutral" if problem.is_neutral else "")
        coeffs, pose, pinfo = fit_model(
            problem.polish_lin,
            problem.skin_tris,
            problem.fit_idx,
            surface,
            pose,
            coeffs,
            FitSchedule(
                iterations=int(p["polish_iterations"]),
                max_distance=shared["min_distance"],
                keep=p["polish_keep"],
                tol=p["polish_tolerance"] * diag,
                landmark_weight=p[polish_landmarks],
                **shared,
            ),
            landmarks=landmarks,
        )
        finfo = {**pinfo, "iterations": finfo["iterations"] + pinfo["iterations"]}
    fit_vertices = problem.lin.vertices(coeffs)
    seconds = time.perf_counter() - t0
    if problem.is_neutral:
        identity, expression = coeffs[: problem.n_identity], coeffs[problem.n_identity :]
    else:
        identity, expression = problem.fixed_identity, coeffs
    progress(
        f"fit: {finfo['iterations']} iterations, median distance "
        f"{finfo.get('median', float('nan')):.4f}, |identity| {np.linalg.norm(identity):.3f}, "
        f"|expression| {np.linalg.norm(expression):.3f}"
    )
    return FitResult(pose, finfo, fit_vertices, identity, expression, surface, seconds)


def refine_fit(model: FaceModel, problem: Problem, fit: FitResult, p: dict) -> Refinement:
    """Per-vertex refinement of the fit, then the coverage and residuals of the skin vertices."""
    diag, skin = problem.diag, problem.skin
    t0 = time.perf_counter()
    vertices = refine(
        fit.vertices,
        problem.skin_tris,
        model.edges,
        skin,
        fit.surface,
        fit.pose,
        RefineSettings(
            max_distance=p["min_distance"] * diag,
            iterations=int(p["refine_iterations"]),
            smoothness=p["smoothness"],
            damping=p["damping"],
        ),
    )
    normals = vertex_normals(vertices, problem.skin_tris)
    skin_idx = np.flatnonzero(skin)
    _, full = correspondences(
        vertices,
        normals,
        skin_idx,
        fit.surface,
        fit.pose,
        p["covered_distance"] * diag,
        return_all=True,
    )
    covered = np.zeros(model.n_vertices, dtype=bool)
    covered[skin_idx] = full["valid"]
    residuals = np.full(model.n_vertices, np.nan)
    residuals[skin_idx[full["valid"]]] = full["distance"][full["valid"]]
    seconds = time.perf_counter() - t0
    return Refinement(vertices, normals, covered, residuals, seconds)


def model_unit_displacement(model: FaceModel, scan: Scan, pose_scale: float) -> np.ndarray:
    """The scan's displacement map in model units (``scan.json`` may store it in another unit:
    a length unit, or the mesh's own, converted by the pose's scale)."""
    if scan.meta is None:
        return scan.displacement
    factor = scan.meta.displacement_factor(model.meta.get("units"), abs(float(pose_scale)))
    if factor == 1.0:
        return scan.displacement
    return (scan.displacement * np.float32(factor)).astype(np.float32)


def bake_textures(
    model: FaceModel,
    scan: Scan,
    problem: Problem,
    fit: FitResult,
    refined: Refinement,
    flipped: bool,
    texture_size: int,
    p: dict,
    progress=print,
) -> tuple[dict, float]:
    """Bake the scan's albedo and displacement into each skin tile of the model's UVs.

    Expression scans are baked from the fit when ``expression_bake_surface`` is ``"fit"``,
    everything else from the refined mesh; ``texture_size`` 0 bakes nothing.

    Returns
    -------
    textures : dict of tile -> dict
        What :func:`~stages.register.bake.bake_tile` returned per tile.
    seconds : float
    """
    t0 = time.perf_counter()
    textures = {}
    if texture_size:
        bake_vertices, bake_normals = refined.vertices, refined.normals
        if not problem.is_neutral and p["expression_bake_surface"] == "fit":
            bake_vertices = fit.vertices
            bake_normals = vertex_normals(fit.vertices, problem.skin_tris)
        surface_model = SurfaceQuery(fit.pose.inverse_apply(scan.vertices), scan.tris)
        if flipped:
            surface_model.flip_normals()
        displacement = model_unit_displacement(model, scan, fit.pose.scale)
        mesh = BakeMesh(
            bake_vertices, bake_normals, problem.skin_tris, model.uvs, problem.skin_uv_tris
        )
        source = BakeScan(
            surface_model, scan.uvs, scan.uv_tris, scan.albedo, displacement, scan.edit
        )
        for tile in model.skin_tiles:  # a handful of UDIM tiles
            textures[tile] = bake_tile(
                mesh,
                source,
                tile,
                int(texture_size),
                p["bake_distance"] * problem.diag,
                pad=int(p["pad"]),
            )
            cov = textures[tile]["coverage"]
            inside = textures[tile]["inside"]
            progress(
                f"bake tile {tile}: {texture_size} px, coverage "
                f"{cov.sum() / max(inside.sum(), 1):.1%} of the island texels"
            )
    return textures, time.perf_counter() - t0


#: Registration QA: a covered face vertex farther than this from the scan (percent of the face
#: diagonal, about 1 mm on an adult face) counts as far in the report's ``far_share_face``.
FAR_PERCENT = 0.5


@dataclass
class Phases:
    """What the phases of one registration found, for its report and its quality gate.

    Attributes
    ----------
    problem : Problem
    rigid : RigidResult
    fit : FitResult
    refined : Refinement
    textures : dict of tile -> dict
        What :func:`bake_textures` baked (empty when nothing was baked).
    times : dict of phase -> float
        Seconds of every phase.
    """

    problem: Problem
    rigid: RigidResult
    fit: FitResult
    refined: Refinement
    textures: dict
    times: dict


def registration_report(
    model: FaceModel, scan: Scan, phases: Phases, p: dict, progress=print
) -> dict:
    """The report of one registration (residuals, coverage, iterations, pose, seconds,
    parameters); logs its summary line.
    """
    problem, rigid, fit, refined = phases.problem, phases.rigid, phases.fit, phases.refined
    textures, times = phases.textures, phases.times
    face = model.regions["face"]
    residuals, covered = refined.residuals, refined.covered
    res_face = residuals[face & covered]
    diag_reg = bbox_diagonal(refined.vertices[face])
    median = float(np.median(res_face)) if res_face.size else float("nan")
    p95 = float(np.percentile(res_face, 95)) if res_face.size else float("nan")
    report = {
        "scan": scan.paths["mesh"],
        "kind": "neutral" if problem.is_neutral else "expression",
        "rigid_init": rigid.how,
        "scan_vertices": int(len(scan.vertices)),
        "scan_triangles": int(len(scan.tris)),
        # what MeshLab's clean-up changed in the scan mesh (counts per filter; empty: nothing)
        "mesh_cleanup": {k: int(v) for k, v in scan.cleanup.items() if v},
        "face_bbox_diagonal": diag_reg,
        "residual_median": median,
        "residual_p95": p95,
        "residual_median_percent": 100 * median / diag_reg,
        "residual_p95_percent": 100 * p95 / diag_reg,
        "coverage_face": float(covered[face].mean()),
        # covered face vertices farther from the scan than FAR_PERCENT of the face diagonal
        "far_percent": FAR_PERCENT,
        "far_share_face": float(np.mean(res_face > FAR_PERCENT / 100 * diag_reg))
        if res_face.size
        else float("nan"),
        "coverage_skin": float(covered[problem.skin].mean()),
        "texture_coverage": {
            str(t): float(d["coverage"].sum() / max(d["inside"].sum(), 1))
            for t, d in textures.items()
        },
        "iterations": {
            "rigid": int(rigid.info["iterations"]),
            "fit": int(fit.info["iterations"]),
            "refine": int(p["refine_iterations"]),
        },
        "transform": fit.pose.as_dict(),
        "seconds": {k: round(v, 3) for k, v in times.items()},
        "params": p,
    }
    progress(
        f"residual median {median:.4f} ({report['residual_median_percent']:.3f}% of the face "
        f"diagonal), p95 {p95:.4f}, face coverage {report['coverage_face']:.1%}; seconds "
        + ", ".join(f"{k} {v:.2f}" for k, v in times.items())
    )
    return report
