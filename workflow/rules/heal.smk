# Healing when the workflow loads (stages.heal): outputs of earlier runs that changed since
# their job recorded them (a truncated map, a cut render) are removed, one line each, so that
# their rules run again; temporaries that killed runs left are removed too. Only a run that
# executes jobs heals: a dry run (-n) says what a run would do, and the commands that only read
# the workflow or print its plan (--dag, --summary, --report, --lint, --list-*, ...) change
# nothing and say nothing.
import sys

from snakemake.cli import get_argument_parser
from snakemake.logging import logger

from stages.heal import heal_workflow  # noqa: E402

#: Snakemake's command-line options (their argparse names) under which a load only reads the
#: workflow or prints its plan: the DAG graphs, summaries, the report, lints, listings,
#: compilation, unit tests, containerize, archive, the cleanup and unlock commands, --touch.
READ_ONLY_OPTIONS = (
    "dag",
    "rulegraph",
    "filegraph",
    "d3dag",
    "summary",
    "detailed_summary",
    "report",
    "lint",
    "list_rules",
    "list_target_rules",
    "list_changes",
    "list_input_changes",
    "list_params_changes",
    "list_untracked",
    "list_conda_envs",
    "print_compilation",
    "containerize",
    "generate_unit_tests",
    "unlock",
    "cleanup_metadata",
    "cleanup_shadow",
    "conda_create_envs_only",
    "conda_cleanup_envs",
    "container_cleanup_images",
    "archive",
    "delete_all_output",
    "delete_temp_output",
    "touch",
)


def heal_mode(argv):
    """How this load heals: ``"act"``, ``"dry-run"`` (say what a run would do) or ``None``.

    Snakemake reads the Snakefile before it knows what the command does with it, and names
    only a dry run to it (``workflow.output_settings.dryrun``); the other commands are read
    from the command line ``argv`` with Snakemake's own parser. A load that is not Snakemake's
    main process, or whose command line cannot be read (an API call), never heals.
    """
    if not workflow.is_main_process:
        return None
    if workflow.output_settings.dryrun:
        return "dry-run"
    try:
        options, _ = get_argument_parser().parse_known_args(argv)
    except SystemExit:
        return None
    if options.report and getattr(options, "report_after_run", False):
        return "act"  # --report-after-run: the run executes first
    if options.dryrun or any(getattr(options, name, None) for name in READ_ONLY_OPTIONS):
        return "dry-run" if options.dryrun else None
    return "act"


HEAL_MODE = heal_mode(sys.argv[1:])
HEALED = []
if HEAL_MODE is not None:
    _lines, HEALED = heal_workflow(HEAL_MODE == "dry-run", workflow.snakemake_tmp_dir)
    for _line in _lines:
        logger.warning(f"heal: {_line}")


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
