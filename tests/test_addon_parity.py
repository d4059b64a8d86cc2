"""``stages.tension.weights_addon`` against the official Blender add-on's own code, run under bpy.

The add-on (``mesh_tension.py``, MIT) is loaded at run time from
``../shared/reference/mesh-tension/`` beside the repository (``$MESH_TENSION_ADDON``: its folder
or the file); it is never copied into the repository. Without it the tests skip, unless
``REQUIRE_ICT=1``, which makes them fail.

What of the add-on executes
---------------------------
``register()`` (its property groups), then for every expression and pair of iteration counts
its ``perform_tension_operations`` on a real bpy mesh object whose shape key holds the
expression, evaluated through a depsgraph: that is its ``compute_tension``, its choice of
comparator (min / max) per sign and iteration sign, its ``propagate_tension`` of both sets and
the merge with its ``reducer``. Three of the module's functions are wrapped for speed without
changing what they compute:

* ``compute_tension`` runs once per expression; later calls return copies of its two dicts
  (the dicts are propagated in place);
* ``propagate_tension`` gets the vertex mask as a Python set with the same members (all
  vertices) instead of the ID-property array, whose linear ``in`` makes 2 iterations take up
  to 12 s;
* ``set_tension_groups_and_map`` is intercepted to keep the merged tension; the original then
  runs once per (strength, bias) with those values set on the mesh's real ``tension_props``
  (float32, as in the add-on's UI), writing the object's real vertex groups, which are read
  back with ``VertexGroup.weight``. Only its vertex-colour layer is replaced by a sink (the
  colours are not compared, and writing them would double the time).

The raw tension both sides weight is the same array: the add-on's values where its
``compute_tension`` kept the vertex (``|t| > 1e-3``), and elsewhere this module's own tension,
limited to ``[-1e-3, 1e-3]`` (the add-on only says that it is there). Vertices where the two
tensions fall on different sides of the threshold are counted and reported;
:func:`test_weights_from_own_tension` also weights this module's own tension (float64 and
float32) directly. :func:`test_small_graphs_match_addon` runs the whole
``perform_tension_operations`` without any wrapping on stand-ins for the bpy object on a
small, strongly deformed grid, for every pair of iterations in -3..3.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")  # before the add-on, which imports bpy, bmesh and idprop
import mathutils  # noqa: E402  (part of bpy)

from stages.tension import (  # noqa: E402
    ADDON_THRESHOLD,
    TensionParams,
    VertexGraph,
    tension,
    weights_addon,
)
from tests.conftest import bpy_neutral_mesh  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

EXPRESSIONS = ["eyeBlink_L", "browDown_L", "jawOpen", "mouthSmile_L"]
#: (expansion = the add-on's stretch, compression) iterations
ITERATIONS = [(0, 0), (2, 2), (-2, -2), (1, -1)]
STRENGTHS = [1.0, 2.0, 8.0]
BIASES = [0.0, 0.2, -0.2]
#: Weights agree to this (the add-on's vertex groups store float32).
ATOL = 1e-6


def addon_file() -> Path:
    """The add-on's source: $MESH_TENSION_ADDON (folder or file), else the shared reference."""
    path = Path(
        os.environ.get("MESH_TENSION_ADDON", ROOT.parent / "shared" / "reference" / "mesh-tension")
    )
    return path / "mesh_tension.py" if path.is_dir() else path


