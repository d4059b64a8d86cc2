"""Bad input across the stages: one clear message naming the file, and no partial output.

Each row of :data:`CASES` breaks one input of a valid tiny data set (a simulated identity at
64 px, the demo model, synthetic wrinkle inputs), calls the stage function that reads it, and
checks the :class:`~stages.errors.InputError` message (a regex of its key words), that the
message names the broken file (or config key), and that the stage's outputs do not exist or,
where they existed before, are byte-unchanged, with no temporary file left. A few config cases
run through the snakemake CLI. docs/bad-input.md is the same table for users.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from stages.errors import InputError
from tests.conftest import copy_workflow, run_snakemake

S = 64  # texture size of the tiny data set
QUIET = {"progress": lambda *_: None}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A valid data set: demo model file, one simulated identity (neutral + smile)."""
    from stages.facemodel.demo import build_demo_model
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, simulate_identity

    root = tmp_path_factory.mktemp("bad-input-base")
    model = build_demo_model()
    model.save(root / "model.npz")
    simulate_identity(
        model, "ann", root / "lib", seed=3, identity_index=0,
        expressions={"smile": DEFAULT_POSED_EXPRESSIONS["smile"]}, texture_size=S,
        progress=lambda *_: None,
    )  # fmt: skip
    # a clean neutral in model UV (what an artist delivers), then no truth: a real library
    shutil.copytree(root / "lib" / "ann" / "truth" / "neutral", root / "clean_neutral")
    shutil.rmtree(root / "lib" / "ann" / "truth")
    return root, model


