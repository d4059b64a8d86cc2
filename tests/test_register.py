"""Tests of stages.register: accuracy against synthetic truth, rigid recovery, bad inputs.

The synthetic scan generator below does what the scan simulator does, minimally, so these tests
do not depend on it: the skin of a model mesh for known coefficients, split 1-to-4, sensor
noise, the back of the head and a disc under the chin dropped, a cylindrical UV atlas of its
own, textures sampled from analytic model-UV functions, a random similarity pose and optional
noisy landmarks. One more test registers a scan written by ``stages.simulate``.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stages.errors import InputError
from stages.facemodel.surface import rasterize_vertex_values, skin_triangles
from stages.imageio import read_image, write_image
from stages.mesh import Mesh, write_mesh
from stages.mesh.normals import vertex_normals
from stages.register import (
    RegistrationOutputs,
    read_registration,
    register_scan,
    rotation_angle_deg,
    run_register,
    umeyama,
)
from stages.register.fit import AtlasMesh, measured_vertices, solve_bounded
from stages.simulate.scan import subdivide
from stages.tension import tension
from stages.uvraster import barycentric_lookup, pad_islands, rasterize, texel_centres

QUIET = {"progress": lambda *_: None}


def albedo_fn(uv: np.ndarray) -> np.ndarray:
    """Analytic RGB albedo of model UV points, (M, 2) -> (M, 3) in [0.1, 0.9]."""
    u, v = uv[:, 0], uv[:, 1]
    r = 0.5 + 0.22 * np.sin(2 * np.pi * 3 * u + 0.5) * np.cos(2 * np.pi * 2 * v)
    g = 0.45 + 0.2 * np.cos(2 * np.pi * 2 * u - 1.0) + 0.1 * np.sin(2 * np.pi * 3 * v)
    b = 0.35 + 0.15 * np.sin(2 * np.pi * (u + v) * 2)
    return np.stack([r, g, b], 1)


def displacement_fn(uv: np.ndarray) -> np.ndarray:
    """Analytic displacement (cm) of model UV points, (M, 2) -> (M,)."""
    u, v = uv[:, 0], uv[:, 1]
    return 0.02 * np.sin(2 * np.pi * 5 * u) * np.sin(2 * np.pi * 4 * v)


def random_similarity(rng: np.random.Generator) -> dict:
    R = Rotation.random(random_state=rng).as_matrix()
    scale = float(rng.choice([10.0, 0.01, 1 / 2.54, rng.uniform(0.5, 2.0)]))
    t = rng.normal(0.0, 30.0, 3) * scale
    return {"scale": scale, "R": R, "t": t}


def make_scan(
    model,
    out_dir,
    vertices: np.ndarray,
    rng: np.random.Generator,
    *,
    size: int = 256,
    landmarks: bool = True,
    levels: int = 1,
    noise: float = 0.01,
    pose: dict | None = None,
    crop: bool = True,
    landmark_noise: float = 0.1,
    relief: bool = True,
) -> dict:
    """Write ``scan.obj``, ``albedo.exr``, ``displacement.exr`` (and ``landmarks.json``).

    Parameters
    ----------
    vertices : (V, 3) true model-topology vertices (model frame)
    pose : dict with ``scale``, ``R``, ``t``; random when None
    relief : bool
        Write :func:`displacement_fn` as the displacement map (else zeros). Mesh plus map is the
        scanned surface, so without relief the scan's surface is its mesh.

    Returns
    -------
    dict with ``vertices`` (truth), ``transform`` and the scan's vertex count ``n_scan``.
    """
    os.makedirs(out_dir, exist_ok=True)
    vt, ut = skin_triangles(model)
    verts = np.asarray(vertices, dtype=np.float64)
    cuv = model.uvs[ut]
    for _ in range(levels):  # one or two splits
        verts, vt, cuv = subdivide(verts, vt, cuv)
    p = verts[vt]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    cent = p.mean(axis=1)
    keep = np.ones(len(vt), dtype=bool)
    skin_v = vertices[np.unique(skin_triangles(model)[0])]
    z_lo, z_hi = skin_v[:, 2].min(), skin_v[:, 2].max()
    if crop:
        lm = vertices[model.landmarks]
        face_scale = float(np.linalg.norm(lm[27] - lm[8]))
        keep &= fn[:, 2] > -0.2
        keep &= cent[:, 2] > z_lo + 0.4 * (z_hi - z_lo)
        chin = lm[8] + np.array([0.0, -0.12, -0.35]) * face_scale
        keep &= ~((np.linalg.norm(cent - chin, axis=1) < 0.35 * face_scale) & (fn[:, 1] < -0.2))
    cx = 0.5 * (skin_v[:, 0].min() + skin_v[:, 0].max())
    cz = 0.5 * (z_lo + z_hi)
    ang = np.arctan2(verts[:, 0] - cx, verts[:, 2] - cz)
    tang = ang[vt]
    keep &= (tang.max(1) - tang.min(1)) < 1.0
    radius = float(np.median(np.hypot(skin_v[:, 0] - cx, skin_v[:, 2] - cz)))
    proj = np.stack([ang * radius, verts[:, 1]], 1)
    q = proj[vt]
    cross = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 1, 1] - q[:, 0, 1]) * (
        q[:, 2, 0] - q[:, 0, 0]
    )
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    keep &= cross > 0.15 * area2  # no folds in the atlas
    vt, cuv = vt[keep], cuv[keep]
    used, inverse = np.unique(vt, return_inverse=True)
    vt = inverse.reshape(-1, 3)
    verts, proj = verts[used], proj[used]
    lo, hi = proj.min(0), proj.max(0)
    uvs = 0.03 + 0.94 * (proj - lo) / float((hi - lo).max())
    # a cylindrical projection is not injective near folds (eyelids, lips): drop triangles whose
    # atlas area is mostly owned by other triangles, as a scanner's atlas would not overlap
    probe = 4 * size
    _, _, owner = rasterize(uvs, vt, np.zeros((len(vt), 3, 1)), probe)
    owned = np.bincount(owner[owner >= 0], minlength=len(vt))
    q = uvs[vt] * probe
    area = 0.5 * np.abs(
        (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
        - (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0])
    )
    fine = (area < 4) | (owned >= 0.6 * area)
    vt, cuv = vt[fine], cuv[fine]
    used, inverse = np.unique(vt, return_inverse=True)
    vt = inverse.reshape(-1, 3)
    verts, uvs = verts[used], uvs[used]
    # noise along the normal and a little tangential
    verts = verts + rng.normal(0.0, noise, verts.shape)
    # textures in the scan atlas: model UV of every scan texel, then the analytic functions
    img_uv, cov, _ = rasterize(uvs, vt, cuv, size)
    flat = img_uv.reshape(-1, 2)
    albedo = albedo_fn(flat).reshape(size, size, 3)
    disp = displacement_fn(flat).reshape(size, size, 1) * float(relief)
    albedo = pad_islands(albedo * cov[..., None], cov, iterations=4)
    disp = pad_islands(disp * cov[..., None], cov, iterations=4)
    pose = pose or random_similarity(rng)
    R = np.asarray(pose["R"], dtype=np.float64)
    scan_v = pose["scale"] * verts @ R.T + np.asarray(pose["t"])
    write_mesh(os.path.join(out_dir, "scan.obj"), Mesh(vertices=scan_v, faces=vt, uvs=uvs))
    write_image(os.path.join(out_dir, "albedo.exr"), albedo.astype(np.float32), dtype="float")
    write_image(os.path.join(out_dir, "displacement.exr"), disp.astype(np.float32), dtype="float")
    if landmarks:
        lm = vertices[model.landmarks] + rng.normal(0.0, landmark_noise, (68, 3))
        pts = pose["scale"] * lm @ R.T + np.asarray(pose["t"])
        with open(os.path.join(out_dir, "landmarks.json"), "w") as fh:
            json.dump({"convention": "ibug68", "points": pts.tolist()}, fh)
    return {
        "vertices": np.asarray(vertices, dtype=np.float64),
        "transform": {"scale": float(pose["scale"]), "R": R, "t": np.asarray(pose["t"])},
        "n_scan": int(len(scan_v)),
    }


# ---------------------------------------------------------------------------- helpers
def face_errors(model, registered, truth) -> tuple[float, float]:
    """Median and 95th percentile face-region vertex error, % of the face bbox diagonal."""
    face = model.regions["face"]
    diag = float(np.linalg.norm(np.ptp(truth[face], axis=0)))
    err = np.linalg.norm(registered[face] - truth[face], axis=1)
    return 100 * float(np.median(err)) / diag, 100 * float(np.percentile(err, 95)) / diag


def hockey_texels(model, size: int) -> dict:
    """Per skin tile, texels whose triangle lies wholly in the hockey region."""
    tiles = rasterize_vertex_values(model, model.regions["hockey"].astype(np.float32), size, 0)
    return {t: (img[..., 0] > 0.999) & cov for t, (img, cov) in tiles.items()}


def baked_albedo_psnr(model, result, size: int) -> float:
    """PSNR (dB, peak 1) of the baked albedo against albedo_fn over covered hockey texels."""
    sq, n = 0.0, 0
    for tile, mask in hockey_texels(model, size).items():
        tex = result.textures[tile]
        m = mask & tex["coverage"]
        u, v = texel_centres(size, tile)
        truth = albedo_fn(np.stack([u[m], v[m]], 1))
        sq += float(((tex["albedo"][m] - truth) ** 2).sum())
        n += truth.size
    return float(10 * np.log10(1.0 / (sq / n)))


def face_tension_r(model, reg_neutral, reg_expr, true_neutral, true_expr) -> float:
    face = model.regions["face"]
    t_reg = tension(reg_neutral, reg_expr, model.edges)[face]
    t_true = tension(true_neutral, true_expr, model.edges)[face]
    return float(np.corrcoef(t_reg, t_true)[0, 1])


DEMO_EXPRESSIONS = {
    "smile": {"mouthSmile_L": 0.8, "mouthSmile_R": 0.8, "eyeSquint_L": 0.4, "eyeSquint_R": 0.4},
    "brows": {"browInnerUp_L": 0.9, "browInnerUp_R": 0.9, "jawOpen": 0.4},
}


def _weights(model, names: dict) -> dict:
    """Expression weights, dropping names the model lacks (the demo and ICT name sets differ)."""
    out = {}
    for k, w in names.items():
        for cand in (k, k.replace("_L", "Left").replace("_R", "Right")):
            if cand in model.expression_names:
                out[cand] = w
    assert out, f"none of {list(names)} in the model"
    return out


def register_identity(
    model, root, seed: int, size: int, expressions: dict, landmarks=(True,), scan_size=None
):
    """Write and register a neutral and expression scans of one random identity.

    ``size`` is the baked texture size, ``scan_size`` that of the scan's own textures.

    Returns a dict: truth vertices and transforms, results per scan name.
    """
    rng = np.random.default_rng(seed)
    a = np.clip(rng.standard_normal(len(model.identity_names)), -2.0, 2.0)
    out = {"identity": a, "truth": {}, "transform": {}, "result": {}}
    neutral_v = model.vertices(identity=a)
    scans = {"neutral": neutral_v}
    for name, w in expressions.items():
        scans[name] = model.vertices(identity=a, expression=_weights(model, w))
    names = list(scans)
    for k, name in enumerate(names):  # a few scans
        lm = landmarks[k % len(landmarks)]
        info = make_scan(
            model, os.path.join(root, name), scans[name], rng, size=scan_size or size, landmarks=lm
        )
        out["truth"][name] = scans[name]
        out["transform"][name] = info["transform"]
        out[f"landmarks_{name}"] = lm
    npz = os.path.join(root, "neutral.npz")
    out["result"]["neutral"] = run_register(
        model.meta.get("_path") or _save_model(model, root),
        os.path.join(root, "neutral"),
        RegistrationOutputs(
            npz,
            os.path.join(root, "textures", "neutral"),
            os.path.join(root, "neutral.json"),
            os.path.join(root, "neutral.png"),
        ),
        texture_size=size,
        **QUIET,
    )
    out["npz"] = npz
    for name in names[1:]:  # expression scans
        out["result"][name] = register_scan(
            model, os.path.join(root, name), neutral_npz=npz, texture_size=size, **QUIET
        )
    return out


def _save_model(model, root) -> str:
    path = os.path.join(root, "face_model.npz")
    model.save(path)
    return path


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def demo_run(demo_model, tmp_path_factory):
    root = str(tmp_path_factory.mktemp("register_demo"))
    return register_identity(
        demo_model, root, seed=11, size=256, expressions=DEMO_EXPRESSIONS, landmarks=(True, False)
    )


@pytest.fixture(scope="module")
def ict_run(ict_model, tmp_path_factory):
    root = str(tmp_path_factory.mktemp("register_ict"))
    expressions = {"smile": DEMO_EXPRESSIONS["smile"]}
    return register_identity(
        ict_model,
        root,
        seed=5,
        size=256,
        expressions=expressions,
        landmarks=(False, True),
        scan_size=512,  # its cylindrical atlas squeezes eyelids and lips: a finer scan texture
    )


# ---------------------------------------------------------------------------- accuracy
@pytest.mark.slow
@pytest.mark.parametrize("scan", ["neutral", "smile", "brows"])
def test_demo_vertex_error(demo_model, demo_run, scan):
    med, p95 = face_errors(demo_model, demo_run["result"][scan].vertices, demo_run["truth"][scan])
    assert med < 0.5, f"{scan}: median {med:.3f}%"
    assert p95 < 1.5, f"{scan}: p95 {p95:.3f}%"


@pytest.mark.slow
@pytest.mark.parametrize("scan", ["neutral", "smile"])
def test_ict_vertex_error(ict_model, ict_run, scan):
    med, p95 = face_errors(ict_model, ict_run["result"][scan].vertices, ict_run["truth"][scan])
    assert med < 0.5, f"{scan}: median {med:.3f}%"
    assert p95 < 1.5, f"{scan}: p95 {p95:.3f}%"


@pytest.mark.slow
@pytest.mark.parametrize("scan", ["neutral", "smile", "brows"])
def test_demo_rigid_recovery(demo_run, scan):
    """The recovered similarity matches the seeded one, with (neutral, brows) and without
    (smile) landmarks."""
    T = demo_run["transform"][scan]
    got = demo_run["result"][scan].transform
    assert rotation_angle_deg(got.R, T["R"]) < 1.0
    assert abs(got.scale / T["scale"] - 1) < 0.005


@pytest.mark.slow
def test_ict_rigid_recovery(ict_run):
    for scan in ("neutral", "smile"):  # without and with landmarks
        T = ict_run["transform"][scan]
        got = ict_run["result"][scan].transform
        assert rotation_angle_deg(got.R, T["R"]) < 1.0, scan
        assert abs(got.scale / T["scale"] - 1) < 0.005, scan


@pytest.mark.slow
def test_demo_albedo_psnr(demo_model, demo_run):
    for scan in ("neutral", "smile", "brows"):
        psnr = baked_albedo_psnr(demo_model, demo_run["result"][scan], 256)
        assert psnr >= 30.0, f"{scan}: {psnr:.1f} dB"


@pytest.mark.slow
def test_ict_albedo_psnr(ict_model, ict_run):
    for scan in ("neutral", "smile"):
        psnr = baked_albedo_psnr(ict_model, ict_run["result"][scan], 256)
        assert psnr >= 30.0, f"{scan}: {psnr:.1f} dB"


@pytest.mark.slow
def test_demo_baked_displacement(demo_model, demo_run):
    """Registered surface plus baked displacement is the scanned surface: the map's relief comes
    back, plus the sensor noise of the scan mesh (0.01 cm against a 0.02 cm amplitude).

    Registration follows the measured surface (mesh plus map), so the map's long waves end up in
    the registered geometry and its fine relief in the baked map; their sum along the normal,
    measured from the true mesh, is the scan's relief whatever the split.
    """
    res = demo_run["result"]["neutral"]
    mask = hockey_texels(demo_model, 256)[1001] & res.textures[1001]["coverage"]
    u, v = texel_centres(256, 1001)
    truth = displacement_fn(np.stack([u[mask], v[mask]], 1))
    baked = res.textures[1001]["displacement"][..., 0][mask]
    # the true mesh in the registration's model frame (through the true and the found pose)
    T = demo_run["transform"]["neutral"]
    true_v = res.transform.inverse_apply(
        T["scale"] * demo_run["truth"]["neutral"] @ np.asarray(T["R"]).T + T["t"]
    )
    vt, ut = skin_triangles(demo_model)
    tri, bary = barycentric_lookup(demo_model.uvs, ut, 256, 1001)
    t, b = vt[tri[mask]], bary[mask].astype(np.float64)
    normal = np.einsum("mk,mkj->mj", b, vertex_normals(true_v, vt)[t])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    height = np.einsum("mj,mj->m", np.einsum("mk,mkj->mj", b, res.vertices[t] - true_v[t]), normal)
    relief = baked + height
    assert np.corrcoef(relief, truth)[0, 1] > 0.7
    assert np.sqrt(np.mean((relief - truth) ** 2)) < 0.015
    assert abs(np.mean(relief - truth)) < 0.003


@pytest.mark.slow
@pytest.mark.parametrize("scan", ["smile", "brows"])
def test_demo_expression_coefficients(demo_model, demo_run, scan):
    """Expression weights come back within their bounds [0, 1], with no spurious ones: the
    polish (nearly every pair kept, no landmark noise, no prior pulling along the directions
    the surface does not see) leaves an RMS error of about 0.03 to 0.04 here, with 1 mm
    landmark noise (the first phase alone, trimmed and with landmarks: 0.07 to 0.11)."""
    weights = _weights(demo_model, DEMO_EXPRESSIONS[scan])
    truth = np.array([weights.get(n, 0.0) for n in demo_model.expression_names])
    got = demo_run["result"][scan].expression
    assert got.min() >= 0.0 and got.max() <= 1.0
    rms = float(np.sqrt(np.mean((got - truth) ** 2)))
    assert rms < 0.06, f"{scan}: coefficient RMS error {rms:.3f}"


@pytest.mark.slow
@pytest.mark.parametrize("scan", ["smile", "brows"])
def test_demo_tension_correlation(demo_model, demo_run, scan):
    r = face_tension_r(
        demo_model,
        demo_run["result"]["neutral"].vertices,
        demo_run["result"][scan].vertices,
        demo_run["truth"]["neutral"],
        demo_run["truth"][scan],
    )
    assert r >= 0.9, f"{scan}: r = {r:.3f}"


@pytest.mark.slow
def test_ict_tension_correlation(ict_model, ict_run):
    r = face_tension_r(
        ict_model,
        ict_run["result"]["neutral"].vertices,
        ict_run["result"]["smile"].vertices,
        ict_run["truth"]["neutral"],
        ict_run["truth"]["smile"],
    )
    assert r >= 0.9, f"r = {r:.3f}"


@pytest.mark.slow
def test_outputs_written(demo_model, demo_run):
    z = read_registration(demo_run["npz"])
    V = demo_model.n_vertices
    assert z["vertices"].shape == (V, 3)
    assert z["identity"].shape == (len(demo_model.identity_names),)
    assert z["expression"].shape == (len(demo_model.expression_names),)
    assert list(z["expression_names"]) == demo_model.expression_names
    assert z["R"].shape == (3, 3) and z["t"].shape == (3,) and float(z["scale"]) > 0
    assert z["covered"].dtype == bool and z["covered"].shape == (V,)
    assert np.isnan(z["residuals"][~z["covered"]]).all()
    assert np.isfinite(z["residuals"][z["covered"]]).all()
    root = os.path.dirname(demo_run["npz"])
    for tile in demo_model.skin_tiles:
        tex = os.path.join(root, "textures", "neutral")
        assert read_image(os.path.join(tex, f"albedo.{tile}.exr"), channels=3).shape[:2] == (
            256,
            256,
        )
        read_image(os.path.join(tex, f"displacement.{tile}.exr"), channels=1)
        read_image(os.path.join(tex, f"coverage.{tile}.png"))
    with open(os.path.join(root, "neutral.json")) as fh:
        report = json.load(fh)
    for key in ("residual_median", "residual_p95", "residual_median_percent", "coverage_face"):
        assert np.isfinite(report[key])
    assert set(report["seconds"]) >= {"rigid", "fit", "refine", "bake"}
    assert report["gate"]["passed"] and bool(z["gate_passed"]) and len(z["gate_failed"]) == 0
    assert read_image(os.path.join(root, "neutral.png")).shape[1] == 1024


# ---------------------------------------------------------------------------- self / rigid
def test_model_topology_scan_registers_to_itself(demo_model, tmp_path):
    """A scan that is the model mesh itself, already aligned: (near) zero error, identity pose.

    The residual to the scan is zero; the vertex error left (median ~0.01%, p95 ~0.3% of the
    diagonal) is sliding along the surface that no closest-point term can see, bounded by the coefficient prior.
    """
    rng = np.random.default_rng(3)
    a = np.clip(rng.standard_normal(len(demo_model.identity_names)), -2, 2)
    v = demo_model.vertices(identity=a)
    pose = {"scale": 1.0, "R": np.eye(3), "t": np.zeros(3)}
    make_scan(
        demo_model,
        tmp_path,
        v,
        rng,
        levels=0,
        noise=0.0,
        pose=pose,
        crop=False,
        size=64,
        landmark_noise=0.0,  # exact landmarks: they also pin the sliding along the surface
        relief=False,  # the scanned surface is the model mesh itself
    )
    res = register_scan(demo_model, tmp_path, texture_size=0, **QUIET)
    med, p95 = face_errors(demo_model, res.vertices, v)
    assert med < 0.05 and p95 < 0.5, (med, p95)
    assert np.nanmedian(res.residuals) < 1e-3
    assert rotation_angle_deg(res.transform.R, np.eye(3)) < 0.1
    assert abs(res.transform.scale - 1) < 3e-3
    assert np.linalg.norm(res.transform.t) < 0.05


def test_umeyama_exact():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    y = 3.5 * x @ R.T + np.array([1.0, -2.0, 0.5])
    T = umeyama(x, y)
    assert abs(T.scale - 3.5) < 1e-9 and rotation_angle_deg(T.R, R) < 1e-6
    np.testing.assert_allclose(T.apply(x), y, atol=1e-9)


def test_measured_vertices():
    """Vertices move along their normals by scale x the map sampled at their UVs; a vertex on a
    seam takes the mean of its corners; ignored texels take the heights around them."""
    n = 9
    g = np.linspace(0.1, 0.9, n)
    u, v = np.meshgrid(g, g)
    verts = np.stack([u.ravel(), v.ravel(), np.zeros(n * n)], 1)
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    normals = np.tile([0.0, 0.0, 1.0], (n * n, 1))
    uvs = verts[:, :2].copy()
    size = 64
    x = (np.arange(size) + 0.5) / size
    image = np.tile(0.01 * x, (size, 1)).astype(np.float32)  # height 0.01 u
    out = measured_vertices(AtlasMesh(verts, tris, uvs, tris), normals, image, 2.0)
    np.testing.assert_allclose(out[:, :2], verts[:, :2])
    np.testing.assert_allclose(out[:, 2], 2.0 * 0.01 * verts[:, 0], atol=1e-6)
    # a seam: the first triangle's corners use UVs shifted by +0.05 in u
    uvs2 = np.concatenate([uvs, uvs[tris[0]] + [0.05, 0.0]])
    uv_tris = tris.copy()
    uv_tris[0] = len(uvs) + np.arange(3)
    out2 = measured_vertices(AtlasMesh(verts, tris, uvs2, uv_tris), normals, image, 1.0)
    corner = tris[0, 0]
    uses = np.count_nonzero(tris == corner)
    expect = 0.01 * (verts[corner, 0] + 0.05 / uses)
    assert abs(out2[corner, 2] - expect) < 1e-6
    # a speckle marked in the edit layer does not leak into the blurred heights
    spiky = image.copy()
    spiky[30:34, 30:34] = 1.0
    ignore = np.zeros_like(image)
    ignore[30:34, 30:34] = 1.0
    for sigma in (0.0, 2.0):
        out3 = measured_vertices(
            AtlasMesh(verts, tris, uvs, tris), normals, spiky, 1.0, sigma=sigma, ignore=ignore
        )
        np.testing.assert_allclose(out3[:, 2], 0.01 * verts[:, 0], atol=2e-4)


def test_bounded_solve_kkt():
    """The bounded step minimises x^T N x - 2 g^T x over the box (KKT conditions hold)."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(60, 8))
    N = A.T @ A
    g = A.T @ rng.normal(size=60) * 3.0
    lo, hi = np.full(8, 0.0), np.full(8, 1.0)
    lo[-2:], hi[-2:] = -np.inf, np.inf  # free parameters (the pose) beside bounded ones
    x = solve_bounded(N, g, lo, hi)
    assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9)
    grad = N @ x - g
    at_lo = np.isclose(x, lo)
    at_hi = np.isclose(x, hi)
    free = ~at_lo & ~at_hi
    assert at_lo.any() or at_hi.any()  # the problem is one where a bound is active
    np.testing.assert_allclose(grad[free], 0.0, atol=1e-7 * np.abs(g).max())
    assert np.all(grad[at_lo] >= -1e-7 * np.abs(g).max())
    assert np.all(grad[at_hi] <= 1e-7 * np.abs(g).max())
    np.testing.assert_allclose(solve_bounded(N, g), np.linalg.solve(N, g))


