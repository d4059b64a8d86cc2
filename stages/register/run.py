"""Register one raw scan to the face model and bake its textures (the stage's entry points)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from stages.atlas import skin_triangles
from stages.errors import InputError
from stages.facemodel import FaceModel, load
from stages.imageio import write_image
from stages.io import atomic_path, write_text

from .bake import bake_tile
from .fit import LinearModel, correspondences, fit_model, measured_vertices, refine
from .geometry import SurfaceQuery, vertex_normals
from .rigid import Similarity, coarse_alignment, umeyama
from .scan import Scan, load_scan

__all__ = [
    "DEFAULT_PARAMS",
    "RegistrationResult",
    "check_params",
    "read_registration",
    "register_scan",
    "run_register",
]

#: Registration parameters; distances are fractions of the face bounding-box diagonal.
DEFAULT_PARAMS: dict = {
    "seed": 0,  # coarse search sampling
    "coarse_samples": 3000,  # scan points used by the principal-axes search
    "rigid_iterations": 15,
    "rigid_max_distance": 0.12,  # pair rejection distance, first rigid iteration
    "rigid_keep": 0.8,  # fraction of closest pairs kept (trimmed ICP)
    # fit and refine against the scan mesh displaced by its own displacement map (the measured
    # surface: the map undoes the mesh's reconstruction noise); the map blurred by this many
    # texels first (blurring only lost accuracy in the simulated library: 1.5 and 3 texels)
    "measured_surface": True,
    "measured_blur": 0.0,
    # model fit, first phase: from the rigid pose into the basin of the solution, with landmarks
    # and a shrinking rejection distance
    "fit_iterations": 40,
    "fit_tolerance": 2e-5,  # stop once the fitted surface moves less (RMS) in one step
    "fit_max_distance": 0.04,
    "fit_keep": 0.9,
    "min_distance": 0.012,  # rejection distance of the last fit iteration and of refinement
    "point_weight": 0.01,  # point-to-point weight beside point-to-plane
    "landmark_weight": 0.02,  # total weight of landmarks.json pairs relative to surface pairs
    "reg_identity": 1e-5,  # Tikhonov weight per pair on identity coefficients
    "reg_expression": 1e-5,  # ... on expression coefficients of expression scans
    "reg_expression_neutral": 3e-3,  # ... on expression coefficients of neutral scans
    # bounds of the expression coefficients in the polish (ARKit-style weights are in [0, 1]);
    # None: free
    "expression_bounds": [0.0, 1.0],
    # model fit, second phase (polish) from the first one's result, on pairs within
    # min_distance: near the solution, trimming by a quantile cuts the pairs that carry the
    # expression, and the noisy landmarks and the prior on expression coefficients pull them
    # away along directions that point-to-plane pairs barely see (surface sliding), so the
    # polish keeps nearly every pair and, for expression scans, drops both
    "polish_iterations": 30,  # at most; at least half of them
    "polish_tolerance": 2e-6,  # stop once the fitted surface moves less (RMS) in one step
    "polish_keep": 0.95,  # trims the deepest furrows (the model cannot follow them) as outliers
    "polish_landmark_weight": 0.0,  # ... of expression scans (whose identity is held)
    "polish_landmark_weight_neutral": 0.02,  # ... of neutral scans: pins the identity's sliding
    "polish_reg_expression": 0.0,  # Tikhonov weight on expression coefficients of expression scans
    "refine_iterations": 3,
    "smoothness": 10.0,  # bi-Laplacian weight of the offsets
    "damping": 1e-4,
    "carry_neutral_offsets": True,  # start expression fits from the neutral's offsets
    "covered_distance": 0.012,  # vertex coverage / residual rejection distance
    "bake_distance": 0.002,  # texel coverage distance
    # the surface an expression scan's displacement is measured from: "fit" (the model fit,
    # which starts from the neutral's refined offsets, so the neutral's detail cancels and
    # every wrinkle stays in the map) or "refined" (the refinement also follows the furrows
    # and takes part of them out of the map)
    "expression_bake_surface": "fit",
    "pad": 8,  # island padding iterations of the baked textures
}


def check_params(params: dict | None) -> dict:
    """Defaults merged with ``params``; unknown keys are an InputError naming them."""
    params = dict(params or {})
    unknown = sorted(set(params) - set(DEFAULT_PARAMS))
    if unknown:
        raise InputError(
            f"unknown registration parameter(s) {unknown}; known: {sorted(DEFAULT_PARAMS)}"
        )
    out = dict(DEFAULT_PARAMS)
    out.update(params)
    bounds = out["expression_bounds"]
    if bounds is not None:
        try:
            lo, hi = (float(b) for b in bounds)
            ok = np.isfinite(lo) and np.isfinite(hi) and lo <= hi
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(
                "registration parameter expression_bounds must be [low, high] (finite, low <= "
                f"high) or null, got {bounds!r}"
            )
    if out["expression_bake_surface"] not in ("fit", "refined"):
        raise InputError(
            "registration parameter expression_bake_surface must be 'fit' or 'refined', "
            f"got {out['expression_bake_surface']!r}"
        )
    return out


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


def _bbox_diagonal(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def register_scan(
    model: FaceModel,
    scan_dir,
    *,
    identity_coeffs=None,
    neutral_npz=None,
    texture_size: int = 1024,
    params: dict | None = None,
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
    progress : callable

    Returns
    -------
    RegistrationResult
    """
    p = check_params(params)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    scan = load_scan(scan_dir)
    times["load"] = time.perf_counter() - t0
    progress(
        f"scan {scan.paths['mesh']}: {len(scan.vertices)} vertices, {len(scan.tris)} triangles, "
        f"albedo {scan.albedo.shape[1]}x{scan.albedo.shape[0]}, "
        f"landmarks {'yes' if scan.landmarks is not None else 'no'}"
    )
    n_id = len(model.identity_names)
    n_ex = len(model.expression_names)
    is_neutral = identity_coeffs is None and neutral_npz is None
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
        fixed_identity, offsets = _neutral_prior(model, identity_coeffs, neutral_npz)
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
    fit_idx = np.flatnonzero(fit_mask)
    diag = _bbox_diagonal(base[model.regions["face"]])
    surface = SurfaceQuery(scan.vertices, scan.tris)

    # ------------------------------------------------------------------ rigid
    t0 = time.perf_counter()
    if scan.landmarks is not None:
        pose = umeyama(base[model.landmarks], scan.landmarks)
        how = "landmarks (Umeyama)"
    else:
        rng = np.random.default_rng(int(p["seed"]))
        pose, scores = coarse_alignment(
            scan.vertices, base[fit_idx], base[skin], rng, n_samples=int(p["coarse_samples"])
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
        rigid_lin,
        skin_tris,
        fit_idx,
        surface,
        pose,
        np.zeros(0),
        iterations=int(p["rigid_iterations"]),
        max_distance=p["rigid_max_distance"] * diag,
        min_distance=p["fit_max_distance"] * diag,
        keep=p["rigid_keep"],
        point_weight=p["point_weight"],
        tol=p["fit_tolerance"] * diag,
    )
    times["rigid"] = time.perf_counter() - t0
    progress(
        f"rigid: {rinfo['iterations']} iterations, median distance "
        f"{rinfo.get('median', float('nan')):.4f}, scale {pose.scale:.5g}"
    )

    # ------------------------------------------------------------------ model fit
    t0 = time.perf_counter()
    if p["measured_surface"]:
        # the map is in model units: the rigid scale converts it (its error is a tiny fraction
        # of a height that is itself a fraction of a millimetre)
        measured = measured_vertices(
            scan.vertices,
            scan.tris,
            surface.vnormals,
            scan.uvs,
            scan.uv_tris,
            scan.displacement,
            pose.scale,
            sigma=p["measured_blur"],
            ignore=scan.edit,
        )
        surface = SurfaceQuery(measured, scan.tris)
        if flipped:
            surface.flip_normals()
    landmarks = None if scan.landmarks is None else (model.landmarks, scan.landmarks)
    coeffs, pose, finfo = fit_model(
        lin,
        skin_tris,
        fit_idx,
        surface,
        pose,
        np.zeros(len(basis)),
        iterations=int(p["fit_iterations"]),
        max_distance=p["fit_max_distance"] * diag,
        min_distance=p["min_distance"] * diag,
        keep=p["fit_keep"],
        point_weight=p["point_weight"],
        tol=p["fit_tolerance"] * diag,
        landmarks=landmarks,
        landmark_weight=p["landmark_weight"],
    )
    if int(p["polish_iterations"]) > 0:
        coeffs, pose, pinfo = fit_model(
            polish_lin,
            skin_tris,
            fit_idx,
            surface,
            pose,
            coeffs,
            iterations=int(p["polish_iterations"]),
            max_distance=p["min_distance"] * diag,
            min_distance=p["min_distance"] * diag,
            keep=p["polish_keep"],
            point_weight=p["point_weight"],
            tol=p["polish_tolerance"] * diag,
            landmarks=landmarks,
            landmark_weight=p[
                "polish_landmark_weight_neutral" if is_neutral else "polish_landmark_weight"
            ],
        )
        finfo = {**pinfo, "iterations": finfo["iterations"] + pinfo["iterations"]}
    fit_vertices = lin.vertices(coeffs)
    times["fit"] = time.perf_counter() - t0
    if is_neutral:
        identity, expression = coeffs[:n_id], coeffs[n_id:]
    else:
        identity, expression = fixed_identity, coeffs
    progress(
        f"fit: {finfo['iterations']} iterations, median distance "
        f"{finfo.get('median', float('nan')):.4f}, |identity| {np.linalg.norm(identity):.3f}, "
        f"|expression| {np.linalg.norm(expression):.3f}"
    )

    # ------------------------------------------------------------------ refinement
    t0 = time.perf_counter()
    vertices = refine(
        fit_vertices,
        skin_tris,
        model.edges,
        skin,
        surface,
        pose,
        iterations=int(p["refine_iterations"]),
        max_distance=p["min_distance"] * diag,
        smoothness=p["smoothness"],
        damping=p["damping"],
    )
    normals = vertex_normals(vertices, skin_tris)
    skin_idx = np.flatnonzero(skin)
    _, full = correspondences(
        vertices,
        normals,
        skin_idx,
        surface,
        pose,
        p["covered_distance"] * diag,
        return_all=True,
    )
    covered = np.zeros(model.n_vertices, dtype=bool)
    covered[skin_idx] = full["valid"]
    residuals = np.full(model.n_vertices, np.nan)
    residuals[skin_idx[full["valid"]]] = full["distance"][full["valid"]]
    times["refine"] = time.perf_counter() - t0

    # ------------------------------------------------------------------ bake
    t0 = time.perf_counter()
    textures = {}
    if texture_size:
        bake_vertices, bake_normals = vertices, normals
        if not is_neutral and p["expression_bake_surface"] == "fit":
            bake_vertices = fit_vertices
            bake_normals = vertex_normals(fit_vertices, skin_tris)
        surface_model = SurfaceQuery(pose.inverse_apply(scan.vertices), scan.tris)
        if flipped:
            surface_model.flip_normals()
        for tile in model.skin_tiles:  # a handful of UDIM tiles
            textures[tile] = bake_tile(
                bake_vertices,
                bake_normals,
                skin_tris,
                model.uvs,
                skin_uv_tris,
                tile,
                int(texture_size),
                surface_model,
                scan.uvs,
                scan.uv_tris,
                scan.albedo,
                scan.displacement,
                p["bake_distance"] * diag,
                edit=scan.edit,
                pad=int(p["pad"]),
            )
            cov = textures[tile]["coverage"]
            inside = textures[tile]["inside"]
            progress(
                f"bake tile {tile}: {texture_size} px, coverage "
                f"{cov.sum() / max(inside.sum(), 1):.1%} of the island texels"
            )
    times["bake"] = time.perf_counter() - t0

    face = model.regions["face"]
    res_face = residuals[face & covered]
    diag_reg = _bbox_diagonal(vertices[face])
    median = float(np.median(res_face)) if res_face.size else float("nan")
    p95 = float(np.percentile(res_face, 95)) if res_face.size else float("nan")
    report = {
        "scan": scan.paths["mesh"],
        "kind": "neutral" if is_neutral else "expression",
        "rigid_init": how,
        "scan_vertices": int(len(scan.vertices)),
        "scan_triangles": int(len(scan.tris)),
        "face_bbox_diagonal": diag_reg,
        "residual_median": median,
        "residual_p95": p95,
        "residual_median_percent": 100 * median / diag_reg,
        "residual_p95_percent": 100 * p95 / diag_reg,
        "coverage_face": float(covered[face].mean()),
        "coverage_skin": float(covered[skin].mean()),
        "texture_coverage": {
            str(t): float(d["coverage"].sum() / max(d["inside"].sum(), 1))
            for t, d in textures.items()
        },
        "iterations": {
            "rigid": int(rinfo["iterations"]),
            "fit": int(finfo["iterations"]),
            "refine": int(p["refine_iterations"]),
        },
        "transform": pose.as_dict(),
        "seconds": {k: round(v, 3) for k, v in times.items()},
        "params": p,
    }
    progress(
        f"residual median {median:.4f} ({report['residual_median_percent']:.3f}% of the face "
        f"diagonal), p95 {p95:.4f}, face coverage {report['coverage_face']:.1%}; seconds "
        + ", ".join(f"{k} {v:.2f}" for k, v in times.items())
    )
    return RegistrationResult(
        vertices=vertices,
        fit_vertices=fit_vertices,
        identity=np.asarray(identity, dtype=np.float64),
        expression=np.asarray(expression, dtype=np.float64),
        identity_names=list(model.identity_names),
        expression_names=list(model.expression_names),
        transform=pose,
        residuals=residuals,
        covered=covered,
        textures=textures,
        report=report,
        scan=scan,
    )


