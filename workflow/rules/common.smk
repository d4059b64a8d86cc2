# Config validation, helpers and wildcard constraints shared by every rule file.
import os
import sys

from snakemake.utils import validate

sys.path.insert(0, workflow.basedir)

from stages.config import check_config, model_expression_names  # noqa: E402

validate(config, schema="../schemas/config.schema.yaml", set_default=True)
check_config(config)

STAGES = os.path.join(workflow.basedir, "stages")


wildcard_constraints:
    expression=r"[A-Za-z0-9_]+",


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


def all_outputs():
    return ["results/model/face_model.npz", "results/atlas/stats.csv", *atlas_outputs()]