# ---------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def good_scan(demo_model, tmp_path_factory):
    root = tmp_path_factory.mktemp("good_scan")
    rng = np.random.default_rng(2)
    make_scan(demo_model, root, demo_model.template, rng, size=32)
    return root


def _break(kind: str, d) -> str:
    """Damage the copied scan folder ``d``; return the path the error must name."""
    obj = os.path.join(d, "scan.obj")
    if kind == "no_uvs":
        lines = [ln for ln in open(obj).read().splitlines() if not ln.startswith("vt")]
        lines = [
            ln.replace("/", " ").split()[0:1] + [c.split("/")[0] for c in ln.split()[1:]]
            if ln.startswith("f ")
            else [ln]
            for ln in lines
        ]
        open(obj, "w").write("\n".join(" ".join(p) for p in lines) + "\n")
        return obj
    if kind == "no_faces":
        lines = [ln for ln in open(obj).read().splitlines() if not ln.startswith("f ")]
        open(obj, "w").write("\n".join(lines) + "\n")
        return obj
    if kind == "nan_vertex":
        text = open(obj).read().splitlines()
        i = next(k for k, ln in enumerate(text) if ln.startswith("v "))
        text[i] = "v nan 0 0"
        open(obj, "w").write("\n".join(text) + "\n")
        return obj
    if kind == "non_manifold":  # two extra faces on the first face's first edge
        text = open(obj).read().splitlines()
        c = next(ln for ln in text if ln.startswith("f ")).split()[1:]
        n_v = sum(ln.startswith("v ") for ln in text) + 1
        n_t = sum(ln.startswith("vt ") for ln in text) + 1
        text += ["v 0 0 99", "vt 0.5 0.5"] + [f"f {c[0]} {c[1]} {n_v}/{n_t}"] * 2
        open(obj, "w").write("\n".join(text) + "\n")
        return obj
    lm = os.path.join(d, "landmarks.json")
    if kind == "landmarks_count":
        data = json.load(open(lm))
        data["points"] = data["points"][:60]
        json.dump(data, open(lm, "w"))
        return lm
    if kind == "landmarks_empty":
        open(lm, "w").close()
        return lm
    if kind == "landmarks_malformed":
        open(lm, "w").write('{"convention": "ibug68", "points": [[1, 2, "x"]')
        return lm
    alb = os.path.join(d, "albedo.exr")
    if kind == "albedo_unreadable":
        open(alb, "wb").write(b"not an exr file")
        return alb
    if kind == "albedo_channels":
        write_image(alb, np.zeros((16, 16), np.float32))
        return alb
    disp = os.path.join(d, "displacement.exr")
    if kind == "displacement_channels":
        write_image(disp, np.zeros((16, 16, 3), np.float32))
        return disp
    raise AssertionError(kind)