class Ctx:
    """Per-case copy of the data set, paths, and helpers to write broken inputs."""

    def __init__(self, base_root: Path, model, tmp: Path):
        shutil.copytree(base_root, tmp / "in")
        self.root = tmp / "in"
        self.model = model
        self.model_path = self.root / "model.npz"
        self.lib = self.root / "lib"
        self.neutral = self.lib / "ann" / "neutral"
        self.clean_dir = self.root / "clean_neutral"  # a clean neutral in model UV
        self.smile = self.lib / "ann" / "smile"
        self.out = tmp / "out"
        self.rng = np.random.default_rng(0)

    def image(self, path, channels, size=S, value=None):
        from stages.imageio import write_image

        img = self.rng.random((size, size, channels), dtype=np.float32)
        if value is not None:
            img[:] = value
        write_image(path, img)
        return Path(path)

    # -------------------------------------------------------------- stage calls
    def register(self, scan_dir, neutral_npz=None):
        from stages.register import RegistrationOutputs, run_register

        outs = [self.out / "reg.npz", self.out / "tex", self.out / "reg.json", self.out / "reg.png"]

        def call():
            run_register(
                self.model_path, scan_dir, RegistrationOutputs(*outs),
                neutral_npz=neutral_npz, texture_size=S, progress=lambda *_: None,
            )  # fmt: skip

        return call, outs

    def aggregate_inputs(self):
        """Synthetic valid inputs of run_aggregate (one tile, one expression)."""
        d = self.root / "agg"
        files = {
            "tension": self.image(d / "smile.1001.exr", 2),
            "albedo": self.image(d / "smile_albedo.1001.exr", 3),
            "displacement": self.image(d / "smile_displacement.1001.exr", 1),
        }
        return files

    def aggregate(self, files, temperature=0.05, existing=True):
        from stages.wrinkles import (
            AggregateFiles,
            AggregateSettings,
            run_aggregate,
            wrinkle_map_paths,
        )

        outdir = self.out / "wrinkles"
        maps = {m: {t: Path(p) for t, p in by.items()}
                for m, by in wrinkle_map_paths(outdir, [1001]).items()}  # fmt: skip
        manifest, preview = outdir / "manifest.json", outdir / "preview.png"
        outs = [p for m in maps.values() for p in m.values()] + [manifest, preview]
        if existing:  # outputs of an earlier good run: must stay as they are
            for p in outs:
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(b"earlier output " + p.name.encode())

        def call():
            agg = AggregateFiles(
                {"smile": {1001: files["tension"]}},
                {"smile": {1001: files["albedo"]}},
                {"smile": {1001: files["displacement"]}},
                {1001: self.clean_dir / "albedo.1001.exr"},
                {1001: self.clean_dir / "displacement.1001.exr"},
                maps, manifest, preview,
            )  # fmt: skip
            run_aggregate(agg, AggregateSettings(temperature=temperature), progress=lambda *_: None)

        return call, outs

    def clean_inputs(self):
        d = self.root / "clean"
        return {
            "albedo": self.image(d / "albedo.1001.exr", 3),
            "displacement": self.image(d / "displacement.1001.exr", 1),
            "coverage": self.image(d / "coverage.1001.png", 1, value=1.0),
            "coarse": self.image(d / "coarse.1001.png", 1, value=1.0),
            "fine": self.image(d / "fine.1001.png", 1, value=0.0),
            "clean_albedo": self.clean_dir / "albedo.1001.exr",
            "clean_displacement": self.clean_dir / "displacement.1001.exr",
        }

    def clean(self, f):
        from stages.clean import CleanFiles, run_clean_textures

        outs = [self.out / "c" / "albedo.1001.exr", self.out / "c" / "displacement.1001.exr",
                self.out / "c" / "preview.png"]  # fmt: skip

        def call():
            files = CleanFiles(
                [f["albedo"]], [f["displacement"]], [f["coverage"]],
                {1001: f["clean_albedo"]}, {1001: f["clean_displacement"]},
                [f["coarse"]], [f["fine"]], [outs[0]], [outs[1]], preview_png=outs[2],
            )  # fmt: skip
            run_clean_textures(files, progress=lambda *_: None)

        return call, outs

    def registration(self, path, vertices):
        np.savez(path, vertices=vertices, identity=np.zeros(len(self.model.identity_names)))
        return Path(path)

    def tension_maps(self, neutral_npz, expr_npz):
        from stages.wrinkles import TensionMapSettings, run_tension_maps, tension_map_paths

        outs_map = tension_map_paths(self.out / "tm", ["smile"], [1001])
        outs = [p for m in outs_map.values() for p in m.values()]

        def call():
            run_tension_maps(
                self.model, neutral_npz, {"smile": expr_npz}, outs_map,
                TensionMapSettings(size=S), progress=lambda *_: None,
            )  # fmt: skip

        return call, outs

    def graft(self, selection):
        from stages.graft import GraftFiles, run_graft
        from stages.wrinkles import wrinkle_map_paths

        neutral = {
            "albedo": {1001: self.clean_dir / "albedo.1001.exr"},
            "displacement": {1001: self.clean_dir / "displacement.1001.exr"},
        }
        source_maps = {m: {1001: self.image(self.root / "src" / f"{m}.1001.exr",
                                            1 if m.endswith("displacement") else 3)}
                       for m in wrinkle_map_paths(".", [1001])}  # fmt: skip
        maps = wrinkle_map_paths(self.out / "g", [1001])
        outs = [p for m in maps.values() for p in m.values()]
        outs += [self.out / "g" / "manifest.json", self.out / "g" / "preview.png"]

        def call():
            files = GraftFiles(neutral, neutral, source_maps, maps, outs[-2], outs[-1])
            run_graft("cy", selection, files, progress=lambda *_: None)

        return call, outs

    def render_textures(self, broken_kind=None, channels=None, missing=False):
        """Texture pool of one identity; one kind broken. Calls the render's up-front check."""
        from stages.render.textures import check_textures

        d = self.root / "pool"
        kinds = ("neutral_albedo", "neutral_displacement", "compressed_albedo",
                 "compressed_displacement", "expanded_albedo", "expanded_displacement")  # fmt: skip
        maps = {}
        for k in kinds:
            c = 1 if k.endswith("displacement") else 3
            if k == broken_kind and channels is not None:
                c = channels
            maps[k] = {1001: self.image(d / f"{k}.1001.exr", c)}
            if k == broken_kind and missing:
                maps[k][1001].unlink()
        return (lambda: check_textures({"ann": maps}, [1001])), [], maps[broken_kind][1001]

    def config(self, **overrides):
        """The demo config with overrides, schema-validated, then the stage-level checks."""
        import yaml
        from snakemake.utils import validate

        from stages.config import check_config, identity_table, showcase_settings
        from tests.conftest import ROOT

        cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
        for key, value in overrides.items():
            cfg[key] = {**cfg.get(key, {}), **value}
        validate(cfg, str(ROOT / "workflow" / "schemas" / "config.schema.yaml"), set_default=True)

        def call():
            check_config(cfg)
            rows = identity_table(cfg)
            showcase_settings(cfg, [r["identity"] for r in rows if r["expressions"]])

        return call, []


