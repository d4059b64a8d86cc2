"""Every config error is found when the workflow loads, as one line naming the key.

Each bad config runs ``snakemake -n all`` on a copy of the workflow: the load stops before the
DAG is built, with one :class:`~stages.errors.InputError` line that names the config key (and
the file, where there is one), and nothing is written to ``results/``. The cases the schema
used to let through (NaN and infinity, sizes no machine can hold, render settings without
types, a variant list the DAG could not build) and the config forms that now work (any
non-empty subset of the render variants, a ``{tile}`` pattern for the user coarse mask) are
here; docs/bad-input.md lists the messages.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, copy_workflow, run_snakemake


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return copy_workflow(tmp_path_factory.mktemp("config-errors"))


def dry_run(work: Path, name: str, text: str, *targets: str, check: bool = False):
    (work / "config" / f"{name}.yaml").write_text(text)
    return run_snakemake(
        work, "-n", *(targets or ["all"]), "--configfile", f"config/{name}.yaml", check=check
    )


def load_error(proc) -> str:
    """The message line of the InputError that stopped the load (the line after its header)."""
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out[-2000:]
    lines = out.splitlines()
    heads = [i for i, line in enumerate(lines) if line.startswith("InputError in file ")]
    assert heads, out[-2000:]
    assert "Building DAG of jobs" not in out  # stopped at load time, before any planning
    return lines[heads[0] + 1]


#: (id, config, regex the message line must match, the key it names)
BAD = [
    # 1. non-finite numbers anywhere, named by their dotted key
    ("nan-tension-strength", "tension:\n  strength: .nan\n",
     r"^config tension\.strength: nan is not a finite number$", "tension.strength"),
    ("inf-wrinkles-temperature", "wrinkles:\n  temperature: .inf\n",
     r"^config wrinkles\.temperature: inf is not a finite number$", "wrinkles.temperature"),
    ("nan-displacement-scale", "render:\n  displacement:\n    scale: .nan\n",
     r"^config render\.displacement\.scale: nan is not a finite number$",
     "render.displacement.scale"),
    ("nan-in-a-range", "render:\n  camera:\n    distance: [45.0, .nan]\n",
     r"^config render\.camera\.distance\[1\]: nan is not a finite number$",
     "render.camera.distance[1]"),
    ("inf-posed-weight",
     "scans:\n  posed:\n    raise: {browInnerUp_L: .inf}\n  expressions: [raise]\n",
     r"^config scans\.posed\.raise\.browInnerUp_L: inf is not a finite number$",
     "scans.posed.raise.browInnerUp_L"),
    ("nan-integer-key", "graft:\n  k: .nan\n",
     r"^config graft\.k: nan is not of type 'integer'$", "graft.k"),
    # 2. upper bounds
    ("wrinkles-preview-size", "wrinkles:\n  preview_size: 100000\n",
     r"^config wrinkles\.preview_size: 100000 is greater than the maximum of 4096$",
     "wrinkles.preview_size"),
    ("render-resolution", "render:\n  resolution: 100000\n",
     r"^config render\.resolution: 100000 is greater than the maximum of 8192$",
     "render.resolution"),
    ("render-resolution-pair", "render:\n  resolution: [640, 100000]\n",
     r"^config render\.resolution\[1\]: 100000 is greater than the maximum of 8192$",
     "render.resolution[1]"),
    ("render-samples", "render:\n  samples: 1000000\n",
     r"^config render\.samples: 1000000 is greater than the maximum of 4096$", "render.samples"),
    ("texture-size", "scans:\n  texture_size: 100000\n",
     r"^config scans\.texture_size: 100000 is greater than the maximum of 8192$",
     "scans.texture_size"),
    ("showcase-size", "showcase:\n  size: 100000\n",
     r"^config showcase\.size: 100000 is greater than the maximum of 4096$", "showcase.size"),
    ("displacement-levels", "render:\n  displacement:\n    levels: 12\n",
     r"^config render\.displacement\.levels: 12 is greater than the maximum of 6$",
     "render.displacement.levels"),
    ("shard-images", "render_shards:\n  images_per_shard: 1000000\n",
     r"^config render_shards\.images_per_shard: 1000000 is greater than the maximum",
     "render_shards.images_per_shard"),
    # 3. render variants: non-empty, each once, known
    ("variants-empty", "render_shards:\n  variants: []\n",
     r"^config render_shards\.variants: \[\] should be non-empty$", "render_shards.variants"),
    ("variants-twice", "render_shards:\n  variants: [base, base, full]\n",
     r"^config render_shards\.variants: \['base', 'base', 'full'\] has non-unique elements$",
     "render_shards.variants"),
    ("variants-unknown", "render_shards:\n  variants: [base, fancy]\n",
     r"^config render_shards\.variants\[1\]: 'fancy' is not one of ", "render_shards.variants"),
    # 5. typed registration and render keys
    ("registration-negative", "registration:\n  params:\n    fit_iterations: -5\n",
     r"^config registration\.params\.fit_iterations: -5 is less than the minimum of 0$",
     "registration.params.fit_iterations"),
    ("registration-string", "registration:\n  params:\n    smoothness: high\n",
     r"^config registration\.params\.smoothness: 'high' is not of type 'number'$",
     "registration.params.smoothness"),
    ("registration-keep-share", "registration:\n  params:\n    fit_keep: 1.5\n",
     r"^config registration\.params\.fit_keep: 1\.5 is greater than the maximum of 1$",
     "registration.params.fit_keep"),
    ("render-threads-string", "render:\n  threads: two\n",
     r"^config render\.threads: 'two' is not of type 'integer'$", "render.threads"),
    ("render-method", "render:\n  displacement:\n    method: smooth\n",
     r"^config render\.displacement\.method: 'smooth' is not one of ",
     "render.displacement.method"),
    ("render-share", "render:\n  expression:\n    blink_share: 2\n",
     r"^config render\.expression\.blink_share: 2 is greater than the maximum of 1$",
     "render.expression.blink_share"),
    ("render-range-length", "render:\n  head_pose:\n    yaw: [-15.0]\n",
     r"^config render\.head_pose\.yaw: \[-15\.0\] is too short$", "render.head_pose.yaw"),
    ("render-tension-typo", "render:\n  tension:\n    strenght: 3\n",
     r"^config render\.tension\.strenght: unknown key; known: strength, bias, ",
     "render.tension.strenght"),
    # unknown keys, at the top and in a section
    ("unknown-top-level-key", "renders:\n  samples: 4\n",
     r"^config renders: unknown key; known: seed, model, tension, ", "renders"),
    ("unknown-section-key", "scans:\n  identites: 4\n",
     r"^config scans\.identites: unknown key; known: source, identities, ", "scans.identites"),
    # 7. an empty posed-expression list with expression identities
    ("expressions-empty", "scans:\n  expressions: []\n",
     r"^config scans\.expressions is empty, but scans\.expression_identities is 3: ",
     "scans.expressions"),
    # 4. the user coarse mask pattern
    ("coarse-mask-missing", 'clean:\n  coarse_user_mask: "masks/none.{tile}.png"\n',
     r"^masks/none\.1001\.png: user coarse mask of skin tile 1001 does not exist "
     r"\(config clean\.coarse_user_mask\)$", "clean.coarse_user_mask"),
    ("coarse-mask-other-field", 'clean:\n  coarse_user_mask: "masks/{identity}.{tile}.png"\n',
     r"^config clean\.coarse_user_mask: 'masks/\{identity\}\.\{tile\}\.png' may name only "
     r"\{tile\}, not \{identity\}$", "clean.coarse_user_mask"),
]  # fmt: skip


@pytest.mark.parametrize("config, message, key", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_config_stops_the_load_with_one_line_naming_the_key(work, config, message, key):
    proc = dry_run(work, "bad", config)
    line = load_error(proc)
    assert re.search(message, line), line
    assert key in line
    assert "Traceback" not in proc.stdout + proc.stderr
    assert not (work / "results").exists()


# ------------------------------------------------------------------ render variants (subsets)
def planned_variants(out: str) -> set:
    return set(re.findall(r"results/renders/(\w+)/\d+-of-\d+", out))


@pytest.mark.parametrize(
    "variants", [["base", "albedo_only"], ["full"], ["displacement_only", "base"]]
)
def test_any_subset_of_variants_plans_only_those(work, variants):
    proc = dry_run(work, "variants", f"render_shards:\n  variants: [{', '.join(variants)}]\n")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert planned_variants(out) == set(variants)
    if "evaluation skipped" not in out:  # one training per rendered variant
        trained = set(re.findall(r"results/landmarks/(\w+)/model\.pt", out))
        assert trained == set(variants)


# ------------------------------------------------------------------------ user coarse mask
def test_coarse_user_mask_tile_pattern_runs(tmp_path):
    """``clean.coarse_user_mask: masks/mask.{tile}.png`` loads and its mask is the coarse mask."""
    import cv2

    work = copy_workflow(tmp_path)
    (work / "masks").mkdir()
    mask = np.zeros((64, 64), np.uint8)
    mask[:32] = 255
    cv2.imwrite(str(work / "masks" / "mask.1001.png"), mask)
    config = 'clean:\n  coarse_user_mask: "masks/mask.{tile}.png"\nscans:\n  texture_size: 64\n'
    dry_run(work, "mask", config, check=True)  # the whole DAG plans
    target = "results/masks/coarse.1001.png"
    run_snakemake(work, target, "--configfile", "config/mask.yaml")
    out = cv2.imread(str(work / target), cv2.IMREAD_UNCHANGED)
    assert out.shape == (64, 64)
    assert out[:32].min() == 255 and out[32:].max() == 0
    log = (work / "logs" / "coarse_mask" / "coarse.log").read_text()
    assert "user masks masks/mask.1001.png" in log


def test_empty_expressions_without_expression_identities_is_a_neutral_only_library(work):
    proc = dry_run(work, "neutral", "scans:\n  expressions: []\n  expression_identities: 0\n")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "results/registered/id000/neutral.npz" in out
    assert "clean_textures" not in out
    # one message says what is missing and why all stops there
    assert out.count("has expression scans: there are no wrinkle maps to make or graft") == 1


# ---------------------------------------------------------------------------- config files
def test_workflow_config_file_not_a_mapping_is_named(tmp_path):
    work = copy_workflow(tmp_path)
    (work / "config" / "config.yaml").write_text("- seed\n- 42\n")
    proc = run_snakemake(work, "-n", "all", check=False)
    line = load_error(proc)
    assert line.startswith("config/config.yaml: config file must hold a mapping of keys")
    assert line.endswith("at its top level, found a list")
    (work / "config" / "config.yaml").write_text("seed: 42\nmodel: [\n")
    line = load_error(run_snakemake(work, "-n", "all", check=False))
    assert re.fullmatch(r"config/config\.yaml:3: config file is not valid YAML: .+", line), line


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("nope", None, r"No such file or directory: 'config/nope\.yaml'"),
        ("list", "- seed\n- 42\n", r"Config file must be given as JSON or YAML"),
        ("scalar", "hello\n", r"Config file must be given as JSON or YAML"),
    ],
)
def test_configfile_is_read_by_snakemake_before_the_workflow(work, name, text, message):
    """--configfile files are read by Snakemake's command line before the Snakefile runs, so
    their errors are Snakemake's own (docs/bad-input.md): the run stops, nothing is written."""
    if text is not None:
        (work / "config" / f"{name}.yaml").write_text(text)
    proc = run_snakemake(work, "-n", "all", "--configfile", f"config/{name}.yaml", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert re.search(message, out), out[-2000:]
    assert not (work / "results").exists()


# ------------------------------------------------------------------------------ in process
def test_shipped_configs_validate_and_are_finite():
    """Every config in config/ passes the schema (with the new bounds) and the checks."""
    import yaml
    from snakemake.utils import update_config, validate

    from stages.config import check_finite

    for path in sorted((ROOT / "config").glob("*.yaml")):
        config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
        update_config(config, yaml.safe_load(path.read_text()))
        validate(config, str(ROOT / "workflow" / "schemas" / "config.schema.yaml"))
        check_finite(config)


def test_config_key_and_check_finite():
    from stages.config import check_finite, config_key
    from stages.errors import InputError

    assert config_key(("render", "camera", "distance", 1)) == "render.camera.distance[1]"
    assert config_key(()) == ""
    check_finite({"a": [1, 2.5, {"b": True}], "c": None, "d": "nan"})
    with pytest.raises(InputError, match=r"^config a\[2\]\.b: -inf is not a finite number$"):
        check_finite({"a": [1, 2.5, {"b": float("-inf")}]})


def test_schema_error_without_a_validation_error_is_passed_on():
    from stages.config import schema_error

    exc = RuntimeError("other")
    assert schema_error(exc) is exc


def test_render_tension_default_stays_empty():
    """render.tension types its keys but keeps {} (the tension section) as its default."""
    from stages import schema

    assert schema.defaults("render")["tension"] == {}
