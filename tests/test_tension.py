"""Mesh tension against analytic answers (cylinders, rotations, bends, small graphs)."""

from __future__ import annotations

import numpy as np
import pytest

from stages.mesh import Polygons, edges
from stages.tension import TensionParams, VertexGraph, tension, weights, weights_addon


def cylinder(n_around=24, n_along=12, radius=1.0, length=4.0):
    """Open quad cylinder along z: (V, 3) vertices, Polygons, grid shape."""
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, length, n_along)
    A, Z = np.meshgrid(a, z)  # (n_along, n_around)
    verts = np.stack([radius * np.cos(A), radius * np.sin(A), Z], -1).reshape(-1, 3)
    i = np.arange(n_along - 1)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    j1 = (j + 1) % n_around
    quads = np.stack([i + j, i + j1, i + n_around + j1, i + n_around + j], -1).reshape(-1, 4)
    return verts, Polygons.from_array(quads)


def path_graph(n):
    return np.stack([np.arange(n - 1), np.arange(1, n)], 1)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.mark.parametrize("k", [0.5, 0.8, 1.0, 1.25, 2.0])
def test_uniform_scale_gives_one_minus_k(k):
    v, f = cylinder()
    t = tension(v, v * k, edges(f))
    np.testing.assert_allclose(t, 1 - k, atol=1e-12)


def test_rigid_motion_gives_zero():
    rng = np.random.default_rng(0)
    v, f = cylinder()
    moved = v @ random_rotation(rng).T + rng.normal(size=3) * 10
    np.testing.assert_allclose(tension(v, moved, edges(f)), 0.0, atol=1e-12)


def test_bent_cylinder_compresses_inside_and_expands_outside():
    v, f = cylinder(n_around=32, n_along=40, radius=0.5, length=6.0)
    # bend about the y axis with radius R: a point at (x, z) maps to the arc of radius R - x
    R = 3.0
    theta = v[:, 2] / R
    r = R - v[:, 0]
    bent = np.stack([R - r * np.cos(theta), v[:, 1], r * np.sin(theta)], 1)
    t = tension(v, bent, edges(f))
    inside = v[:, 0] > 0.45  # facing the centre of the bend
    outside = v[:, 0] < -0.45
    assert (t[inside] > 0.05).all()
    assert (t[outside] < -0.05).all()
    assert t[inside].mean() > 0 > t[outside].mean()


def test_batched_equals_per_frame():
    rng = np.random.default_rng(1)
    v, f = cylinder()
    e = edges(f)
    frames = v + rng.normal(scale=0.05, size=(3, 5) + v.shape)
    batched = tension(v, frames, e)
    assert batched.shape == (3, 5, len(v))
    single = np.stack([[tension(v, fr, e) for fr in row] for row in frames])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-12)
    c_b, x_b = weights(batched, e, TensionParams(2.0, 0.1, 2, -1))
    c_s = np.stack(
        [[weights(t, e, TensionParams(2.0, 0.1, 2, -1))[0] for t in row] for row in single]
    )
    np.testing.assert_allclose(c_b, c_s)


def test_float32_input_stays_float32():
    v, f = cylinder()
    t = tension(v, (v * 0.9).astype(np.float32), edges(f))
    assert t.dtype == np.float32
    np.testing.assert_allclose(t, 0.1, atol=1e-6)


def test_isolated_vertex_has_zero_tension():
    v, f = cylinder()
    v = np.vstack([v, [[9.0, 9.0, 9.0]]])
    t = tension(v, v * 0.5, edges(f))
    assert t[-1] == 0.0
    np.testing.assert_allclose(t[:-1], 0.5)


def test_known_value_on_a_single_vertex():
    # vertex 0 with two edges: one halves, one keeps its length -> t = 1 - (0.5 + 1) / 2
    rest = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    deformed = np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 1, 0]])
    t = tension(rest, deformed, np.array([[0, 1], [0, 2]]))
    assert t[0] == pytest.approx(0.25)
    assert t[1] == pytest.approx(0.5)
    assert t[2] == pytest.approx(0.0)


