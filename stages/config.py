"""Config checks beyond the JSON schema.

The schema (``workflow/schemas/config.schema.yaml``) fixes types, ranges and defaults; this
module turns a failed schema validation into one line naming the key (:func:`schema_error`) and
checks what a schema cannot (finite numbers, that a model folder exists, that names are known,
the stages' own parameter checks). Every error is one :class:`~stages.errors.InputError` line
that names the config key (and the file, where there is one). The questions the DAG asks at
dry-run time are :mod:`stages.plan`'s; the rules import them from here as well.
"""

from __future__ import annotations

import json
import math
import os
import re

import yaml
from jsonschema.exceptions import ValidationError, best_match

from stages.clean.params import CleanParams
from stages.errors import InputError
from stages.library import IDENTITY_NAME, library_rows
from stages.plan import (
    SIMULATED_ROOT,
    SKIN_TILES,
    available_expressions,
    coarse_user_masks,
    ict_index_path,
    identity_table,
    model_expression_names,
    posed_expressions,
    scan_sources,
    showcase_settings,
    skin_tiles,
)
from stages.register.gate import check_gate, check_on_fail
from stages.register.params import check_params
from stages.render.config import resolve_config, with_overrides

#: Names of :mod:`stages.plan` and :mod:`stages.library` that the rules and tests import from
#: here.
__all__ = [
    "IDENTITY_NAME",
    "SIMULATED_ROOT",
    "SKIN_TILES",
    "available_expressions",
    "check_config",
    "check_config_file",
    "check_finite",
    "coarse_user_masks",
    "config_key",
    "ict_index_path",
    "identity_table",
    "library_rows",
    "model_expression_names",
    "posed_expressions",
    "scan_sources",
    "schema_error",
    "showcase_settings",
    "skin_tiles",
]


def config_key(path) -> str:
    """Dotted name of a config key from its path of keys and list indices.

    ``("render", "camera", "distance", 1)`` is ``render.camera.distance[1]``.
    """
    out = ""
    for part in path:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 4] + " ..."


def schema_error(exc: BaseException) -> BaseException:
    """One-line :class:`InputError` naming the config key, from a failed schema validation.

    ``exc`` is a jsonschema ``ValidationError`` or the error that wraps it (as raised by
    ``snakemake.utils.validate``). An unknown key lists the known keys of its section. An
    error that carries no schema validation error is returned as it is.
    """
    error, seen = exc, set()
    while error is not None and not isinstance(error, ValidationError) and id(error) not in seen:
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    if not isinstance(error, ValidationError):
        return exc
    error = best_match([error])  # the branch of an anyOf that fits the value's type
    path = list(error.absolute_path)
    if (
        error.validator == "additionalProperties"
        and error.validator_value is False
        and isinstance(error.instance, dict)
    ):
        known = list(error.schema.get("properties", {}))
        patterns = list(error.schema.get("patternProperties", {}))
        extra = [
            k
            for k in error.instance
            if k not in known and not any(re.search(p, str(k)) for p in patterns)
        ]
        if extra:
            more = f" (and {', '.join(map(repr, extra[1:]))})" if extra[1:] else ""
            return InputError(
                f"config {config_key([*path, extra[0]])}: unknown key{more}; known: "
                + ", ".join(known)
            )
    where = config_key(path) or "(top level)"
    return InputError(f"config {where}: {_one_line(error.message)}")


def check_finite(config, path=()) -> None:
    """Every number in the config is finite: NaN or infinity anywhere is an :class:`InputError`
    naming its key (JSON-schema bounds let NaN through: every comparison with it is false)."""
    if isinstance(config, dict):
        for key, value in config.items():
            check_finite(value, (*path, key))
    elif isinstance(config, (list, tuple)):
        for i, value in enumerate(config):
            check_finite(value, (*path, i))
    elif isinstance(config, float) and not math.isfinite(config):
        raise InputError(f"config {config_key(path)}: {config} is not a finite number")


def check_config_file(path) -> None:
    """A config file that exists is a mapping of keys at its top level (else an
    :class:`InputError` naming the file). A missing file is left to Snakemake."""
    if not os.path.exists(path):
        return
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        try:
            data = json.loads(text)  # as Snakemake reads it: JSON first, then YAML
        except ValueError:
            data = yaml.load(text, Loader=yaml.FullLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or exc
        raise InputError(
            f"config file is not valid YAML: {_one_line(problem, 200)}",
            path,
            None if mark is None else mark.line + 1,
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read config file ({_one_line(exc, 200)})", path) from None
    if not isinstance(data, dict):
        found = "nothing" if data is None else f"a {type(data).__name__}"
        raise InputError(
            f"config file must hold a mapping of keys at its top level, found {found}", path
        )


def check_config(config: dict) -> None:
    """Checks the schema cannot make; raises :class:`InputError` with one clear message.

    Runs after the schema validation (which fills in the defaults).
    """
    check_finite(config)
    model_expression_names(config)
    if "demo" in scan_sources(config):
        posed_expressions(config)
    # the stages' own checks, their messages prefixed with the section (a ValueError or
    # TypeError of a value the schema let through is a config error as well)
    try:
        check_params(config["registration"]["params"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"config registration.params: {exc}") from None
    check_gate(config["registration"].get("gate"))
    check_on_fail(config["registration"].get("on_fail"))
    try:
        CleanParams.from_dict(config["clean"]["params"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"config clean.params: {exc}") from None
    coarse_user_masks(config)
    if config["render_shards"]["enabled"]:
        try:
            resolve_config(config["render"])
        except (TypeError, ValueError) as exc:
            raise InputError(f"config render: {exc}") from None
        for name, overrides in config.get("fidelity", {}).get("framings", {}).items():
            try:
                resolve_config(with_overrides(config["render"], overrides))
            except (TypeError, ValueError) as exc:
                raise InputError(f"config fidelity.framings.{name}: {exc}") from None
