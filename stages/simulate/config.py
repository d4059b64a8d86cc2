"""Simulator configuration: the identity table, config validation, seeding.

Every random draw of the simulator comes from :func:`rng`, seeded by the config seed, the
simulator's stage id, the identity index and a fixed purpose key, so that an identity's files do
not depend on how many identities are simulated, in which order, or on how many cores.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from stages.errors import InputError
from stages.facemodel.expressions import DEFAULT_POSED_EXPRESSIONS

#: Stage id mixed into every seed (stable across Python versions: a CRC of the stage name).
STAGE_ID = zlib.crc32(b"simulate")

#: Scan folder of the neutral expression (reserved: no posed expression may use it).
NEUTRAL = "neutral"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]*$")


@dataclass(frozen=True)
class ScanCapture:
    """How the simulated scanner delivers each scan (the ``scans`` settings of one library).

    Attributes
    ----------
    scan_texel_ratio : float
        Texel density of the scan atlas relative to the model UV, on the skin tile where the
        scan atlas is coarsest (see :func:`stages.simulate.capture.scan_texture_size`).
    mesh_format : ``"obj"`` or ``"ply"``
    write_landmarks : bool
        Write the noisy ``landmarks.json`` beside each scan.
    subdivisions : int
        1-to-4 splits of the skin surface for the scan topology.
    """

    scan_texel_ratio: float = 1.5
    mesh_format: str = "obj"
    write_landmarks: bool = True
    subdivisions: int = 1


def rng(seed: int, identity_index: int, *purpose: int) -> np.random.Generator:
    """Generator for one purpose of one identity.

    Parameters
    ----------
    seed : int
        Config seed.
    identity_index : int
        Index of the identity in the identity table.
    purpose : int
        Fixed keys (e.g. a purpose code, a tile, a scan index) so independent draws never share
        a stream and adding a draw elsewhere never shifts this one.
    """
    return np.random.default_rng([int(seed), STAGE_ID, int(identity_index), *map(int, purpose)])


def identity_table(
    n_identities: int, n_with_expressions: int, expressions: Iterable[str] | None = None
) -> list[tuple[str, bool]]:
    """Names of the simulated identities and whether each has posed expressions.

    The first ``n_with_expressions`` identities (``id000``, ``id001``, ...) get the posed
    expressions, the rest are neutral-only. With an empty ``expressions`` list nobody does.

    Returns
    -------
    list of (name, has_expressions)
    """
    n_identities = int(n_identities)
    n_with_expressions = int(n_with_expressions)
    if n_identities < 0 or n_with_expressions < 0:
        raise InputError("identity counts must not be negative")
    if n_with_expressions > n_identities:
        raise InputError(
            f"n_with_expressions ({n_with_expressions}) is larger than n_identities "
            f"({n_identities})"
        )
    has_any = expressions is None or len(list(expressions)) > 0
    width = max(3, len(str(max(n_identities - 1, 0))))
    return [(f"id{i:0{width}d}", has_any and i < n_with_expressions) for i in range(n_identities)]


def check_sim_config(
    model_or_shapes,
    *,
    expressions: Sequence[str] | Mapping[str, Mapping[str, float]] = (),
    n_identities: int = 1,
    n_with_expressions: int = 0,
    texture_size: int = 1024,
    posed: Mapping[str, Mapping[str, float]] | None = None,
    mesh_format: str = "obj",
) -> dict[str, dict[str, float]]:
    """Validate a simulator config and resolve the posed expressions.

    Parameters
    ----------
    model_or_shapes : FaceModel or sequence of str
        The face model (or its expression shape names) the expressions must use.
    expressions : sequence of str or mapping
        Posed expression names (looked up in ``posed``) or an explicit
        ``{name: {shape: weight}}`` mapping.
    n_identities, n_with_expressions : int
        Identity counts; ``n_with_expressions <= n_identities``.
    texture_size : int
        Texels per tile edge; a power of two, at least 64.
    posed : mapping, optional
        Known posed expressions; :data:`DEFAULT_POSED_EXPRESSIONS` by default.
    mesh_format : ``"obj"`` or ``"ply"``

    Returns
    -------
    dict of str -> dict of str -> float
        The resolved ``{posed name: {shape: weight}}``, in the given order.

    Raises
    ------
    InputError
        One clear message naming the first problem found.
    """
    shapes = list(getattr(model_or_shapes, "expression_names", model_or_shapes))
    posed = DEFAULT_POSED_EXPRESSIONS if posed is None else posed
    size = texture_size
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)):
        raise InputError(f"texture_size must be an integer power of two, got {size!r}")
    if size < 64 or size & (size - 1):
        raise InputError(f"texture_size must be a power of two >= 64, got {size}")
    if mesh_format not in ("obj", "ply"):
        raise InputError(f"mesh_format must be 'obj' or 'ply', got {mesh_format!r}")
    identity_table(n_identities, n_with_expressions)  # counts
    resolved = _resolve_expressions(expressions, posed)
    for name, weights in resolved.items():
        _check_expression(name, weights, shapes)
    return resolved


def _resolve_expressions(expressions, posed) -> dict[str, dict[str, float]]:
    """``{name: {shape: weight}}`` copies of explicit expressions or of named posed ones."""
    if isinstance(expressions, Mapping):
        return {str(k): dict(v) for k, v in expressions.items()}
    if isinstance(expressions, str):
        expressions = [expressions]
    resolved = {}
    for name in expressions:
        if name not in posed:
            raise InputError(
                f"unknown posed expression {name!r}; known: " + ", ".join(sorted(posed))
            )
        resolved[str(name)] = dict(posed[name])
    return resolved


def _check_expression(name: str, weights: dict, shapes: list) -> None:
    """Check one resolved expression's name and shapes; its weights become floats in place."""
    if name == NEUTRAL or not _NAME_RE.match(name):
        raise InputError(
            f"posed expression name {name!r} is not allowed (reserved or not a plain "
            "folder name: letters, digits, '_' and '-')"
        )
    if not weights:
        raise InputError(f"posed expression {name!r} has no shape weights")
    for shape, w in weights.items():
        if shape not in shapes:
            raise InputError(
                f"posed expression {name!r} uses unknown shape {shape!r}; the model has: "
                + ", ".join(shapes)
            )
        try:
            weights[shape] = float(w)
        except (TypeError, ValueError):
            weights[shape] = float("nan")
        if not np.isfinite(weights[shape]):
            raise InputError(
                f"posed expression {name!r}: weight of {shape!r} is not a finite number"
            )