BAD_KINDS = [
    "no_uvs",
    "no_faces",
    "nan_vertex",
    "landmarks_count",
    "landmarks_empty",
    "landmarks_malformed",
    "albedo_unreadable",
    "albedo_channels",
    "displacement_channels",
]


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_bad_input_names_file(demo_model, good_scan, tmp_path, kind):
    d = tmp_path / "scan"
    shutil.copytree(good_scan, d)
    path = _break(kind, str(d))
    with pytest.raises(InputError) as err:
        register_scan(demo_model, d, texture_size=0, **QUIET)
    assert err.value.path is not None and os.path.samefile(err.value.path, path), str(err.value)


def test_non_manifold_scan_is_repaired(good_scan, tmp_path):
    """Two copies of a face on an edge: pymeshlab's clean-up removes one copy and the faces the
    edge still has too many of (one progress line says so); the scan then loads."""
    from stages.mesh.topology import edge_face_counts
    from stages.register.scan import load_scan

    d = tmp_path / "scan"
    shutil.copytree(good_scan, d)
    before = load_scan(d, progress=lambda *_: None)
    assert not any(before.cleanup.values())
    _break("non_manifold", str(d))
    lines = []
    scan = load_scan(d, progress=lines.append)
    assert scan.cleanup["duplicate_faces"] == 1 and scan.cleanup["duplicate_vertices"] == 0
    assert len(lines) == 1 and "duplicate face" in lines[0], lines
    assert edge_face_counts(scan.tris, len(scan.vertices))[1].max() <= 2
    removed = scan.cleanup["duplicate_faces"] + scan.cleanup["non_manifold_faces"]
    assert len(scan.tris) == len(before.tris) + 2 - removed