# ----------------------------------------------------------------------------- bad input
def test_bad_inputs_raise():
    v, f = cylinder()
    e = edges(f)
    with pytest.raises(ValueError, match="match the rest mesh"):
        tension(v, v[:-1], e)
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        tension(v, bad, e)
    with pytest.raises(ValueError, match="NaN"):
        tension(bad, v, e)
    dup = v.copy()
    dup[1] = dup[0]
    with pytest.raises(ValueError, match="zero-length"):
        tension(dup, v, e)
    with pytest.raises(ValueError, match="vertices"):
        tension(v, v, np.array([[0, len(v)]]))
    with pytest.raises(ValueError, match=r"\(E, 2\)"):
        tension(v, v, np.zeros((4, 3), dtype=int))
    with pytest.raises(ValueError, match="finite"):
        TensionParams(strength=float("nan"))
    with pytest.raises(ValueError, match="integer"):
        TensionParams(compression_iterations=1.5)
    with pytest.raises(ValueError, match="unknown tension parameter"):
        TensionParams.from_dict({"strenght": 2})
    with pytest.raises(ValueError, match="NaN"):
        weights(np.array([0.1, np.nan, 0.0]), path_graph(3))


# ----------------------------------------------------------------------------- weights
def test_strength_and_bias():
    e = path_graph(5)
    t = np.array([0.2, 0.1, 0.0, -0.1, -0.4])
    c, x = weights(t, e, TensionParams(strength=2.0))
    np.testing.assert_allclose(c, [0.4, 0.2, 0, 0, 0])
    np.testing.assert_allclose(x, [0, 0, 0, 0.2, 0.8])
    c, x = weights(t, e, TensionParams(strength=1.0, bias=0.1))  # bias favours compression
    np.testing.assert_allclose(c, [0.3, 0.2, 0.1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(x, [0, 0, 0, 0, 0.3], atol=1e-12)
    c, x = weights(t, e, TensionParams(strength=10.0))  # clipped to [0, 1]
    assert c.max() == 1.0 and x.max() == 1.0


def test_compression_dilation_and_erosion_on_a_path():
    e = path_graph(9)
    t = np.zeros(9)
    t[3:6] = 0.5  # compressed block of three vertices in the middle
    c, x = weights(t, e, TensionParams(compression_iterations=1))
    np.testing.assert_allclose(c, [0, 0, 0.5, 0.5, 0.5, 0.5, 0.5, 0, 0])
    assert not x.any()
    c, _ = weights(t, e, TensionParams(compression_iterations=2))
    assert np.count_nonzero(c) == 7
    c, _ = weights(t, e, TensionParams(compression_iterations=-1))
    np.testing.assert_allclose(c, [0, 0, 0, 0, 0.5, 0, 0, 0, 0])
    c, _ = weights(t, e, TensionParams(compression_iterations=-2))
    assert not c.any()
    # expansion iterations do not touch compression
    c, _ = weights(t, e, TensionParams(expansion_iterations=3))
    np.testing.assert_allclose(c, np.clip(t, 0, 1))


def test_expansion_propagates_independently():
    e = path_graph(7)
    t = np.array([0, 0, -0.5, -0.5, 0, 0, 0.0])
    c, x = weights(t, e, TensionParams(expansion_iterations=1, compression_iterations=-1))
    np.testing.assert_allclose(x, [0, 0.5, 0.5, 0.5, 0.5, 0, 0])
    assert not c.any()


def test_overlap_is_added_as_net():
    # compression dilates onto a vertex that is expanded: the values add (net = c - x)
    e = path_graph(3)
    t = np.array([0.6, -0.2, 0.0])
    c, x = weights(t, e, TensionParams(compression_iterations=1))
    np.testing.assert_allclose(c, [0.6, 0.4, 0.0])
    np.testing.assert_allclose(x, [0, 0, 0])
    c, x = weights(np.array([0.1, -0.5, 0.0]), e, TensionParams(compression_iterations=1))
    np.testing.assert_allclose(c, [0.1, 0, 0])
    np.testing.assert_allclose(x, [0, 0.4, 0])
    assert ((c == 0) | (x == 0)).all()


def test_dilation_on_a_grid_reaches_rings():
    n = 11
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    e = edges(Polygons.from_array(quads))
    g = VertexGraph(e, n * n)
    seed = np.zeros(n * n)
    seed[idx[5, 5]] = 1.0
    grown = g.dilate(seed, 2).reshape(n, n)
    rows, cols = np.nonzero(grown)
    # graph distance (Manhattan on a quad grid without diagonals) <= 2
    assert (np.abs(rows - 5) + np.abs(cols - 5) <= 2).all()
    assert len(rows) == 13
    np.testing.assert_array_equal(g.erode(grown.ravel(), 2).reshape(n, n), seed.reshape(n, n))


def test_addon_semantics_differ_as_documented():
    e = path_graph(9)
    t = np.zeros(9)
    t[2:7] = 0.5
    t[0] = 5e-4  # below the add-on's 1e-3 cut
    # bias: the add-on gives an untensioned vertex expansion equal to the bias
    _, x = weights_addon(t, e, TensionParams(bias=0.5))
    assert x[8] == pytest.approx(0.5)
    _, x_paper = weights(t, e, TensionParams(bias=0.5))
    assert x_paper[8] == 0.0
    # erosion: -2 iterations shrink the five-vertex block by one ring (paper: two)
    c_addon, _ = weights_addon(t, e, TensionParams(compression_iterations=-2))
    c_paper, _ = weights(t, e, TensionParams(compression_iterations=-2))
    assert np.count_nonzero(c_addon) == 3 and np.count_nonzero(c_paper) == 1
    # small values dropped
    c_addon, _ = weights_addon(t, e)
    c_paper, _ = weights(t, e)
    assert c_addon[0] == 0.0 and c_paper[0] == pytest.approx(5e-4)
    # strength after propagation: same support, scaled values
    c_addon, _ = weights_addon(t, e, TensionParams(strength=1.5, compression_iterations=1))
    np.testing.assert_allclose(c_addon[1:8], 0.75)


def test_addon_bias_comes_after_strength_and_merge():
    e = path_graph(5)
    t = np.array([0.2, 0.1, 0.0, -0.1, -0.4])
    c, x = weights_addon(t, e, TensionParams(strength=2.0, bias=0.1))
    np.testing.assert_allclose(c, [0.3, 0.1, 0, 0, 0], atol=1e-12)  # clip(2 t - 0.1)
    np.testing.assert_allclose(x, [0, 0, 0.1, 0.3, 0.9], atol=1e-12)  # clip(0.1 - 2 t)
    # nothing is clipped before the merge: stretch -1.5 plus dilated compression 0.6
    e = path_graph(3)
    t = np.array([0.6, -1.5, 0.0])
    c, x = weights_addon(t, e, TensionParams(compression_iterations=1))
    np.testing.assert_allclose(c, [0.6, 0, 0])
    np.testing.assert_allclose(x, [0, 0.9, 0])
    _, x_paper = weights(t, e, TensionParams(compression_iterations=1))
    assert x_paper[1] == pytest.approx(0.4)  # the paper clips expansion to 1 first
    c, x = weights_addon(t, e, TensionParams(strength=0.5, bias=-0.2))
    np.testing.assert_allclose(c, [0.5, 0, 0.2])
    np.testing.assert_allclose(x, [0, 0.55, 0])


def test_addon_erosion_lowers_from_within_the_set_first():
    e = path_graph(6)
    t = np.array([0.0, 0.2, 0.5, 0.5, 0.8, 0.0])
    # first iteration: the minimum over neighbours with |t| > 1e-3 only, the support stays
    c, _ = weights_addon(t, e, TensionParams(compression_iterations=-1))
    np.testing.assert_allclose(c, [0, 0.2, 0.2, 0.5, 0.5, 0])
    # the vertices that joined with 0 in the first iteration erode the border in the second
    c, _ = weights_addon(t, e, TensionParams(compression_iterations=-2))
    np.testing.assert_allclose(c, [0, 0, 0.2, 0.2, 0, 0])
    c_paper, _ = weights(t, e, TensionParams(compression_iterations=-1))
    np.testing.assert_allclose(c_paper, [0, 0, 0.2, 0.5, 0, 0])
    # the same for stretch, whose erosion takes the maximum of negative values
    c, x = weights_addon(-t, e, TensionParams(expansion_iterations=-1))
    np.testing.assert_allclose(x, [0, 0.2, 0.2, 0.5, 0.5, 0])
    assert not c.any()
    # dilation of stretch takes the minimum: the strongest stretch spreads
    _, x = weights_addon(-t, e, TensionParams(expansion_iterations=1))
    np.testing.assert_allclose(x, [0.2, 0.5, 0.5, 0.8, 0.8, 0.8])


def test_addon_threshold_is_strict_as_in_python_floats():
    e = path_graph(4)
    t = np.array([1e-3, -1e-3, 1.0000001e-3, -1.0000001e-3])
    c, x = weights_addon(t, e)
    np.testing.assert_array_equal(c, [0, 0, 1.0000001e-3, 0])
    np.testing.assert_array_equal(x, [0, 0, 0, 1.0000001e-3])
    # float32 values are taken at their exact value: float32(1e-3) is just above 1e-3
    below = np.nextafter(np.float32(1e-3), np.float32(0))
    t32 = np.array([1e-3, -1e-3, below, -below], dtype=np.float32)
    c, x = weights_addon(t32, e)
    assert c.dtype == np.float32
    np.testing.assert_array_equal(c, [np.float32(1e-3), 0, 0, 0])
    np.testing.assert_array_equal(x, [0, np.float32(1e-3), 0, 0])
    batch = np.stack([t, -t, np.zeros(4)])  # batched over frames like weights
    c_b, x_b = weights_addon(batch, e, TensionParams(2.0, 0.1, 1, -1))
    for k in range(3):
        c_k, x_k = weights_addon(batch[k], e, TensionParams(2.0, 0.1, 1, -1))
        np.testing.assert_array_equal(c_b[k], c_k)
        np.testing.assert_array_equal(x_b[k], x_k)


def test_tension_weights_equals_the_two_steps():
    from stages.tension import tension_weights

    rng = np.random.default_rng(3)
    v, f = cylinder()
    e = edges(f)
    frames = (v + rng.normal(scale=0.05, size=(7,) + v.shape)).astype(np.float32)
    params = TensionParams(1.5, -0.05, 1, 2)
    t, c, x = tension_weights(v, frames, e, params)
    np.testing.assert_allclose(t, tension(v, frames, e), atol=1e-6)
    c2, x2 = weights(tension(v, frames, e), e, params)
    np.testing.assert_allclose(c, c2, atol=1e-6)
    np.testing.assert_allclose(x, x2, atol=1e-6)
    assert t.dtype == np.float32 and c.shape == (7, len(v))


def _numpy_weights(t, e, params):
    """The numpy weighting, whatever kernel the environment picked."""
    from stages.tension import _paper_block, _split

    return _split(t, e, params, None, _paper_block)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_kernels_match_the_numpy_reference(dtype, monkeypatch):
    """The numba kernels (tension and the unpropagated weights) against the numpy code."""
    from stages import tension_jit
    from stages.tension import TensionOperator

    if not tension_jit.available():
        pytest.skip("numba not installed or TENSION_KERNEL=numpy")
    monkeypatch.setenv(tension_jit.KERNEL_ENV, "numba")  # compiled whatever the batch size
    rng = np.random.default_rng(11)
    v, f = cylinder(n_around=40, n_along=30)
    e = edges(f)
    frames = v * rng.uniform(0.7, 1.3, size=(9, 1, 3)) + rng.normal(scale=0.03, size=(9,) + v.shape)
    frames = frames.astype(dtype)
    op = TensionOperator(v, e, dtype)
    compiled = op.frame_major(frames)
    reference = op.vertex_major(frames).T
    assert compiled.dtype == dtype and compiled.flags.c_contiguous
    tol = 1e-6 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(compiled, reference, atol=tol)
    assert np.abs(reference).max() > 0.1  # the frames are strongly deformed
    np.testing.assert_array_equal(op(frames[3]), compiled[3])  # one frame, same kernel
    for params in (TensionParams(), TensionParams(3.0, 0.1, 0, 0), TensionParams(0.5, -0.2)):
        c, x = weights(compiled, e, params)
        c_ref, x_ref = _numpy_weights(compiled, e, params)
        np.testing.assert_allclose(c, c_ref, atol=tol)
        np.testing.assert_allclose(x, x_ref, atol=tol)
        assert c.dtype == dtype and ((c > 0) & (x > 0)).sum() == 0


def test_numpy_kernel_is_chosen_by_the_environment(tmp_path):
    """``TENSION_KERNEL=numpy`` runs the reference; a bad value is one clear error; small
    batches do not import numba."""
    import subprocess
    import sys

    code = (
        "from stages import tension_jit; import numpy as np; "
        "from stages.tension import tension; "
        "v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]); e = np.array([[0, 1], [1, 2], [0, 2]]); "
        "print(tension_jit.available(), tension(v, v * 0.5, e).round(6).tolist())"
    )
    env = {**__import__("os").environ, "TENSION_KERNEL": "numpy"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "False" and "0.5, 0.5, 0.5" in out.stdout
    env["TENSION_KERNEL"] = "fortran"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode != 0
    assert "TENSION_KERNEL must be 'auto', 'numba' or 'numpy'" in out.stderr


def test_small_batches_stay_on_numpy_without_importing_numba():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from stages.tension import tension, weights; "
        "v = np.random.default_rng(0).normal(size=(50, 3)); e = np.array([[i, i + 1] for i in range(49)]); "
        "t = tension(v, v * 0.9, e); weights(t, e); print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