@pytest.fixture(scope="module")
def addon():
    """The add-on module, imported by path and registered; unregistered afterwards."""
    path = addon_file()
    if not path.is_file():
        if os.environ.get("REQUIRE_ICT") == "1":
            pytest.fail(f"mesh-tension add-on missing at {path} and REQUIRE_ICT=1")
        pytest.skip(f"mesh-tension add-on not found at {path} (set MESH_TENSION_ADDON)")
    spec = importlib.util.spec_from_file_location("mesh_tension_addon", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.register()
    try:
        yield module
    finally:
        module.clear_pristine_meshes()
        module.unregister()


class _Sink:
    """Stands in for the add-on's vertex-colour layer: ``layer.data[i].color = c`` is a no-op."""

    color = None

    @property
    def data(self):
        return self

    def __getitem__(self, index):
        return self


# ----------------------------------------------------------------------------- small graphs
class _Vert:
    """The parts of a BMVert the add-on touches."""

    def __init__(self, index):
        self.index = index
        self.link_edges = []
        self.link_loops = ()


class _Edge:
    """The parts of a BMEdge the add-on touches (``index``, ``other_vert``, ``calc_length``)."""

    def __init__(self, index, a, b, length):
        self.index, self.a, self.b, self.length = index, a, b, length

    def other_vert(self, v):
        return self.b if v is self.a else self.a

    def calc_length(self):
        return self.length


class _Groups(dict):
    """Vertex groups that record the weights ``group.add`` receives."""

    def __init__(self, names, n):
        super().__init__({name: SimpleNamespace(w=np.full(n, np.nan)) for name in names})
        for group in self.values():
            group.add = lambda ids, weight, mode, g=group: g.w.__setitem__(ids[0], weight)


def _fake_object(addon, rest, deformed, edge_list):
    """An object, its pristine BMesh and evaluated mesh, as far as the add-on reads them."""
    V = len(rest)
    verts = [_Vert(i) for i in range(V)]
    for k, (a, b) in enumerate(edge_list):
        e = _Edge(k, verts[a], verts[b], float(np.float32(np.linalg.norm(rest[a] - rest[b]))))
        verts[a].link_edges.append(e)
        verts[b].link_edges.append(e)
    evaluated = SimpleNamespace(
        edges=[SimpleNamespace(vertices=(int(a), int(b))) for a, b in edge_list],
        vertices=[SimpleNamespace(co=mathutils.Vector(p)) for p in deformed],
    )

    class Data(dict):
        pass

    data = Data({addon.TENSION_MASK_NAME: list(range(V))})
    data.tension_props = SimpleNamespace(suspended_modifiers=[])
    data.vertex_colors = {addon.VERTEX_COLORS_LAYER_NAME: _Sink()}
    groups = _Groups([addon.VERTEX_GROUP_STRETCH_NAME, addon.VERTEX_GROUP_COMPRESS_NAME], V)
    obj = SimpleNamespace(
        name="parity_graph",
        data=data,
        vertex_groups=groups,
        modifiers=[],
        evaluated_get=lambda depsgraph: SimpleNamespace(data=evaluated),
    )
    return obj, SimpleNamespace(verts=verts)


def test_small_graphs_match_addon(addon):
    """A grid with diagonals, strong random deformations, iterations -3..3 on both sides.

    Runs the add-on's whole ``perform_tension_operations`` (``compute_tension`` included) on
    stand-ins for the bpy object and BMesh; the tension fed to ``weights_addon`` is the one
    the add-on kept, so this checks propagation, merge and weighting on every value.
    """
    rng = np.random.default_rng(7)
    n = 9
    idx = np.arange(n * n).reshape(n, n)
    grid = [
        np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
        np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
        np.stack([idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()], 1),
    ]
    edge_list = np.concatenate(grid)
    gx, gy = np.meshgrid(np.arange(n), np.arange(n))
    rest = np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], 1).astype(np.float32)
    graph = VertexGraph(edge_list, n * n)
    checked = 0
    for _ in range(3):  # frames
        # rows stretched threefold, rows squeezed to 40 %, everything jittered
        factor = np.select([gy.ravel() < 3, gy.ravel() > 5], [3.0, 0.4], 1.0)[:, None]
        deformed = rest * factor + rng.normal(scale=0.2, size=rest.shape)
        deformed = deformed.astype(np.float32)
        obj, pristine = _fake_object(addon, rest, deformed, edge_list)
        props = obj.data.tension_props
        t = np.zeros(n * n)
        for kept in addon.compute_tension(pristine, obj.evaluated_get(None).data, range(n * n)):
            for v, value in kept.items():
                t[v.index] = value
        assert (t < -1).any() and (t > 0.3).any()  # stretch below -1 occurs
        addon.pristine_meshes[obj.name] = pristine
        try:
            for n_x, n_c in itertools.product(range(-3, 4), repeat=2):
                for s, b in [(1.0, 0.0), (2.5, 0.3), (0.7, -0.4)]:
                    props.stretch_iterations, props.compress_iterations = n_x, n_c
                    props.strength, props.bias = s, b
                    addon.perform_tension_operations(obj, None)
                    c, x = weights_addon(t, edge_list, TensionParams(s, b, n_x, n_c), graph)
                    groups = obj.vertex_groups
                    np.testing.assert_allclose(
                        c, groups[addon.VERTEX_GROUP_COMPRESS_NAME].w, rtol=0, atol=1e-12
                    )
                    np.testing.assert_allclose(
                        x, groups[addon.VERTEX_GROUP_STRETCH_NAME].w, rtol=0, atol=1e-12
                    )
                    checked += 1
        finally:
            addon.pristine_meshes.pop(obj.name, None)
    assert checked == 3 * 49 * 3


# ----------------------------------------------------------------------------- ICT-FaceKit
def _ict_object(model, scene):
    """A bpy mesh object of the ICT neutral with one shape key per expression (value 0)."""
    mesh = bpy_neutral_mesh(model, "addon_parity")
    obj = bpy.data.objects.new("addon_parity", mesh)
    scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    for name in EXPRESSIONS:
        key = obj.shape_key_add(name=name, from_mix=False)
        key.value = 0.0
        shape = model.vertices(expression={name: 1.0}).astype(np.float32)
        key.data.foreach_set("co", shape.ravel())
    return obj