# ---------------------------------------------------------------------- outputs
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
    import cv2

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


def write_outputs(
    model: FaceModel,
    result: RegistrationResult,
    out_npz,
    out_textures_dir,
    out_report_json,
    out_preview_png,
) -> None:
    """Write the npz, baked textures, report and preview of a registration atomically."""
    T = result.transform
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
        write_text(out_report_json, json.dumps(result.report, indent=2) + "\n")
    if out_preview_png is not None:
        write_image(out_preview_png, preview_image(model, result))


def run_register(
    model_path,
    scan_dir,
    out_npz,
    out_textures_dir,
    out_report_json,
    out_preview_png,
    *,
    neutral_npz=None,
    texture_size: int = 1024,
    params: dict | None = None,
    progress=print,
) -> RegistrationResult:
    """Register ``scan_dir`` against the model file and write every output.

    Outputs: ``out_npz`` (``vertices``, ``fit_vertices``, ``identity``, ``expression``,
    ``identity_names``, ``expression_names``, ``scale``, ``R``, ``t``, ``transform`` (3, 4)
    ``[sR | t]``, ``residuals``, ``covered``, ``model_name``); in ``out_textures_dir``
    ``albedo.<tile>.exr``, ``displacement.<tile>.exr``, ``coverage.<tile>.png`` and
    ``edit.<tile>.png`` (the baked edit layer, black without one) per skin tile; the report JSON
    and the preview PNG.
    """
    model = load(model_path)
    result = register_scan(
        model,
        scan_dir,
        neutral_npz=neutral_npz,
        texture_size=texture_size,
        params=params,
        progress=progress,
    )
    write_outputs(model, result, out_npz, out_textures_dir, out_report_json, out_preview_png)
    progress(f"wrote {out_npz}, textures in {out_textures_dir}, {out_report_json}")
    return result
