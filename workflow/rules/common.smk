# Config validation, helpers and wildcard constraints shared by every rule file.
import math
import os
import re
import sys

from snakemake.exceptions import WorkflowError
from snakemake.logging import logger
from snakemake.utils import validate

sys.path.insert(0, workflow.basedir)

from stages import layout, resources  # noqa: E402
from stages.closure import closure_digest, import_closure  # noqa: E402
from stages.config import (  # noqa: E402
    check_config,
    coarse_user_masks,
    identity_table,
    model_expression_names,
    posed_expressions,
    scan_sources,
    schema_error,
    showcase_settings,
    skin_tiles,
)
from stages.heal import heal_workflow, job_tmpdir as job_tmp_path  # noqa: E402

# Every config error stops the load here, as one line naming the key: the schema (types,
# ranges, unknown keys; defaults filled in), then the checks a schema cannot make.
try:
    validate(config, schema="../schemas/config.schema.yaml", set_default=True)
except WorkflowError as exc:
    raise schema_error(exc) from None
check_config(config)
# The user coarse mask as {tile: path}: a "{tile}" pattern in a rule's params would be taken
# for a wildcard of the rule.
if config["clean"]["coarse_user_mask"] is not None:
    config["clean"]["coarse_user_mask"] = coarse_user_masks(config)

# Outputs of earlier runs that changed since their job recorded them (a truncated map, a cut
# render) are removed here, one line each, so that their rules run again; a dry run only says
# so. Temporaries that killed runs left are removed too (stages.heal).
HEALED = []
if workflow.is_main_process:
    _lines, HEALED = heal_workflow(workflow.output_settings.dryrun, workflow.snakemake_tmp_dir)
    for _line in _lines:
        logger.warning(f"heal: {_line}")


#: The report's first category: the headline table, the base-vs-full showcase and the CED of
#: the headline test set (Snakemake lists categories by name).
GLANCE = "At a glance"


#: A posed expression's name: any scan name but the neutral's.
POSED_NAME = r"(?!neutral$)[A-Za-z0-9][A-Za-z0-9_\-]*"


wildcard_constraints:
    expression=r"[A-Za-z0-9][A-Za-z0-9_\-]*",
    identity=r"[A-Za-z0-9][A-Za-z0-9_\-]*",


def code_hash(script):
    """A rule's code parameter: the sha256 of its script and the script's import closure.

    Snakemake reruns a job whose parameters changed since it ran (its params rerun trigger),
    so editing a stage module reruns exactly the jobs of the rules whose closure holds it, and
    a file whose content did not change (a fresh checkout, a copied work directory) reruns
    nothing. Computed once per script when the workflow loads.
    """
    if script not in CODE_HASHES:
        path = os.path.join(workflow.basedir, "workflow", "scripts", f"{script}.py")
        CODE_HASHES[script] = closure_digest(
            [path, *import_closure(path, workflow.basedir)], workflow.basedir
        )
    return CODE_HASHES[script]


CODE_HASHES = {}


def model_inputs():
    """Upstream model files that the face model is built from (none for the demo)."""
    model = config["model"]
    if model["source"] == "ict":
        root = os.path.join(model["path"], "FaceXModel")
        return [
            os.path.join(root, "generic_neutral_mesh.obj"),
            os.path.join(root, "vertex_indices.json"),
        ]
    return []


ATLAS_EXPRESSIONS = model_expression_names(config)


def atlas_outputs():
    return expand("results/atlas/{expression}/preview.png", expression=ATLAS_EXPRESSIONS)


# ----------------------------------------------------------------------------- identities
IDENTITY_TABLE = identity_table(config)
IDENTITIES = [row["identity"] for row in IDENTITY_TABLE]
IDENTITY = {row["identity"]: row for row in IDENTITY_TABLE}
#: The simulated identities (scans.source holds "demo"): their scans are made by simulate_scans.
SIMULATED_IDENTITIES = [row["identity"] for row in IDENTITY_TABLE if row["simulated"]]
SIMULATED = bool(SIMULATED_IDENTITIES)
POSED = posed_expressions(config) if SIMULATED else {}
SCAN_SOURCES = scan_sources(config)


def identity_index(wildcards):
    """Index of the identity in the identity table (seeds its random draws)."""
    return IDENTITY[wildcards.identity]["index"]