def _coordinates(mesh) -> np.ndarray:
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


@pytest.fixture(scope="module")
def parity(addon, ict_path):
    """Runs the add-on over the grid; returns per-expression tensions and per-point weights."""
    from stages.facemodel.ict import load_ict

    model = load_ict(ict_path, expressions=EXPRESSIONS, progress=lambda *_: None)
    V = model.n_vertices
    scene = bpy.data.scenes.new("addon_parity")
    obj = _ict_object(model, scene)
    mesh = obj.data
    blender_edges = np.empty(len(mesh.edges) * 2, dtype=np.int64)
    mesh.edges.foreach_get("vertices", blender_edges)
    blender_edges = np.sort(blender_edges.reshape(-1, 2), axis=1)
    ours = np.sort(model.edges, axis=1)
    assert len(blender_edges) == len(ours)
    assert (np.unique(blender_edges, axis=0) == np.unique(ours, axis=0)).all()

    # the add-on's own set-up of an enabled object, on this scene only (the property's update
    # callback would refresh the context scene, which other tests may use)
    original = {
        name: getattr(addon, name)
        for name in (
            "refresh_scene_tension_objects",
            "compute_tension",
            "propagate_tension",
            "set_tension_groups_and_map",
        )
    }
    members = set(range(V))
    cache, current, captured = {}, {}, {}

    def compute_once(pristine_mesh, evaluated, vertex_mask):
        key = current["expression"]
        if key not in cache:
            cache[key] = original["compute_tension"](pristine_mesh, evaluated, vertex_mask)
        stretched, compressed = cache[key]
        return dict(stretched), dict(compressed)

    def propagate(vertex_tension, iterations, comparator, vertex_mask):
        assert len(vertex_mask) == len(members)
        original["propagate_tension"](vertex_tension, iterations, comparator, members)

    def capture(obj_, pristine_mesh, vertex_tension):
        captured["tension"] = vertex_tension

    class ColourlessData:  # the mesh, with the colour layer replaced by a sink
        tension_props = mesh.tension_props
        vertex_colors = {addon.VERTEX_COLORS_LAYER_NAME: _Sink()}

        def __getitem__(self, key):
            return mesh[key]

    colourless = SimpleNamespace(vertex_groups=obj.vertex_groups, data=ColourlessData())
    view_layer = scene.view_layers[0]
    rest = _coordinates(mesh).astype(np.float64)
    result = {"model": model, "graph": VertexGraph(model.edges, V), "tension": {}, "weights": {}}
    try:
        addon.refresh_scene_tension_objects = lambda scene: None
        mesh.tension_props.enabled = True
        addon.refresh_scene_tension_objects = original["refresh_scene_tension_objects"]
        addon.refresh_scene_tension_objects(scene)
        pristine = addon.pristine_meshes[obj.name]
        assert set(mesh[addon.TENSION_MASK_NAME]) == members
        stretch_group = obj.vertex_groups[addon.VERTEX_GROUP_STRETCH_NAME]
        compress_group = obj.vertex_groups[addon.VERTEX_GROUP_COMPRESS_NAME]
        addon.compute_tension = compute_once
        addon.propagate_tension = propagate
        addon.set_tension_groups_and_map = capture
        for name in EXPRESSIONS:
            for key in mesh.shape_keys.key_blocks[1:]:
                key.value = 1.0 if key.name == name else 0.0
            view_layer.update()
            depsgraph = view_layer.depsgraph
            deformed = _coordinates(obj.evaluated_get(depsgraph).data)
            expected = model.vertices(expression={name: 1.0})
            assert np.abs(deformed - expected).max() < 1e-5  # the shape key is applied
            current["expression"] = name
            for n_x, n_c in ITERATIONS:
                mesh.tension_props.stretch_iterations = n_x
                mesh.tension_props.compress_iterations = n_c
                addon.perform_tension_operations(obj, depsgraph)
                merged = captured.pop("tension")
                for s, b in itertools.product(STRENGTHS, BIASES):
                    mesh.tension_props.strength, mesh.tension_props.bias = s, b
                    original["set_tension_groups_and_map"](colourless, pristine, merged)
                    result["weights"][name, n_x, n_c, s, b] = (  # float32 in Blender
                        np.array([compress_group.weight(i) for i in range(V)], np.float32),
                        np.array([stretch_group.weight(i) for i in range(V)], np.float32),
                        (mesh.tension_props.strength, mesh.tension_props.bias),
                    )
            kept = np.zeros(V, dtype=bool)
            addon_t = np.zeros(V)
            for d in cache[name]:
                for v, value in d.items():
                    kept[v.index] = True
                    addon_t[v.index] = value
            own = tension(rest, deformed.astype(np.float64), model.edges)
            own32 = tension(rest.astype(np.float32), deformed, model.edges)
            limit = np.clip(own, -ADDON_THRESHOLD, ADDON_THRESHOLD)
            result["tension"][name] = SimpleNamespace(
                kept=kept,
                addon=addon_t,
                own=own,
                own32=own32,
                shared=np.where(kept, addon_t, limit),
                flips=int((kept != (np.abs(own) > ADDON_THRESHOLD)).sum()),
                flips32=int((kept != (np.abs(own32.astype(np.float64)) > ADDON_THRESHOLD)).sum()),
            )
    finally:
        for fname, function in original.items():
            setattr(addon, fname, function)
        addon.clear_pristine_meshes()
        bpy.data.objects.remove(obj)
        bpy.data.meshes.remove(mesh)
        bpy.data.scenes.remove(scene)
    return result


