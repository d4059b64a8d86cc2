# Mesh-tension driven expression wrinkles: the DAG. Wiring only; all logic lives in stages/.
import sys

from snakemake.utils import min_version

sys.path.insert(0, workflow.basedir)

from stages.config import check_config_file  # noqa: E402

min_version("9.0")

# The workflow's own config file, named if its top level is not a mapping (Snakemake reads the
# --configfile files before this line and reports those itself).
check_config_file("config/config.yaml")


configfile: "config/config.yaml"


scattergather:
    render=config.get("render_shards", {}).get("count", 2),


include: "workflow/rules/common.smk"
include: "workflow/rules/resources.smk"
include: "workflow/rules/heal.smk"
include: "workflow/rules/facemodel.smk"
include: "workflow/rules/atlas.smk"
include: "workflow/rules/simulate.smk"
include: "workflow/rules/register.smk"
include: "workflow/rules/clean.smk"
include: "workflow/rules/wrinkles.smk"
include: "workflow/rules/pool.smk"
include: "workflow/rules/render.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/fidelity.smk"
include: "workflow/rules/inputs/all.smk"


rule all:
    """Every product of the configured run: model, atlas, scans, registrations, cleaned textures, wrinkle maps, renders, evaluation and report."""
    default_target: True
    input:
        all_outputs(),
