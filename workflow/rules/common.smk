# Config validation, helpers and wildcard constraints shared by every rule file.
import os
import sys

from snakemake.utils import validate

sys.path.insert(0, workflow.basedir)

from stages.config import (  # noqa: E402
    check_config,
    identity_table,
    model_expression_names,
    posed_expressions,
)

validate(config, schema="../schemas/config.schema.yaml", set_default=True)
check_config(config)

STAGES = os.path.join(workflow.basedir, "stages")


wildcard_constraints:
    expression=r"[A-Za-z0-9][A-Za-z0-9_\-]*",
    identity=r"[A-Za-z0-9][A-Za-z0-9_\-]*",


def stage_modules(*names):
    """Source files of the stage modules a rule runs (editing one reruns its jobs)."""
    files = [os.path.join(STAGES, f) for f in ("__init__.py", "errors.py", "io.py", "logs.py")]
    for name in names:
        path = os.path.join(STAGES, *name.split("."))
        if os.path.isdir(path):
            files.extend(sorted(os.path.join(path, f) for f in os.listdir(path) if f.endswith(".py")))
        else:
            files.append(f"{path}.py")
    return files


def model_inputs():
    """Upstream model files that the face model is built from (none for the demo)."""
    model = config["model"]
    if model["source"] == "ict":
        root = os.path.join(model["path"], "FaceXModel")
        return [os.path.join(root, "generic_neutral_mesh.obj"), os.path.join(root, "vertex_indices.json")]
    return []


ATLAS_EXPRESSIONS = model_expression_names(config)


def atlas_outputs():
    return expand("results/atlas/{expression}/preview.png", expression=ATLAS_EXPRESSIONS)


# ----------------------------------------------------------------------------- identities
IDENTITY_TABLE = identity_table(config)
IDENTITIES = [row["identity"] for row in IDENTITY_TABLE]
IDENTITY = {row["identity"]: row for row in IDENTITY_TABLE}
SIMULATED = config["scans"]["source"] == "demo"
POSED = posed_expressions(config) if SIMULATED else {}


def identity_index(wildcards):
    """Index of the identity in the identity table (seeds its random draws)."""
    return IDENTITY[wildcards.identity]["index"]


def identity_posed(wildcards):
    """{posed expression: {shape: weight}} of a simulated identity ({} if neutral-only)."""
    return {name: POSED[name] for name in IDENTITY[wildcards.identity]["expressions"]}


def scan_outputs():
    if not SIMULATED:
        return []
    return expand("results/scans/{identity}", identity=IDENTITIES)


def all_outputs():
    return [
        "results/model/face_model.npz",
        "results/atlas/stats.csv",
        *atlas_outputs(),
        *scan_outputs(),
    ]
