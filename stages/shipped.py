"""The data that ships inside the package: the config and scan schemas and ``resources/``.

The files live at the top of the checkout (``workflow/schemas/``, ``resources/``), where the
workflow and a reader find them; ``stages/_data/`` links to both, so a built wheel carries
them as package data and an installed package reads them without the checkout. Every stage
reads them through :func:`schema_path` and :func:`resource_path` (``importlib.resources``).
"""

from __future__ import annotations

import os
from importlib.resources import files


def _data(*parts: str) -> str:
    path = files("stages").joinpath("_data", *parts)
    return os.fspath(path)  # a filesystem package: the wheel installs as plain files


def schema_path(name: str) -> str:
    """A schema shipped with the package: ``"config.schema.yaml"`` or ``"scan.schema.yaml"``."""
    return _data("schemas", name)


def resource_path(*parts: str) -> str:
    """A file or folder of ``resources/``, e.g. ``resource_path("eval", "pexels_winks.csv")``."""
    return _data("resources", *parts)
