"""``scan.json``: the optional metadata of one scan folder.

A scanning lab's delivery states its units, axes and colour spaces; a folder without
``scan.json`` takes the defaults, which are what the simulated libraries write. The keys, their
values and defaults are ``workflow/schemas/scan.schema.yaml``:

``units``
    Length unit of the mesh and the landmarks (``mm``, ``cm``, ``m``, ``in``, ``model``).
    Registration estimates the scale itself, so a declared unit is a check: after the rigid
    alignment the scan's face must measure half to twice the model's face in that unit
    (:meth:`ScanMetadata.check_scale`). Not declared (``null``): not checked.
``up``, ``forward``
    The scan's axes; the scan is turned into the model's frame (+y up, +z forward) when read.
``albedo.colour_space``
    ``auto`` (8- and 16-bit images are sRGB, float images linear), ``srgb`` or ``linear``.
``displacement``
    ``value = (stored - midlevel) * scale`` in ``units``: ``model`` (the face model's unit),
    ``mesh`` (the mesh's unit, converted by the registration's scale) or a length unit
    (converted by the model's declared unit); ``colour_space`` ``linear`` (data) or ``srgb``.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass

import jsonschema
import numpy as np
import yaml

from stages.errors import InputError
from stages.imageio import srgb_to_linear
from stages.shipped import schema_path

#: The schema of ``scan.json``.
SCHEMA_PATH = schema_path("scan.schema.yaml")
#: The metadata file of a scan folder.
METADATA_NAME = "scan.json"
#: Metres per length unit.
UNIT_METRES = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}
#: How far a declared unit may be off the registration's scale (faces differ in size).
SCALE_TOLERANCE = 2.0

_AXES = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}


@functools.cache
def schema() -> dict:
    with open(SCHEMA_PATH) as fh:
        return yaml.safe_load(fh)


def _defaults() -> dict:
    props = schema()["properties"]
    out = {}
    for key, node in props.items():
        if "properties" in node:
            out[key] = {k: v["default"] for k, v in node["properties"].items()}
        else:
            out[key] = node["default"]
    return out


@dataclass(frozen=True)
class ScanMetadata:
    """The metadata of one scan (see the module docstring); ``path`` None: no ``scan.json``."""

    path: str | None
    units: str | None
    up: str
    forward: str
    landmark_convention: str
    albedo_colour_space: str
    displacement_units: str
    displacement_scale: float
    displacement_midlevel: float
    displacement_colour_space: str

    @property
    def named(self) -> str:
        return self.path or "the scan folder's defaults (no scan.json)"

    def rotation(self) -> np.ndarray:
        """(3, 3) proper rotation taking scan coordinates to the model's axes (+y up, +z fwd)."""
        up, fwd = np.array(_AXES[self.up]), np.array(_AXES[self.forward])
        return np.stack([np.cross(up, fwd), up, fwd])

    def decode_albedo(self, albedo: np.ndarray, display_encoded: bool) -> np.ndarray:
        """Linear albedo from the stored values (``display_encoded``: an 8/16-bit file)."""
        space = self.albedo_colour_space
        if space == "srgb" or (space == "auto" and display_encoded):
            return srgb_to_linear(albedo).astype(np.float32)
        return albedo

    def decode_displacement(self, stored: np.ndarray) -> np.ndarray:
        """``(stored - midlevel) * scale``, in :attr:`displacement_units`."""
        if self.displacement_colour_space == "srgb":
            stored = srgb_to_linear(stored)
        out = (stored - np.float32(self.displacement_midlevel)) * np.float32(
            self.displacement_scale
        )
        return out.astype(np.float32)

    def displacement_factor(self, model_units: str | None, pose_scale: float) -> float:
        """Factor from decoded displacement to model units.

        ``pose_scale`` is the registration's scale (model -> scan: ``scan = s R model + t``).
        """
        unit = self.displacement_units
        if unit == "model":
            return 1.0
        if unit == "mesh":
            return 1.0 / float(pose_scale)
        if model_units not in UNIT_METRES:
            raise InputError(
                f"displacement.units is {unit!r}, but the face model declares no length unit "
                f"({model_units!r}); use 'model' or 'mesh'",
                self.named,
            )
        return UNIT_METRES[unit] / UNIT_METRES[model_units]

    def check_scale(self, model_units: str | None, pose_scale: float) -> None:
        """Refuse a declared mesh unit that the registration's scale contradicts."""
        if self.units is None:
            return
        expected = 1.0
        if self.units != "model":
            if model_units not in UNIT_METRES:
                return  # a model without a declared unit: nothing to compare with
            expected = UNIT_METRES[model_units] / UNIT_METRES[self.units]
        ratio = float(pose_scale) / expected
        if 1 / SCALE_TOLERANCE <= ratio <= SCALE_TOLERANCE:
            return
        hint = ""
        if model_units in UNIT_METRES:  # the unit whose expected scale is nearest the measured
            guess = min(
                UNIT_METRES,
                key=lambda u: abs(np.log(pose_scale * UNIT_METRES[u] / UNIT_METRES[model_units])),
            )
            hint = f": the mesh looks like {guess!r}"
        raise InputError(
            f"units is {self.units!r}, but the registered face is {ratio:.3g}x the model's face "
            f"in that unit (expected {1 / SCALE_TOLERANCE:g}x to {SCALE_TOLERANCE:g}x){hint}; "
            "correct units, or remove it",
            self.named,
        )


def read_metadata(scan_dir) -> ScanMetadata:
    """``<scan_dir>/scan.json`` validated against its schema, or the defaults without one.

    Raises
    ------
    InputError
        Unreadable JSON, an unknown key or value (named, with the allowed ones), or ``up`` and
        ``forward`` along the same axis; naming ``scan.json``.
    """
    path = os.path.join(os.fspath(scan_dir), METADATA_NAME)
    values = _defaults()
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as fh:
                doc = json.load(fh)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read the scan metadata JSON ({exc})", path) from exc
        error = jsonschema.exceptions.best_match(
            jsonschema.Draft7Validator(schema()).iter_errors(doc)
        )
        if error is not None:
            where = ".".join(str(p) for p in error.absolute_path) or "the top level"
            raise InputError(f"scan metadata {where}: {error.message}", path)
        for key, value in doc.items():
            values[key] = {**values[key], **value} if isinstance(value, dict) else value
    else:
        path = None
    if np.abs(np.cross(_AXES[values["up"]], _AXES[values["forward"]])).sum() == 0:
        raise InputError(
            f"scan metadata: up {values['up']} and forward {values['forward']} lie on one axis",
            path or os.fspath(scan_dir),
        )
    d = values["displacement"]
    return ScanMetadata(
        path=path,
        units=values["units"],
        up=values["up"],
        forward=values["forward"],
        landmark_convention=values["landmarks"]["convention"],
        albedo_colour_space=values["albedo"]["colour_space"],
        displacement_units=d["units"],
        displacement_scale=float(d["scale"]),
        displacement_midlevel=float(d["midlevel"]),
        displacement_colour_space=d["colour_space"],
    )
