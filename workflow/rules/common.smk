# Config validation, the identity tables, wildcard constraints and the path helpers that several
# rule files share. Every path comes from stages.layout; rule docstrings name their outputs
# relative to the results folder.
import os
import re
import sys

from snakemake.exceptions import WorkflowError
from snakemake.logging import logger
from snakemake.utils import validate

sys.path.insert(0, workflow.basedir)

from stages import layout  # noqa: E402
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


#: The report's first category: the headline table, the base-vs-full showcase and the CED of
#: the headline test set (Snakemake lists categories by name).
GLANCE = "At a glance"


#: A posed expression's name: any scan name but the neutral's.
POSED_NAME = r"(?!neutral$)[A-Za-z0-9][A-Za-z0-9_\-]*"


wildcard_constraints:
    expression=r"[A-Za-z0-9][A-Za-z0-9_\-]*",
    identity=r"[A-Za-z0-9][A-Za-z0-9_\-]*",


def one_of(names):
    """Wildcard regex matching exactly these names (nothing when empty)."""
    return "|".join(re.escape(n) for n in names) if names else "(?!x)x"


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


# ----------------------------------------------------------------------------- identities
ATLAS_EXPRESSIONS = model_expression_names(config)
IDENTITY_TABLE = identity_table(config)
IDENTITIES = [row["identity"] for row in IDENTITY_TABLE]
IDENTITY = {row["identity"]: row for row in IDENTITY_TABLE}
#: The simulated identities (scans.source holds "demo"): their scans are made by simulate_scans.
SIMULATED_IDENTITIES = [row["identity"] for row in IDENTITY_TABLE if row["simulated"]]
SIMULATED = bool(SIMULATED_IDENTITIES)
POSED = posed_expressions(config) if SIMULATED else {}
SCAN_SOURCES = scan_sources(config)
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
GRAFTED_IDENTITIES = [row["identity"] for row in IDENTITY_TABLE if not row["expressions"]]
MAP_NAMES = list(layout.MAP_NAMES)
VARIANTS = list(config["render_shards"]["variants"])
SHOWCASE_IDENTITY, SHOWCASE_POSED = showcase_settings(config, EXPRESSION_IDENTITIES)


def scan_dir(wildcards):
    """The folder of one scan of the library (a simulated one's, once simulate_scans ran)."""
    return os.path.join(
        IDENTITY[wildcards.identity]["root"], wildcards.identity, wildcards.expression
    )


# ----------------------------------------------------------------------------- paths
def per_tile(pattern):
    """``pattern`` expanded over the skin tiles (other braces kept for Snakemake)."""
    return [pattern.replace(layout.TILE, str(tile)) for tile in TILES]


def baked(kind, scan=layout.SCAN, clean=False):
    """The baked (or, with ``clean``, cleaned) ``kind`` files of the job's scan, one per skin
    tile: a texture (stages.layout.TEXTURE_KINDS) or a mask baked with it (coverage, edit)."""
    identity = layout.IDENTITY
    if kind in layout.TEXTURE_KINDS:
        return per_tile(layout.texture(identity, scan, kind, layout.TILE, clean=clean))
    return per_tile(layout.baked_mask(identity, scan, kind, layout.TILE))


class PerTile:
    """A job's files, one per skin tile, from one path function ``path(wildcards, tile)``.

    ``input`` (an input function: the files in tile order) and ``params`` (a params function:
    ``{tile: file}``) name the same files, for a script that takes them by tile.
    """

    def __init__(self, path):
        self.path = path

    def input(self, wildcards):
        return [self.path(wildcards, tile) for tile in TILES]

    def params(self, wildcards):
        return {tile: self.path(wildcards, tile) for tile in TILES}


def clean_neutral_files(identity, kind):
    """The identity's clean neutral textures (rule repair_neutral), one per skin tile."""
    return [layout.clean_neutral(identity, kind, tile) for tile in TILES]


#: The identity's clean neutral textures, as input and by tile as params.
CLEAN_NEUTRAL = {
    kind: PerTile(
        lambda wildcards, tile, kind=kind: layout.clean_neutral(wildcards.identity, kind, tile)
    )
    for kind in layout.TEXTURE_KINDS
}


def wrinkle_maps(identity):
    """Every wrinkle map of an identity (stages.layout.wrinkle_maps over the skin tiles)."""
    return layout.wrinkle_maps(identity, TILES)