@pytest.mark.slow
@pytest.mark.ict
@pytest.mark.parametrize("name", EXPRESSIONS)
def test_raw_tension_matches_addon(parity, name):
    r = parity["tension"][name]
    assert r.kept.sum() > 1000
    diff = np.abs(r.own - r.addon)[r.kept].max()
    diff32 = np.abs(r.own32 - r.addon)[r.kept].max()
    print(
        f"{name}: {r.kept.sum()} vertices over the threshold, max |t - t_addon| {diff:.1e} "
        f"(float32 {diff32:.1e}); threshold flips {r.flips} (float32 {r.flips32}); "
        f"t in [{r.addon.min():.3f}, {r.addon.max():.3f}]"
    )
    assert diff < 1e-6 and diff32 < 1e-5
    # where the add-on dropped the vertex, ours is at most float32 rounding over the threshold
    assert (np.abs(r.own[~r.kept]) <= ADDON_THRESHOLD + 1e-6).all()


@pytest.mark.ict
@pytest.mark.parametrize(("n_x", "n_c"), ITERATIONS)
@pytest.mark.parametrize("name", EXPRESSIONS)
def test_weights_match_addon(parity, name, n_x, n_c):
    """All 9 (strength, bias) points of one expression and pair of iterations to 1e-6."""
    t = parity["tension"][name].shared
    worst = 0.0
    for s, b in itertools.product(STRENGTHS, BIASES):
        want_c, want_x, (s32, b32) = parity["weights"][name, n_x, n_c, s, b]
        params = TensionParams(s32, b32, n_x, n_c)  # the float32 values the add-on used
        c, x = weights_addon(t, parity["model"].edges, params, parity["graph"])
        for got, want, label in [(c, want_c, "compression"), (x, want_x, "expansion")]:
            d = np.abs(got - want)
            assert d.max() <= ATOL, (
                f"{label} at s={s}, b={b}: {int((d > ATOL).sum())} vertices differ, "
                f"max {d.max():.2e} at vertex {int(d.argmax())}"
            )
            worst = max(worst, float(d.max()))
    print(f"{name} iterations ({n_x}, {n_c}): max |w - w_addon| {worst:.1e}")


@pytest.mark.ict
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("name", EXPRESSIONS)
def test_weights_from_own_tension(parity, name, precision):
    """This module's own tension weighted directly agrees as well.

    Its raw tension differs from the add-on's by rounding (float64: up to 2.3e-7, float32:
    1.7e-6 on these expressions), times the strength (up to 8). A vertex on the other side of
    the add-on's threshold would change the weights within as many rings as the propagation
    has iterations; there are none on these expressions, but the check allows for them and
    reports how many weights it excused.
    """
    r = parity["tension"][name]
    own, tol = (r.own, 1e-5) if precision == "float64" else (r.own32, 2e-5)
    graph = parity["graph"]
    flipped = r.kept != (np.abs(own.astype(np.float64)) > ADDON_THRESHOLD)
    worst, excused = 0.0, 0
    for (expr, n_x, n_c, *_), (want_c, want_x, (s32, b32)) in parity["weights"].items():
        if expr != name:
            continue
        c, x = weights_addon(own, parity["model"].edges, TensionParams(s32, b32, n_x, n_c), graph)
        assert c.dtype == own.dtype
        near = graph.dilate(flipped.astype(float), max(abs(n_x), abs(n_c))) > 0
        for got, want in [(c, want_c), (x, want_x)]:
            d = np.abs(got.astype(np.float64) - want)
            assert (d[~near] <= tol).all()
            excused += int((d[near] > tol).sum())
            worst = max(worst, float(d[~near].max(initial=0.0)))
    print(
        f"{name}: own {precision} tension, max |w - w_addon| {worst:.1e} over the grid away "
        f"from the {int(flipped.sum())} threshold flips; {excused} weights near them differ "
        f"by more than {tol:.0e}"
    )
