# Helpers of workflow/rules/evaluate.smk: which shards train and test, which test sets and
# models run here (and why the others do not), the report's preview figures.
import importlib.util

from stages.evaluate.evaluate import ANALOG_DIR, dlib_available, plan_test_sets
from stages.evaluate.renders import split_shards

EVAL = config["evaluate"]


def _evaluation_plan():
    """(enabled, reason, train items, test items): evaluation needs renders, shards and torch."""
    items = gather.render("{scatteritem}")
    if not EVAL["enabled"]:
        return False, "evaluate.enabled is false", [], []
    if not (config["render_shards"]["enabled"] and EXPRESSION_IDENTITIES):
        return False, "no render shards (render_shards.enabled, expression identities)", [], []
    if len(items) <= EVAL["test_shards"]:
        return False, f"{len(items)} render shard(s), need test_shards + 1", [], []
    if importlib.util.find_spec("torch") is None:
        return False, "torch is not installed (pip install -e '.[eval]')", [], []
    train, test = split_shards(items, EVAL["test_shards"])
    return True, "", train, test


EVAL_ENABLED, EVAL_SKIP, TRAIN_ITEMS, TEST_ITEMS = _evaluation_plan()
if not EVAL_ENABLED:
    print(f"evaluation skipped: {EVAL_SKIP}", file=sys.stderr)
#: The real-analog set renders the simulated identities with expression scans (their truth).
ANALOG_IDENTITIES = [i for i in EXPRESSION_IDENTITIES if IDENTITY[i]["simulated"]]
TEST_SETS, SKIPPED_SETS = plan_test_sets(
    EVAL["sets"], VARIANTS, TEST_ITEMS, bool(ANALOG_IDENTITIES)
)
#: The test set of the report's headline CED: the real-analog set, else the first one.
HEADLINE_SET = "real_analog" if "real_analog" in TEST_SETS else next(iter(TEST_SETS), None)
EVAL_MODELS = list(VARIANTS)
if EVAL["baselines"]["dlib"]:
    _dlib_reason = dlib_available()
    if _dlib_reason is None:
        EVAL_MODELS.append("dlib")
    else:
        SKIPPED_SETS["dlib baseline"] = _dlib_reason


def train_shards(wildcards):
    """The variant's training shards."""
    return [layout.render_shard(wildcards.variant, item) for item in TRAIN_ITEMS]


def test_set_inputs(wildcards):
    """Every test set's files: held-out shard folders and the configured external folders."""
    files = []
    for spec in TEST_SETS.values():
        files += spec.get("folders", [])
        if spec.get("path"):
            files.append(spec["path"])
    return sorted(set(files))


def model_checkpoint(wildcards):
    """A trained model's checkpoint (none for a baseline)."""
    if wildcards.model in VARIANTS:
        return layout.landmark_model(wildcards.model)
    return []


def report_previews():
    """Preview images of the earlier stages, by figure: (paths, labels)."""
    grafted = [i for i in IDENTITIES if i not in EXPRESSION_IDENTITIES]
    sheets = [v for v in ("base", "full") if v in VARIANTS]
    return {
        "atlas": (atlas_outputs(), ATLAS_EXPRESSIONS),
        "wrinkles": (
            [layout.wrinkle_file(i, "preview.png") for i in EXPRESSION_IDENTITIES],
            EXPRESSION_IDENTITIES,
        ),
        "graft": ([layout.wrinkle_file(i, "preview.png") for i in grafted], grafted),
        "renders": (
            [layout.render_shard(v, TEST_ITEMS[0]) for v in sheets] if TEST_ITEMS else [],
            [f"{v} ({TEST_ITEMS[0]})" for v in sheets] if TEST_ITEMS else [],
        ),
    }


REPORT_PREVIEWS = report_previews()


def evaluation_outputs():
    """The evaluation's tables and the report's figures, when the evaluation runs."""
    if not EVAL_ENABLED:
        return []
    return [
        *normals_outputs(),
        layout.evaluation("summary.md"),
        *[layout.evaluation(f"{s}.csv") for s in TEST_SETS],
        *[layout.report(f"{figure}.png") for figure in REPORT_PREVIEWS],
    ]


# The normals experiment (evaluate.normals): the sets that hold true normals (the held-out
# render shards of every variant, the real-analog renders), and its outputs.
NORMALS = EVAL["normals"]
NORMALS_ENABLED = bool(EVAL_ENABLED and NORMALS["enabled"])
NORMAL_SETS = {
    name: (spec["folders"] if spec["kind"] == "renders" else [spec["path"]])
    for name, spec in TEST_SETS.items()
    if spec["kind"] == "renders" or name == "real_analog"
}
NORMALS_FIGURE_SET = (
    "real_analog" if "real_analog" in NORMAL_SETS else next(iter(NORMAL_SETS), None)
)


def normal_set_inputs(wildcards):
    """Every folder of the sets with true normals."""
    return sorted({f for folders in NORMAL_SETS.values() for f in folders})


def normals_outputs():
    """The normals report, when enabled; it compares variants with base and shows full."""
    if not NORMALS_ENABLED or not NORMAL_SETS:
        return []
    if not {"base", "full"} <= set(VARIANTS):
        print("normals experiment skipped: it needs the base and full variants", file=sys.stderr)
        return []
    return [layout.evaluation("normals.html"), layout.report("normals.png")]