def write_raw_exr(path: Path, pixels: np.ndarray) -> None:
    """An EXR with any values (stages.imageio.write_image refuses NaN, as it should)."""
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, c, oiio.FLOAT))
    out.write_image(pixels)
    out.close()


def edit_line(path: Path, find: str, replace: str) -> None:
    """Replace the first line that starts with ``find``."""
    lines = path.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith(find))
    lines[k] = replace
    path.write_text("\n".join(lines) + "\n")


def truncate(path: Path, keep: float = 0.5) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


@dataclass
class Case:
    id: str
    stage: str
    broken: str  # what is wrong, for the docs table
    message: str  # regex of the message's key words
    setup: Callable  # ctx -> (call, outputs, named file or config key)


def _obj_short_line(c):
    edit_line(c.neutral / "scan.obj", "v ", "v 0.1 0.2")
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _obj_bad_index(c):
    with open(c.neutral / "scan.obj", "a") as fh:
        fh.write("f 1/1 2/2 999999/3\n")
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _obj_nan(c):
    edit_line(c.neutral / "scan.obj", "v ", "v nan 0.0 0.0")
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _obj_garbage(c):
    (c.neutral / "scan.obj").write_bytes(np.random.default_rng(1).bytes(4000))
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _ply_truncated(c):
    from stages.mesh import read_mesh, write_mesh

    write_mesh(c.neutral / "scan.ply", read_mesh(c.neutral / "scan.obj"))
    (c.neutral / "scan.obj").unlink()
    truncate(c.neutral / "scan.ply", 0.6)
    return (*c.register(c.neutral), c.neutral / "scan.ply")


def _obj_no_uvs(c):
    from stages.mesh import read_mesh, write_obj

    mesh = read_mesh(c.neutral / "scan.obj")
    mesh.uvs = np.zeros((0, 2))
    mesh.uv_faces = None
    write_obj(c.neutral / "scan.obj", mesh)
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _no_mesh(c):
    (c.neutral / "scan.obj").unlink()
    return (*c.register(c.neutral), c.neutral)


def _missing_albedo(c):
    (c.neutral / "albedo.exr").unlink()
    return (*c.register(c.neutral), c.neutral)


def _albedo_channels(c):
    c.image(c.neutral / "albedo.exr", 2)
    return (*c.register(c.neutral), c.neutral / "albedo.exr")


def _albedo_truncated(c):
    truncate(c.neutral / "albedo.exr", 0.5)
    return (*c.register(c.neutral), c.neutral / "albedo.exr")


def _albedo_nan(c):
    write_raw_exr(c.neutral / "albedo.exr", np.full((S, S, 3), np.nan, np.float32))
    return (*c.register(c.neutral), c.neutral / "albedo.exr")


def _landmarks_json(c):
    (c.neutral / "landmarks.json").write_text('{"points": [[0, 0, 0],')
    return (*c.register(c.neutral), c.neutral / "landmarks.json")


def _landmarks_count(c):
    (c.neutral / "landmarks.json").write_text(json.dumps({"points": [[0, 0, 0]] * 10}))
    return (*c.register(c.neutral), c.neutral / "landmarks.json")


def _landmarks_67(c):
    pts = json.loads((c.neutral / "landmarks.json").read_text())["points"][:67]
    (c.neutral / "landmarks.json").write_text(json.dumps({"points": pts}))
    return (*c.register(c.neutral), c.neutral / "landmarks.json")


def _landmarks_groups(c):
    from stages.landmarks import IBUG_GROUPS

    doc = json.loads((c.neutral / "landmarks.json").read_text())
    order = np.concatenate([np.arange(a, b) for _, a, b in IBUG_GROUPS[::-1]])
    doc["points"] = np.asarray(doc["points"])[order].tolist()
    (c.neutral / "landmarks.json").write_text(json.dumps(doc))
    return (*c.register(c.neutral), c.neutral / "scan.obj")


def _obj_cut(c):
    path = c.neutral / "scan.obj"
    path.write_bytes(path.read_bytes().rstrip(b"\n")[:-2])
    return (*c.register(c.neutral), path)


