"""Wrinkle grafting: nearest source by coarse-masked neutral-albedo MSE, and the graft formula."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from stages.errors import InputError
from stages.graft import (
    GraftFiles,
    graft,
    graft_rng,
    mse_table,
    run_graft,
    run_select_source,
    select_source,
    select_sources,
)
from stages.imageio import read_image, write_image
from stages.simulate import DEFAULT_POSED_EXPRESSIONS, load_truth, simulate_identity
from stages.tension import TensionParams
from stages.wrinkles import (
    MAP_NAMES,
    AggregateFiles,
    AggregateSettings,
    TensionMapSettings,
    run_aggregate,
    run_tension_maps,
    tension_map_paths,
    wrinkle_map_paths,
)

SIZE = 128
EXPRS = ("smile", "frown")
SOURCES = ("id000", "id001", "id002")
TARGETS = ("id003", "id004")
QUIET = {"progress": lambda *_: None}


def _clean(d, kind, tiles):
    """The identity's clean neutral in model UV (the simulator's truth stands in for it)."""
    return {t: d / "truth" / "neutral" / f"{kind}.{t}.exr" for t in tiles}


@pytest.fixture(scope="module")
def lib(demo_model, tmp_path_factory):
    """Three source identities with wrinkle maps, two neutral-only targets, a coarse mask."""
    root = tmp_path_factory.mktemp("graft")
    tiles = demo_model.skin_tiles
    exprs = {k: DEFAULT_POSED_EXPRESSIONS[k] for k in EXPRS}
    for i, name in enumerate(SOURCES + TARGETS):  # a few tiny identities
        simulate_identity(
            demo_model, name, root / "scans", seed=5, identity_index=i,
            expressions=exprs if name in SOURCES else {}, texture_size=SIZE, **QUIET,
        )  # fmt: skip
    params = TensionParams(strength=8.0).as_dict()
    for name in SOURCES:  # truth stands in for registration and cleanup
        d = root / "scans" / name
        reg = root / "registered" / name
        reg.mkdir(parents=True)
        for s in ("neutral",) + EXPRS:
            np.savez(reg / f"{s}.npz", vertices=load_truth(d, s)["vertices"])
        tmaps = tension_map_paths(root / "tension_maps" / name, EXPRS, tiles)
        run_tension_maps(demo_model, reg / "neutral.npz", {e: reg / f"{e}.npz" for e in EXPRS},
                         tmaps, TensionMapSettings(tension_params=params, size=SIZE),
                         **QUIET)  # fmt: skip
        truth = {e: load_truth(d, e)["paths"] for e in EXPRS}
        wdir = root / "wrinkles" / name
        files = AggregateFiles(
            tmaps, {e: truth[e]["albedo"] for e in EXPRS},
            {e: truth[e]["displacement"] for e in EXPRS}, _clean(d, "albedo", tiles),
            _clean(d, "displacement", tiles), wrinkle_map_paths(wdir, tiles),
            wdir / "manifest.json", wdir / "preview.png",
        )  # fmt: skip
        settings = AggregateSettings(temperature=0.05, identity=name, tension_params=params)
        run_aggregate(files, settings, **QUIET)
    # coarse mask: a soft ellipse over the middle of the tile (values in [0, 1])
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    mask = np.clip(1.5 - 4 * ((xx - 0.5) ** 2 + (yy - 0.55) ** 2) / 0.3, 0, 1)
    coarse = {t: root / "masks" / f"coarse.{t}.png" for t in tiles}
    for p in coarse.values():
        write_image(p, mask)
    return {"root": root, "tiles": tiles, "coarse": coarse}


def _albedos(lib, names):
    return {n: _clean(lib["root"] / "scans" / n, "albedo", lib["tiles"]) for n in names}


def test_picks_brute_force_nearest(lib):
    cands = _albedos(lib, SOURCES)
    for target in TARGETS:
        tgt = _albedos(lib, [target])[target]
        source, table = select_source(tgt, cands, lib["coarse"])
        brute = {}
        for name in SOURCES:  # brute force: plain weighted average per candidate
            num = den = 0.0
            for t in lib["tiles"]:
                a = read_image(tgt[t]).astype(np.float64)
                b = read_image(cands[name][t]).astype(np.float64)
                m = read_image(lib["coarse"][t])[..., 0].astype(np.float64)
                num += (((a - b) ** 2).mean(axis=2) * m).sum()
                den += m.sum()
            brute[name] = num / den
        assert source == min(brute, key=brute.get)
        for name in SOURCES:
            assert table[name] == pytest.approx(brute[name], rel=1e-6)


def test_known_nearest_and_mask_weighting():
    rng = np.random.default_rng(0)
    target = {1001: rng.random((32, 32, 3), dtype=np.float32)}
    mask = np.zeros((32, 32), np.float32)
    mask[:16] = 1.0
    near = target[1001] + 0.01
    near[16:] += 0.5  # far off, but only outside the mask
    far = target[1001] + 0.05
    source, table = select_source(target, {"b": {1001: far}, "a": {1001: near}}, {1001: mask})
    assert source == "a"
    assert table["a"] == pytest.approx(1e-4, rel=1e-3)
    assert table["b"] == pytest.approx(2.5e-3, rel=1e-3)


def test_k_nearest_is_seeded_and_deterministic(lib):
    cands = _albedos(lib, SOURCES)
    targets = _albedos(lib, TARGETS)
    a = select_sources(targets, cands, lib["coarse"], k=3, seed=11)
    b = select_sources(targets, cands, lib["coarse"], k=3, seed=11)
    assert a == b
    # the draw follows graft_rng(seed, target) and is among the k nearest
    picks = set()
    for seed in range(12):
        for target in TARGETS:
            src, table = select_source(targets[target], cands, lib["coarse"], 2,
                                       graft_rng(seed, target))  # fmt: skip
            assert src in sorted(table, key=table.get)[:2]
            picks.add((target, src))
    assert len(picks) > len(TARGETS)  # k = 2 does draw the second nearest sometimes
    with pytest.raises(ValueError, match="rng"):
        select_source(targets["id003"], cands, lib["coarse"], k=2)


def test_graft_formula_and_clipping():
    rng = np.random.default_rng(1)
    tn, sn, sm = (rng.random((8, 8, 3), dtype=np.float32) for _ in range(3))
    np.testing.assert_array_equal(graft(tn, sn, sm), tn + (sm - sn))
    clipped = graft(tn, sn, sm, (0.0, 1.0))
    assert clipped.min() >= 0 and clipped.max() <= 1
    np.testing.assert_allclose(clipped, np.clip(tn + sm - sn, 0, 1), atol=1e-7)
    with pytest.raises(ValueError, match="same shape"):
        graft(tn, sn[:4], sm)


def test_run_graft_texel_for_texel(lib, tmp_path):
    root, tiles = lib["root"], lib["tiles"]
    target = "id003"
    sel_path = tmp_path / "graft" / f"{target}.json"
    doc = run_select_source(target, _albedos(lib, [target])[target], _albedos(lib, SOURCES),
                            lib["coarse"], sel_path, **QUIET)  # fmt: skip
    first = sel_path.read_bytes()
    run_select_source(target, _albedos(lib, [target])[target], _albedos(lib, SOURCES),
                      lib["coarse"], sel_path, **QUIET)  # fmt: skip
    assert sel_path.read_bytes() == first  # byte-identical reruns (checksum-stable input)
    source = doc["source"]
    sd, td = root / "scans" / source, root / "scans" / target
    src_maps = wrinkle_map_paths(root / "wrinkles" / source, tiles)
    outdir = tmp_path / "wrinkles" / target
    outputs = wrinkle_map_paths(outdir, tiles)
    files = GraftFiles(
        {"albedo": _clean(td, "albedo", tiles), "displacement": _clean(td, "displacement", tiles)},
        {"albedo": _clean(sd, "albedo", tiles), "displacement": _clean(sd, "displacement", tiles)},
        src_maps, outputs, outdir / "manifest.json", outdir / "preview.png",
        source_manifest=root / "wrinkles" / source / "manifest.json",
    )  # fmt: skip
    man = run_graft(target, sel_path, files, **QUIET)
    for m in MAP_NAMES:
        kind = m.split("_")[1]
        for t in tiles:
            got = read_image(outputs[m][t])
            want = (read_image(_clean(td, kind, tiles)[t]) + read_image(src_maps[m][t])
                    - read_image(_clean(sd, kind, tiles)[t]))  # fmt: skip
            if kind == "albedo":
                want = np.clip(want, 0, 1)
            np.testing.assert_allclose(got, want, atol=4e-3, rtol=2e-3)  # half-float files
            # and the grafted wrinkle effect is the source's
            assert np.abs(got - read_image(_clean(td, kind, tiles)[t])).max() > 0
    on_disk = json.loads((outdir / "manifest.json").read_text())
    assert on_disk == man
    assert man["source"] == f"grafted-from {source}" and man["mse"] == doc["table"][source]
    assert set(man["mse_table"]) == set(SOURCES)
    assert man["source_parameters"]["temperature"] == 0.05
    assert all(len(v) == 64 for v in man["inputs"].values())
    assert (outdir / "preview.png").stat().st_size > 500
    assert not [p for p in os.listdir(outdir) if "partial" in p]


def test_bad_candidate_names_the_file(lib, tmp_path):
    bad = tmp_path / "small.exr"
    write_image(bad, np.zeros((SIZE // 2, SIZE // 2, 3), np.float32))
    cands = _albedos(lib, SOURCES)
    cands["id001"] = {t: bad for t in lib["tiles"]}
    with pytest.raises(InputError, match="small.exr"):
        mse_table(_albedos(lib, ["id003"])["id003"], cands, lib["coarse"])
    missing = tmp_path / "missing.exr"
    cands["id001"] = {t: missing for t in lib["tiles"]}
    with pytest.raises(InputError, match="missing.exr"):
        mse_table(_albedos(lib, ["id003"])["id003"], cands, lib["coarse"])
