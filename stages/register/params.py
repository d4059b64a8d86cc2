"""Registration parameters: defaults (from the config schema) and checks; cheap to import.

The workflow validates ``registration.params`` at DAG-parse time through :func:`check_params`.
"""

from __future__ import annotations

import math

from stages.errors import InputError
from stages.schema import defaults, merged

#: Registration parameters; distances are fractions of the face bounding-box diagonal. Their
#: defaults and meanings are the ``registration.params`` section of the config schema.
DEFAULT_PARAMS: dict = defaults("registration", "params")


def check_params(params: dict | None) -> dict:
    """Defaults merged with ``params``; unknown keys are an InputError naming them."""
    out = merged(DEFAULT_PARAMS, params, "registration")
    bounds = out["expression_bounds"]
    if bounds is not None:
        try:
            lo, hi = (float(b) for b in bounds)
            ok = math.isfinite(lo) and math.isfinite(hi) and lo <= hi
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(
                "registration parameter expression_bounds must be [low, high] (finite, low <= "
                f"high) or null, got {bounds!r}"
            )
    if out["expression_bake_surface"] not in ("fit", "refined"):
        raise InputError(
            "registration parameter expression_bake_surface must be 'fit' or 'refined', "
            f"got {out['expression_bake_surface']!r}"
        )
    return out