def _metadata_colour_space(c):
    (c.neutral / "scan.json").write_text(json.dumps({"albedo": {"colour_space": "aces"}}))
    return (*c.register(c.neutral), c.neutral / "scan.json")


def _metadata_wrong_units(c):
    from stages.register import register_scan

    s = abs(register_scan(c.model, c.neutral, texture_size=0, progress=lambda *_: None)
            .transform.scale)  # fmt: skip
    wrong = "m" if s > 0.1 else "mm"  # a unit the mesh's scale rules out (the model is in cm)
    (c.neutral / "scan.json").write_text(json.dumps({"units": wrong}))
    return (*c.register(c.neutral), c.neutral / "scan.json")


def _wrong_topology_neutral(c):
    npz = c.registration(c.root / "neutral.npz", np.zeros((10, 3)))
    return (*c.register(c.smile, neutral_npz=npz), npz)


def _model_corrupt(c):
    c.model_path.write_bytes(b"PK\x03\x04 not really a zip")
    return (*c.register(c.neutral), c.model_path)


def _clean_size(c):
    f = c.clean_inputs()
    f["clean_albedo"] = c.image(c.root / "clean" / "clean_albedo.1001.exr", 3, size=32)
    return (*c.clean(f), f["clean_albedo"])


def _clean_missing_mask(c):
    f = c.clean_inputs()
    f["fine"].unlink()
    return (*c.clean(f), f["fine"])


def _mask_channels(c):
    f = c.clean_inputs()
    f["coarse"] = c.image(c.root / "clean" / "coarse2.1001.png", 2)
    return (*c.clean(f), f["coarse"])


def _agg_channels(c):
    f = c.aggregate_inputs()
    f["albedo"] = c.image(c.root / "agg" / "smile_albedo1.1001.exr", 1)
    return (*c.aggregate(f), f["albedo"])


def _agg_size(c):
    f = c.aggregate_inputs()
    f["tension"] = c.image(c.root / "agg" / "smile32.1001.exr", 2, size=32)
    return (*c.aggregate(f), f["tension"])


def _agg_missing(c):
    f = c.aggregate_inputs()
    f["displacement"].unlink()
    return (*c.aggregate(f), f["displacement"])


def _agg_truncated(c):
    f = c.aggregate_inputs()
    truncate(f["tension"], 0.4)
    return (*c.aggregate(f), f["tension"])


def _agg_temperature(c):
    return (*c.aggregate(c.aggregate_inputs(), temperature=0.0), "wrinkles.temperature")


def _tension_topology(c):
    V = c.model.n_vertices
    neutral = c.registration(c.root / "n.npz", c.model.template)
    expr = c.registration(c.root / "e.npz", np.zeros((V - 1, 3)))
    return (*c.tension_maps(neutral, expr), expr)


def _tension_nan(c):
    neutral = c.registration(c.root / "n.npz", c.model.template)
    v = c.model.template.copy()
    v[5, 1] = np.nan
    expr = c.registration(c.root / "e.npz", v)
    return (*c.tension_maps(neutral, expr), expr)


def _graft_selection(c):
    sel = c.root / "sel.json"
    sel.write_text(json.dumps({"target": "bob", "source": "ann"}))
    return (*c.graft(sel), sel)


def _render_missing(c):
    return c.render_textures("expanded_albedo", missing=True)


def _render_channels(c):
    return c.render_textures("compressed_displacement", channels=3)


def _pool_missing_map(c):
    from stages.pool import write_pool

    out = c.out / "texture_pool.json"
    # the clean neutrals exist, ann's wrinkle maps were never made
    clean = c.root / "textures_clean"
    (clean / "ann").mkdir(parents=True, exist_ok=True)
    if not (clean / "ann" / "neutral").exists():
        shutil.copytree(c.clean_dir, clean / "ann" / "neutral")
    call = lambda: write_pool(out, ["ann"], clean, [1001], c.root / "wrinkles", **QUIET)  # noqa: E731
    return call, [out], c.root / "wrinkles" / "ann" / "compressed_albedo.1001.exr"


def _config_unknown_expression(c):
    return (*c.config(scans={"expressions": ["smile", "smirk"]}), "smirk")