def identity_posed(wildcards):
    """{posed expression: {shape: weight}} of a simulated identity ({} if neutral-only)."""
    return {name: POSED[name] for name in IDENTITY[wildcards.identity]["expressions"]}


TILES = skin_tiles(config)
TEXTURE_SIZE = config["scans"]["texture_size"]
EXPRESSION_IDENTITIES = [row["identity"] for row in IDENTITY_TABLE if row["expressions"]]
if not EXPRESSION_IDENTITIES and workflow.is_main_process:
    logger.warning(
        f"no identity of the scan library ({', '.join(SCAN_SOURCES)}) has expression scans: "
        "there are no wrinkle maps to make or graft, so all stops after the registrations and "
        "the clean neutrals (no renders, no evaluation); add expression scan folders (smile/, "
        "blink/, ...) beside neutral/ to at least one identity, or graft from another library: "
        "scans.source: [demo, <this folder>]"
    )


def scan_files(identity, scan):
    """Input files of one scan: the simulated identity folder, or the real scan's files."""
    if IDENTITY[identity]["simulated"]:
        return [f"results/scans/{identity}"]
    folder = os.path.join(IDENTITY[identity]["root"], identity, scan)
    names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    wanted = ("scan.", "albedo.", "displacement.", "landmarks.", "edit_mask.")
    return [os.path.join(folder, n) for n in names if n.startswith(wanted)]


def scan_input(wildcards):
    return scan_files(wildcards.identity, wildcards.expression)


def scan_dir(wildcards):
    return os.path.join(
        IDENTITY[wildcards.identity]["root"], wildcards.identity, wildcards.expression
    )


def neutral_registration(wildcards):
    """The identity's registered neutral, for expression scans (the identity is held)."""
    if wildcards.expression == "neutral":
        return []
    return f"results/registered/{wildcards.identity}/neutral.npz"


CLEAN_ROOT = layout.CLEAN


def clean_neutral_files(identity, kind):
    """The identity's clean neutral textures (rule repair_neutral), one per skin tile."""
    return [layout.clean_neutral(identity, kind, tile) for tile in TILES]


def clean_neutral(kind):
    """Input function: the identity's clean neutral textures (one per skin tile)."""

    def inputs(wildcards):
        return clean_neutral_files(wildcards.identity, kind)

    return inputs


def clean_neutral_paths(wildcards, kind):
    """Per-tile paths of the clean neutral textures (for params)."""
    return dict(zip(TILES, clean_neutral_files(wildcards.identity, kind), strict=True))


def neutral_override(kind):
    """Input function: a clean neutral supplied with a real library, if it has one (else none).

    ``<scans>/<identity>/neutral/clean_{albedo,displacement}.<tile>.exr``; both kinds or none.
    """

    def inputs(wildcards):
        row = IDENTITY[wildcards.identity]
        if row["simulated"]:
            return []
        folder = os.path.join(row["root"], wildcards.identity, "neutral")
        files = {
            k: [os.path.join(folder, f"clean_{k}.{tile}.exr") for tile in TILES]
            for k in ("albedo", "displacement")
        }
        if not any(os.path.exists(p) for paths in files.values() for p in paths):
            return []
        return files[kind]  # partly present: the missing ones fail as missing inputs

    return inputs


def clean_albedo_paths(wildcards):
    return clean_neutral_paths(wildcards, "albedo")


def clean_displacement_paths(wildcards):
    return clean_neutral_paths(wildcards, "displacement")


def per_tile(pattern):
    """``pattern`` expanded over the skin tiles (other braces kept for Snakemake)."""
    return [pattern.replace("{tile}", str(tile)) for tile in TILES]


def registration_outputs():
    return [
        f"results/registered/{row['identity']}/{scan}.npz"
        for row in IDENTITY_TABLE
        for scan in ["neutral", *row["expressions"]]
    ]


def cleaned_outputs():
    return [
        f"results/textures_clean/{row['identity']}/{expr}/preview.png"
        for row in IDENTITY_TABLE
        for expr in row["expressions"]
    ]


GRAFTED_IDENTITIES = [row["identity"] for row in IDENTITY_TABLE if not row["expressions"]]
MAP_NAMES = list(layout.MAP_NAMES)


def one_of(names):
    """Wildcard regex matching exactly these names (nothing when empty)."""
    return "|".join(re.escape(n) for n in names) if names else "(?!x)x"


