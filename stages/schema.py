"""The config schema as the one source of parameter defaults.

``workflow/schemas/config.schema.yaml`` gives every config key its type, range, default and
description. The stages' parameter classes take their defaults from it (:func:`defaults`), so
a default is written once, and turn a config mapping into parameters through one helper
(:func:`from_mapping`).
"""

from __future__ import annotations

import copy
import dataclasses
import functools

import yaml

from stages.errors import InputError
from stages.shipped import schema_path

#: The workflow's config schema (JSON Schema in YAML), shipped with the package.
SCHEMA_PATH = schema_path("config.schema.yaml")


@functools.cache
def _schema() -> dict:
    with open(SCHEMA_PATH) as fh:
        return yaml.safe_load(fh)


def section(*keys: str) -> dict:
    """The schema of a config section, e.g. ``section("registration", "params")``."""
    node = _schema()
    for key in keys:
        try:
            node = node["properties"][key]
        except KeyError:
            raise KeyError(f"the config schema has no section {'.'.join(keys)}") from None
    return node


def _default(node: dict, where: str):
    props = node.get("properties", {})
    # a section whose keys have no defaults of their own takes its own default (render.tension:
    # empty, which means the tension section's values)
    own = "default" in node and not any("default" in v or "properties" in v for v in props.values())
    if props and not own:  # a nested section: the defaults of its keys
        return {k: _default(v, f"{where}.{k}") for k, v in props.items()}
    if "default" not in node:
        raise KeyError(f"config schema: no default for {where}")
    return copy.deepcopy(node["default"])


def defaults(*keys: str) -> dict:
    """``{name: default}`` of every key of a config section, nested sections as dicts.

    A fresh copy each call.
    """
    return _default(section(*keys), ".".join(keys))


def merged(defaults_: dict, values, what: str) -> dict:
    """``defaults_`` updated by the config mapping ``values`` (``None``: the defaults).

    Unknown keys are an :class:`~stages.errors.InputError` naming them and the known ones.
    """
    values = dict(values or {})
    unknown = sorted(set(values) - set(defaults_))
    if unknown:
        raise InputError(
            f"unknown {what} parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(defaults_))}"
        )
    return {**copy.deepcopy(defaults_), **values}


def from_mapping(cls, values, what: str):
    """A parameters dataclass from a config mapping (``None``: the defaults).

    Unknown keys are an :class:`~stages.errors.InputError` naming them and the known ones;
    the class checks the values.
    """
    if isinstance(values, cls):
        return values
    values = dict(values or {})
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise InputError(
            f"unknown {what} parameter(s) {', '.join(unknown)}; known: {', '.join(known)}"
        )
    return cls(**values)