def _config_unknown_showcase_expression(c):
    return (*c.config(showcase={"expressions": ["blink", "yawn"]}), "showcase.expressions")


def _config_showcase_shape_missing(c):
    shapes = ["eyeBlink_L", "eyeBlink_R", "mouthSmile_L", "mouthSmile_R"]
    return (*c.config(model={"expressions": shapes}, scans={"expressions": ["blink"]},
                      showcase={"expressions": ["blink", "surprise"]}), "browInnerUp_L")  # fmt: skip


def _config_fidelity_framing(c):
    framings = {"own": {}, "close": {"framing": {"mode": "crop"}}}
    return (*c.config(fidelity={"framings": framings}), "crop")


def _config_duplicate_expression(c):
    return (*c.config(scans={"expressions": ["smile", "smile"]}), "smile")


def _config_unknown_shape(c):
    return (*c.config(scans={"posed": {"raise": {"browRaise_L": 1.0}}, "expressions": ["raise"]}),
            "browRaise_L")  # fmt: skip


def _config_too_many_expression_identities(c):
    return (*c.config(scans={"identities": 2, "expression_identities": 3}), "expression_identities")


def _library_duplicate_identity(c):
    shutil.copytree(c.lib / "ann", c.lib / "Ann")
    return (*c.config(scans={"source": str(c.lib)}), c.lib)


def _library_bad_name(c):
    shutil.copytree(c.lib / "ann", c.lib / "bob smith")
    return (*c.config(scans={"source": str(c.lib)}), c.lib / "bob smith")


def _library_no_neutral(c):
    shutil.copytree(c.smile, c.lib / "cy" / "smile")
    return (*c.config(scans={"source": str(c.lib)}), c.lib / "cy")


def _library_missing(c):
    return (*c.config(scans={"source": str(c.root / "nowhere")}), c.root / "nowhere")