def test_non_manifold_scan_left_by_the_repair_names_the_file(good_scan, tmp_path, monkeypatch):
    """What the repair does not fix is still refused (the repair stubbed out to leave it)."""
    from stages.mesh.meshlab import CLEANUP_KEYS, Cleaned
    from stages.register import scan as scan_module

    def no_repair(v, tris, uv_tris, path, force=False):
        return Cleaned(v, tris, uv_tris, dict.fromkeys(CLEANUP_KEYS, 0))

    d = tmp_path / "scan"
    shutil.copytree(good_scan, d)
    path = _break("non_manifold", str(d))
    monkeypatch.setattr(scan_module, "clean_triangles", no_repair)
    with pytest.raises(InputError, match="scan mesh is non-manifold") as err:
        scan_module.load_scan(d, progress=lambda *_: None)
    assert os.path.samefile(err.value.path, path)


def test_unknown_parameter(demo_model, good_scan):
    with pytest.raises(InputError, match="unknown registration parameter"):
        register_scan(demo_model, good_scan, params={"smoothnes": 1.0}, **QUIET)


# ---------------------------------------------------------------------------- the simulator
@pytest.mark.slow
def test_simulated_identity(demo_model, tmp_path):
    """Register a neutral and one expression written by stages.simulate against its truth."""
    sim = pytest.importorskip("stages.simulate")
    expressions = {"smile": _weights(demo_model, DEMO_EXPRESSIONS["smile"])}
    try:
        sim.simulate_identity(
            demo_model,
            "id000",
            tmp_path,
            seed=0,
            identity_index=0,
            expressions=expressions,
            texture_size=256,
            progress=lambda *_: None,
        )
    except Exception as exc:  # noqa: BLE001 - the simulator is developed alongside
        pytest.skip(f"stages.simulate is not usable yet ({type(exc).__name__}: {exc})")
    ident = tmp_path / "id000"
    npz = tmp_path / "neutral.npz"
    res = run_register(
        _save_model(demo_model, str(tmp_path)),
        ident / "neutral",
        RegistrationOutputs(
            npz, tmp_path / "tex", tmp_path / "neutral.json", tmp_path / "neutral.png"
        ),
        texture_size=256,
        **QUIET,
    )
    expr = register_scan(demo_model, ident / "smile", neutral_npz=npz, texture_size=0, **QUIET)
    truth_n = sim.load_truth(ident, "neutral")
    truth_e = sim.load_truth(ident, "smile")
    # the scan mesh carries smooth sensor noise that its displacement map undoes: fitted to the
    # measured surface and polished, the weights come back to about 0.02 RMS (about 0.1 with
    # the first phase alone on the mesh)
    weights = np.array([truth_e["weights"].get(n, 0.0) for n in demo_model.expression_names])
    rms = float(np.sqrt(np.mean((expr.expression - weights) ** 2)))
    assert rms < 0.07, rms
    for name, r, t in (("neutral", res, truth_n), ("smile", expr, truth_e)):
        med, p95 = face_errors(demo_model, r.vertices, t["vertices"])
        assert med < 0.5 and p95 < 1.5, (name, med, p95)
        T = t["transform"]
        assert rotation_angle_deg(r.transform.R, T["R"]) < 1.0, name
        assert abs(r.transform.scale / T["scale"] - 1) < 0.005, name
    r = face_tension_r(
        demo_model, res.vertices, expr.vertices, truth_n["vertices"], truth_e["vertices"]
    )
    assert r >= 0.9, r