def expression_registrations(wildcards):
    expressions = IDENTITY[wildcards.identity]["expressions"]
    return [f"results/registered/{wildcards.identity}/{e}.npz" for e in expressions]


def cleaned_textures(wildcards):
    expressions = IDENTITY[wildcards.identity]["expressions"]
    return [
        f"results/textures_clean/{wildcards.identity}/{e}/{kind}.{tile}.exr"
        for e in expressions
        for kind in ("albedo", "displacement")
        for tile in TILES
    ]


def identity_expressions(wildcards):
    return list(IDENTITY[wildcards.identity]["expressions"])


def candidate_neutrals(wildcards):
    """Clean neutral albedos of the graft candidates (the identities with wrinkle maps)."""
    return [p for i in EXPRESSION_IDENTITIES for p in clean_neutral_files(i, "albedo")]


GRAFT_CANDIDATES = layout.GRAFT_CANDIDATES


def registration_reports(identities):
    """``{identity: [its neutral's report, its expression scans' reports...]}``: the quality
    gate's verdicts that decide who enters the graft candidates and the render pool."""
    return {
        i: [f"results/registered/{i}/{s}.json" for s in ("neutral", *IDENTITY[i]["expressions"])]
        for i in identities
    }


def report_files(identities):
    return [p for paths in registration_reports(identities).values() for p in paths]


def graft_source(wildcards):
    """The source identity chosen by the select_graft_source checkpoint."""
    import json

    with open(checkpoints.select_graft_source.get(identity=wildcards.identity).output[0]) as fh:
        return json.load(fh)["source"]


def graft_inputs(wildcards):
    """The chosen source's wrinkle maps, manifest and clean neutral (named inputs)."""
    source = graft_source(wildcards)
    return {
        "source_maps": [layout.wrinkle_map(source, m, t) for m in MAP_NAMES for t in TILES],
        "source_manifest": os.path.join(layout.WRINKLES, source, "manifest.json"),
        "source_albedo": clean_neutral_files(source, "albedo"),
        "source_displacement": clean_neutral_files(source, "displacement"),
    }


def cleaned_paths(wildcards):
    """``{kind: {expression: {tile: path}}}`` of the identity's cleaned expression textures."""
    return {
        kind: {
            e: {t: layout.texture(wildcards.identity, e, kind, t, clean=True) for t in TILES}
            for e in identity_expressions(wildcards)
        }
        for kind in layout.TEXTURE_KINDS
    }


def wrinkle_outputs():
    return expand("results/wrinkles/{identity}/manifest.json", identity=IDENTITIES)


VARIANTS = list(config["render_shards"]["variants"])
#: Wall time of one render shard: the demo renders take ~5 s each (192 px, 12 samples, 2 threads,
#: under load); half a minute per image and variant keeps headroom for larger scenes.
RENDER_MINUTES = 10 + config["render_shards"]["images_per_shard"] * len(VARIANTS) / 2


def render_pool_files():
    """Every textured identity's clean neutral and wrinkle maps (the render pool)."""
    files = []
    for identity in IDENTITIES:
        files += clean_neutral_files(identity, "albedo")
        files += clean_neutral_files(identity, "displacement")
        files += [layout.wrinkle_map(identity, m, t) for m in MAP_NAMES for t in TILES]
    return sorted(set(files))


def render_textures(wildcards):
    """A render shard's texture input: the pool listing, which depends on every pool texture.

    One file per shard instead of the whole pool keeps the DAG small (paper scale: 1,000
    shards x 1,040 textures were a million file nodes); reruns are the same, since a changed
    texture or identity list rewrites the listing.
    """
    return "results/renders/texture_pool.json"


SHOWCASE_IDENTITY, SHOWCASE_POSED = showcase_settings(config, EXPRESSION_IDENTITIES)


def render_outputs():
    if not (config["render_shards"]["enabled"] and EXPRESSION_IDENTITIES):
        return []
    showcase = ["results/report/showcase.png"] if SHOWCASE_IDENTITY else []
    items = gather.render("{scatteritem}")
    return [f"results/renders/{v}/{item}" for v in VARIANTS for item in items] + showcase


def scan_outputs():
    return expand("results/scans/{identity}", identity=SIMULATED_IDENTITIES)