CASES = [
    Case("obj-short-vertex-line", "register", "corrupt OBJ: a vertex line with 2 numbers",
         r"vertex line has 2 numbers; expected 3", _obj_short_line),
    Case("obj-face-index-out-of-range", "register", "corrupt OBJ: a face refers to vertex 999999",
         r"(?i)999999.*(range|vertices|exist)|(range|vertices).*999999", _obj_bad_index),
    Case("obj-nan-vertex", "register", "NaN vertex coordinate in a scan mesh",
         r"(?i)non-finite|nan", _obj_nan),
    Case("obj-binary-garbage", "register", "scan.obj replaced by random bytes",
         r"(?i)line|cannot|no vertices|parse", _obj_garbage),
    Case("ply-truncated", "register", "binary PLY cut at 60%",
         r"(?i)truncat|expected|short|end of file|bytes", _ply_truncated),
    Case("obj-no-uvs", "register", "scan mesh without texture coordinates",
         r"no texture coordinates \(UVs\)", _obj_no_uvs),
    Case("scan-no-mesh", "register", "scan folder without scan.obj/scan.ply",
         r"no scan\.obj or scan\.ply", _no_mesh),
    Case("scan-missing-albedo", "register", "missing albedo texture",
         r"no albedo file", _missing_albedo),
    Case("albedo-2-channels", "register", "albedo texture with 2 channels",
         r"albedo texture must have .*channels, found 2", _albedo_channels),
    Case("albedo-truncated-exr", "register", "albedo EXR cut in half (unreadable)",
         r"cannot (open|read) image", _albedo_truncated),
    Case("albedo-nan", "register", "NaN texels in the albedo EXR",
         r"non-finite \(NaN/inf\) texel", _albedo_nan),
    Case("landmarks-bad-json", "register", "landmarks.json cut mid-list",
         r"cannot read landmarks JSON", _landmarks_json),
    Case("landmarks-count", "register", "landmarks.json with 10 points",
         r"(?i)68", _landmarks_count),
    Case("landmarks-67", "register", "landmarks.json with 67 points",
         r"expected 68 landmark points of 3 coordinates, got shape \(67, 3\)", _landmarks_67),
    Case("landmarks-groups-reordered", "register", "landmark groups listed in reverse order",
         r"landmark_residual \(rigid\): .*whole iBUG groups in another order", _landmarks_groups),
    Case("obj-cut-mid-record", "register", "scan.obj cut inside its last face",
         r"the file ends inside a record", _obj_cut),
    Case("metadata-colour-space", "register", "scan.json with an unknown albedo colour space",
         r"scan metadata albedo\.colour_space: 'aces' is not one of", _metadata_colour_space),
    Case("metadata-wrong-units", "register", "scan.json declares a unit the mesh's scale rules out",
         r"units is '(m|mm)', but the registered face is .*the mesh looks like",
         _metadata_wrong_units),
    Case("neutral-wrong-topology", "register",
         "expression scan registered against a neutral of another topology (10 vertices)",
         r"registered neutral has 10 vertices, the model has \d+", _wrong_topology_neutral),
    Case("face-model-corrupt", "register", "face_model.npz that is not an npz",
         r"not a readable face model", _model_corrupt),
    Case("clean-neutral-wrong-size", "clean", "clean neutral albedo 32 px, scan textures 64 px",
         r"(?i)size|32", _clean_size),
    Case("clean-missing-fine-mask", "clean", "fine mask file missing",
         r"file does not exist", _clean_missing_mask),
    Case("mask-2-channels", "clean", "coarse mask with 2 channels",
         r"a mask needs 1, 3 or 4 channels, found 2", _mask_channels),
    Case("wrinkles-albedo-1-channel", "wrinkles", "cleaned expression albedo with 1 channel",
         r"expected 3 channels, found 1", _agg_channels),
    Case("wrinkles-tension-wrong-size", "wrinkles", "tension map 32 px, neutral 64 px",
         r"size 32x32 differs from the neutral albedo's 64x64", _agg_size),
    Case("wrinkles-missing-texture", "wrinkles", "cleaned displacement missing",
         r"(?i)does not exist|missing", _agg_missing),
    Case("wrinkles-truncated-exr", "wrinkles", "tension map EXR cut at 40%",
         r"(?i)cannot (open|read)", _agg_truncated),
    Case("wrinkles-temperature-0", "wrinkles", "wrinkles.temperature 0 (out of range)",
         r"wrinkles\.temperature must be a positive finite number, got 0\.0", _agg_temperature),
    Case("tension-wrong-topology", "wrinkles", "registered expression with V-1 vertices",
         r"(?i)shape|vertices", _tension_topology),
    Case("tension-nan-vertices", "wrinkles", "NaN in a registered expression mesh",
         r"(?i)nan|non-finite", _tension_nan),
    Case("graft-selection-other-target", "graft", "graft selection written for another identity",
         r"selection is for 'bob', not 'cy'", _graft_selection),
    Case("render-missing-texture", "render", "an identity's expanded albedo missing",
         r"(?i)does not exist|missing|cannot", _render_missing),
    Case("render-displacement-3-channels", "render", "compressed displacement with 3 channels",
         r"compressed_displacement texture must have 1 channel\(s\), found 3", _render_channels),
    Case("render-pool-missing-map", "render", "an identity's wrinkle maps were never made",
         r"render pool texture does not exist", _pool_missing_map),
    Case("config-unknown-expression", "config", "scans.expressions names 'smirk'",
         r"(?i)unknown.*smirk|smirk.*unknown", _config_unknown_expression),
    Case("config-showcase-unknown", "config", "showcase.expressions names 'yawn'",
         r"showcase\.expressions: unknown expression 'yawn'", _config_unknown_showcase_expression),
    Case("config-showcase-shape", "config", "showcase surprise needs shapes the model lacks",
         r"showcase\.expressions: 'surprise' needs shape\(s\) browInnerUp_L",
         _config_showcase_shape_missing),
    Case("config-fidelity-framing", "config", "a fidelity framing with an unknown framing mode",
         r"config fidelity\.framings\.close: render config framing\.mode must be head or face",
         _config_fidelity_framing),
    Case("config-duplicate-expression", "config", "scans.expressions lists smile twice",
         r"scans\.expressions lists 'smile' twice", _config_duplicate_expression),
    Case("config-unknown-shape", "config", "posed expression uses an unknown model shape",
         r"unknown shape 'browRaise_L'", _config_unknown_shape),
    Case("config-expression-identities", "config", "more expression identities than identities",
         r"scans\.expression_identities \(3\) is larger than scans\.identities \(2\)",
         _config_too_many_expression_identities),
    Case("library-duplicate-identity", "config", "identity folders 'ann' and 'Ann'",
         r"differ only in case \(duplicate identity\)", _library_duplicate_identity),
    Case("library-bad-identity-name", "config", "identity folder 'bob smith' (space)",
         r"not a valid identity or expression name", _library_bad_name),
    Case("library-identity-without-neutral", "config", "identity folder without neutral/",
         r"identity folder has no neutral/ scan", _library_no_neutral),
    Case("library-missing", "config", "scans.source folder does not exist",
         r"scan library folder does not exist", _library_missing),
]  # fmt: skip


