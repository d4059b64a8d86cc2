"""Config checks beyond the JSON schema, and names the DAG needs at dry-run time.

The schema (``workflow/schemas/config.schema.yaml``) fixes types, ranges and defaults; this
module checks what a schema cannot (that a model folder exists, that names are known) and
answers questions the DAG must settle before any job runs, reading only small files.
"""

from __future__ import annotations

import json
import os

from stages.errors import InputError


def ict_index_path(model_cfg: dict) -> str:
    return os.path.join(model_cfg["path"], "FaceXModel", "vertex_indices.json")


def available_expressions(config: dict) -> list:
    """Expression names the configured model provides (no model build needed)."""
    model = config["model"]
    if model["source"] == "demo":
        from stages.facemodel.demo import EXPRESSION_NAMES

        return list(EXPRESSION_NAMES)
    path = ict_index_path(model)
    if not os.path.exists(path):
        raise InputError(
            "ICT-FaceKit model not found (model.path must be the folder holding FaceXModel/)",
            model["path"],
        )
    try:
        with open(path) as fh:
            return list(json.load(fh)["expressions"])
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"cannot read the expression list ({exc})", path) from exc


def model_expression_names(config: dict) -> list:
    """The expression shapes the face model is built with: ``model.expressions`` or all."""
    available = available_expressions(config)
    wanted = list(config["model"].get("expressions") or [])
    if not wanted:
        return available
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise InputError(
            f"config model.expressions: unknown expression(s) {unknown}; "
            f"the {config['model']['source']} model has: {', '.join(available)}"
        )
    if len(set(wanted)) != len(wanted):
        raise InputError(f"config model.expressions lists a name twice: {wanted}")
    return wanted


def check_config(config: dict) -> None:
    """Checks the schema cannot make; raises :class:`InputError` with one clear message."""
    model_expression_names(config)
