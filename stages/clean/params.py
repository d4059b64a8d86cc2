"""Parameters of the texture cleanup (fine mask and blending).

=====================  =========  =========================================================
name                   default    meaning
=====================  =========  =========================================================
history                1          MOG2 history. With the background applied once at learning
                                  rate 1 the model is exactly the clean neutral texture.
var_threshold          16.0       MOG2 squared Mahalanobis threshold. A texel is foreground
                                  when its squared distance (summed over channels, in 0-255
                                  levels) exceeds ``var_threshold * 15`` (15 = OpenCV's
                                  initial variance): 16 flags a change of ~15.5 levels in one
                                  channel, ~9 levels in all three.
detect_shadows         False      MOG2 shadow detection (off: a darker texel is a change).
displacement_scale     None       Model units spanned by the 255 levels the displacement is
                                  mapped to. ``None``: the robust range (0.5-99.5th
                                  percentile) of each tile's clean displacement.
open_kernel            1          Side (texels, odd) of the elliptic opening that removes
                                  isolated noise. 1 = off. >= 3 also erases structures thinner
                                  than the kernel (1-texel hair strands at <= 1024 px).
close_kernel           3          Side (texels, odd) of the elliptic closing that fills small
                                  gaps inside artefacts. 1 = off.
min_component_area     1          Connected components (8-connected) smaller than this many
                                  texels are dropped (after open/close). 1 = keep all.
dilation_px            0          Safety margin (texels) grown around the mask. Keep it small:
                                  every texel of margin can swallow wrinkle texels next to an
                                  artefact.
feather_px             2.0        Width (texels) of the soft blend outside every replaced
                                  region (fine mask, coverage holes) when cleaning; 0 = hard.
fill                   transfer   Expression texels under the fine mask: ``transfer`` takes the
                                  clean neutral plus the expression's change to it, inpainted
                                  from the texels around (a fold that crosses a hair strand
                                  stays whole); ``neutral`` takes the clean neutral as it is.
=====================  =========  =========================================================

The defaults suit artefacts as sharp as the simulator's (1-texel strands up to 1024 px, exact
bakes). For real, resampled bakes at 4096 px start with ``open_kernel: 3``,
``min_component_area: 16``, ``dilation_px: 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from stages.errors import InputError
from stages.schema import defaults, from_mapping

__all__ = ["CleanParams"]


def _odd_kernel(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1 or value % 2 == 0:
        raise InputError(f"clean parameter {name} must be an odd integer >= 1, got {value!r}")


#: Defaults of the ``clean.params`` config section (the schema is their one source).
_DEFAULTS = defaults("clean", "params")


@dataclass(frozen=True)
class CleanParams:
    """Fine-mask and blending parameters (see the module docstring for the table).

    Attributes
    ----------
    history : int
    var_threshold : float
    detect_shadows : bool
    displacement_scale : float or None
    open_kernel, close_kernel : int
        Odd kernel sides in texels, 1 = off.
    min_component_area : int
    dilation_px : int
    feather_px : float
    fill : {"transfer", "neutral"}
    """

    history: int = _DEFAULTS["history"]
    var_threshold: float = _DEFAULTS["var_threshold"]
    detect_shadows: bool = _DEFAULTS["detect_shadows"]
    displacement_scale: float | None = _DEFAULTS["displacement_scale"]
    open_kernel: int = _DEFAULTS["open_kernel"]
    close_kernel: int = _DEFAULTS["close_kernel"]
    min_component_area: int = _DEFAULTS["min_component_area"]
    dilation_px: int = _DEFAULTS["dilation_px"]
    feather_px: float = _DEFAULTS["feather_px"]
    fill: str = _DEFAULTS["fill"]

    def __post_init__(self):
        def integer(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise InputError(f"clean parameter {name} must be an integer >= {lo}, got {v!r}")

        def number(name, lo, strict=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < lo or (strict and v == lo):
                rel = ">" if strict else ">="
                raise InputError(f"clean parameter {name} must be a number {rel} {lo}, got {v!r}")

        integer("history", 1)
        number("var_threshold", 0.0, strict=True)
        if not isinstance(self.detect_shadows, bool):
            raise InputError(
                f"clean parameter detect_shadows must be true or false, got {self.detect_shadows!r}"
            )
        if self.displacement_scale is not None:
            number("displacement_scale", 0.0, strict=True)
        _odd_kernel("open_kernel", self.open_kernel)
        _odd_kernel("close_kernel", self.close_kernel)
        integer("min_component_area", 1)
        integer("dilation_px", 0)
        number("feather_px", 0.0)
        if self.fill not in ("transfer", "neutral"):
            raise InputError(
                f"clean parameter fill must be 'transfer' or 'neutral', got {self.fill!r}"
            )

    @classmethod
    def from_dict(cls, values=None) -> CleanParams:
        """Build from a config mapping (``None`` = defaults); unknown keys are an InputError."""
        return from_mapping(cls, values, "clean")

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