@pytest.mark.slow
@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_8bit_albedo_is_decoded_from_srgb(demo_model, good_scan, tmp_path, ext):
    """An 8-bit albedo (a photograph's PNG or JPEG) holds sRGB values: the scan reader gives
    back the linear albedo of the EXR it was made from (to 8-bit and JPEG precision)."""
    import cv2

    from stages.imageio import is_display_encoded, linear_to_srgb
    from stages.register.scan import load_scan

    d = tmp_path / "scan"
    shutil.copytree(good_scan, d)
    linear = load_scan(d).albedo
    os.remove(d / "albedo.exr")
    encoded = np.round(255.0 * linear_to_srgb(np.clip(linear, 0.0, 1.0))).astype(np.uint8)
    path = d / f"albedo{ext}"
    assert cv2.imwrite(str(path), encoded[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98])
    assert is_display_encoded(path) and not is_display_encoded(good_scan / "albedo.exr")
    got = load_scan(d).albedo
    tol = 0.004 if ext == ".png" else 0.03
    assert np.median(np.abs(got - linear)) < tol, np.median(np.abs(got - linear))
    # read as linear data it would be much too bright (the bug this guards against)
    assert np.median(np.abs(encoded / 255.0 - linear)) > 5 * tol
    # and the baked texture is the EXR's (the albedo does not move the registration)
    from stages.register import register_scan

    quiet = {"progress": lambda *_: None}
    exr = register_scan(demo_model, good_scan, texture_size=32, **quiet).textures
    baked = register_scan(demo_model, d, texture_size=32, **quiet).textures
    for tile, t in exr.items():
        np.testing.assert_array_equal(baked[tile]["coverage"], t["coverage"])
        cov = t["coverage"]
        diff = np.abs(baked[tile]["albedo"][cov] - t["albedo"][cov])
        assert np.median(diff) < tol and cov.any(), np.median(diff)