def snapshot(paths) -> dict:
    out = {}
    for p in map(Path, paths):
        if p.is_dir():
            out[str(p)] = {str(f): hashlib.sha256(f.read_bytes()).hexdigest()
                           for f in sorted(p.rglob("*")) if f.is_file()}  # fmt: skip
        elif p.exists():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[str(p)] = None
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_gives_one_clear_message_and_no_output(case, base, tmp_path):
    ctx = Ctx(base[0], base[1], tmp_path)
    call, outputs, named = case.setup(ctx)
    before = snapshot(outputs)
    with pytest.raises(InputError) as err:
        call()
    message = str(err.value)
    if os.environ.get("BAD_INPUT_MESSAGES"):  # collect the messages for docs/bad-input.md
        with open(os.environ["BAD_INPUT_MESSAGES"], "a") as fh:
            fh.write(json.dumps({"id": case.id, "message": message, "root": str(tmp_path)}) + "\n")
    assert re.search(case.message, message), message
    assert os.fspath(named) in message, message
    assert len(message.splitlines()) == 1 and "Traceback" not in message
    assert snapshot(outputs) == before  # absent stays absent, earlier outputs unchanged
    leftovers = [p for p in ctx.out.rglob("*") if ".partial" in p.name] if ctx.out.exists() else []
    assert leftovers == []


def test_at_least_twenty_cases_across_stages():
    assert len(CASES) >= 20
    assert {c.stage for c in CASES} >= {
        "register",
        "clean",
        "wrinkles",
        "graft",
        "render",
        "config",
    }


# ------------------------------------------------------------------------- through the CLI
CLI_CASES = [
    ("scans:\n  identites: 4\n", r"identites"),  # typo of a key
    ("scans:\n  texture_size: 100\n", r"power of two"),  # out of range
    ("scans:\n  expressions: [smile, smirk]\n", r"smirk"),  # unknown expression
    ("wrinkles:\n  temperature: -1\n", r"temperature"),  # out of range (schema)
]


@pytest.mark.parametrize("config, message", CLI_CASES, ids=[m for _, m in CLI_CASES])
def test_bad_config_through_the_cli(tmp_path, config, message):
    work = copy_workflow(tmp_path)
    (work / "config" / "bad.yaml").write_text(config)
    proc = run_snakemake(work, "-n", "all", "--configfile", "config/bad.yaml", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert re.search(message, out), out[-2000:]
    assert not (work / "results").exists()


def test_bad_scan_through_the_cli_names_the_file_and_keeps_outputs(base, tmp_path):
    """A real library with a truncated albedo: the registration job fails with the message."""
    root, _ = base
    lib = tmp_path / "lib"
    shutil.copytree(root / "lib", lib)
    truncate(lib / "ann" / "smile" / "albedo.exr")
    work = copy_workflow(tmp_path / "work")
    (work / "config" / "lib.yaml").write_text(
        f"scans:\n  source: {lib}\n  texture_size: {S}\nrender_shards:\n  enabled: false\n"
        "atlas:\n  preview_size: 128\n"
    )
    target = "results/registered/ann/smile.npz"
    proc = run_snakemake(work, target, "--configfile", "config/lib.yaml", check=False)
    assert proc.returncode != 0
    log = (work / "logs" / "register_scan" / "ann" / "smile.log").read_text()
    assert re.search(r"error: .*albedo\.exr: cannot (open|read) image", log), log[-2000:]
    assert "Traceback" not in log
    assert (work / "results" / "registered" / "ann" / "neutral.npz").exists()  # kept
    assert not (work / "results" / "registered" / "ann" / "smile.npz").exists()
    assert not list((work / "results").rglob("*.partial*"))