def current_job(wildcards):
    """Whether a job of these wildcards belongs to this configuration's DAG (its identity,
    scan or atlas expression and render shard are configured)."""
    identity, expression = wildcards.get("identity"), wildcards.get("expression")
    if identity is not None and identity not in IDENTITY:
        return False
    if identity is not None and expression is not None:
        if expression not in ("neutral", *IDENTITY[identity]["expressions"]):
            return False
    elif expression is not None and expression not in ATLAS_EXPRESSIONS:
        return False
    item = wildcards.get("scatteritem")
    return item is None or item in gather.render("{scatteritem}")


def healed_outputs():
    """The outputs removed when the workflow loaded because a file of them was damaged.

    The all rule requests them (Snakemake remakes a missing intermediate file only for a job
    that needs it, and the jobs that read these are up to date). An output of a job that this
    configuration no longer has (another identity count, say) stays removed.
    """
    return [
        h.output
        for h in HEALED
        if workflow.is_rule(h.rule)
        and workflow.get_rule(h.rule).is_producer(h.output)
        and current_job(h.wildcards)
    ]


def all_outputs():
    return [
        *healed_outputs(),
        "results/model/face_model.npz",
        "results/atlas/stats.csv",
        *atlas_outputs(),
        *scan_outputs(),
        *registration_outputs(),
        "results/evaluation/registration.csv",
        *cleaned_outputs(),
        *(wrinkle_outputs() if EXPRESSION_IDENTITIES else []),
        *render_outputs(),
        # evaluation and report (workflow/rules/evaluate.smk, included after this file)
        *evaluation_outputs(),
    ]


# ----------------------------------------------------------------------------- resources
# What each job asks a cluster for (workflow/profiles/slurm; a local run only uses threads and
# checks mem_mb against --resources). From the peak memory and wall time measured at two texture
# sizes (docs/cluster.md), with headroom: a base plus a part per megatexel
# of one map (all skin tiles) where a stage holds whole textures, times the attempt (twice on the
# first retry), so a job that SLURM killed for memory or time asks for more the next time.
MEGATEXELS = TEXTURE_SIZE**2 * len(TILES) / 2**20
SNAKEMAKE_JOB_MB = resources.SNAKEMAKE_JOB_MB


def mem_request(base_mb, per_megatexel_mb=0):
    """Resource function: the stage's ``base_mb + per_megatexel_mb * MEGATEXELS`` MB times the
    attempt, plus Snakemake's own processes in the job."""

    def mem_mb(wildcards, attempt):
        return int(SNAKEMAKE_JOB_MB + (base_mb + per_megatexel_mb * MEGATEXELS) * attempt)

    return mem_mb


def register_mem(wildcards, attempt):
    """Resource function of a registration: its base, the baked maps and the scan's own images
    (their headers, read when the job is scheduled; a simulated scan not yet written counts
    the simulator's scan texture size), times the attempt (stages.resources)."""
    ratio = config["scans"]["scan_texel_ratio"]
    simulated = IDENTITY[wildcards.identity]["simulated"]
    fallback = resources.simulated_scan_px(TEXTURE_SIZE, ratio) if simulated else 0
    mp = resources.scan_megapixels(scan_dir(wildcards), fallback)
    return int(SNAKEMAKE_JOB_MB + resources.register_mem_mb(MEGATEXELS, mp) * attempt)


def render_mem(resolution):
    """Resource function of a render job: its base, the textures and the render buffers of
    ``resolution`` squared pixels, times the attempt (stages.resources)."""

    def mem_mb(wildcards, attempt):
        return int(SNAKEMAKE_JOB_MB + resources.render_mem_mb(MEGATEXELS, resolution) * attempt)

    return mem_mb


def job_tmpdir(rule):
    """Resource function: the job's own temporary folder (its TMPDIR) under .snakemake/tmp/.

    What a killed job leaves there (Blender's blender_* folder, the renderer's frames) is
    removed when the next run starts, instead of piling up in the system's temporary folder.
    """

    def tmpdir(wildcards):
        return job_tmp_path(rule, dict(wildcards.items()))

    return tmpdir


def runtime_request(base_min, per_megatexel_min=0):
    """Resource function: wall-time request in minutes, times the attempt."""

    def runtime(wildcards, attempt):
        return int(math.ceil((base_min + per_megatexel_min * MEGATEXELS) * attempt))

    return runtime
