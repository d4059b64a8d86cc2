"""The simulator's truth for any expression of a simulated identity, without making a scan.

The scan library holds the true textures of the expressions it scanned. Any other mix of the
model's shapes (a novel expression no scan holds) has a truth too: the same identity's skin
with the furrows that the true tension of that expression mesh makes
(:mod:`stages.simulate.wrinkles`). :func:`expression_truth` computes it in memory, with the same
random draws as :func:`~stages.simulate.simulate_identity`, so for a scanned expression it
gives that scan's ``truth/`` textures exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import check_sim_config
from .tiles import identity_skin
from .wrinkles import expression_textures, tile_wrinkles, vertex_fields

__all__ = ["ExpressionTruth", "IdentityTruth", "expression_truth"]


@dataclass
class ExpressionTruth:
    """One expression of one simulated identity, as the simulator knows it.

    Attributes
    ----------
    vertices, neutral_vertices : (V, 3) float64
        The true expression mesh and the identity's true neutral (model topology).
    tension : (V,) float64
        True raw tension of the expression against the neutral (+ compression).
    albedo, displacement : dict of int -> array
        Per skin tile, the true (S, S, 3) linear albedo and (S, S) displacement (cm).
    neutral_albedo, neutral_displacement : dict of int -> array
        The identity's true clean neutral, per tile.
    """

    vertices: np.ndarray
    neutral_vertices: np.ndarray
    tension: np.ndarray
    albedo: dict
    displacement: dict
    neutral_albedo: dict
    neutral_displacement: dict


class IdentityTruth:
    """The simulator's state of one identity, from which any expression's truth is made.

    Parameters
    ----------
    model : FaceModel
        The model the library was simulated from.
    seed, identity_index : int
        The library's seed and the identity's index (:func:`~stages.simulate.identity_table`).
    texture_size : int
        The library's model-UV texture size.
    """

    def __init__(self, model, *, seed: int, identity_index: int, texture_size: int):
        check_sim_config(model, texture_size=texture_size)
        self.model = model
        self.skin = identity_skin(
            model,
            "",
            None,
            seed=int(seed),
            index=int(identity_index),
            expressions={},
            size=int(texture_size),
            progress=lambda *_: None,
        )

    def expression(self, weights: dict) -> ExpressionTruth:
        """The true mesh and textures of expression ``weights`` (any mix of the model's shapes,
        checked as the simulator checks posed expressions)."""
        model, skin = self.model, self.skin
        checked = check_sim_config(
            model, expressions={"expression": dict(weights)}, texture_size=skin.size
        )
        weights = checked["expression"]
        verts = model.vertices(identity=skin.person.coefficients, expression=weights or None)
        t, vfields = vertex_fields(model, skin.neutral_vertices, verts)
        out = ExpressionTruth(verts.astype(np.float64), skin.neutral_vertices, t, {}, {}, {}, {})
        for tile in skin.tiles:
            base = skin.bases[tile]
            wr = tile_wrinkles(
                skin.atlases[tile],
                vfields,
                skin.warps[tile],
                depth=skin.person.wrinkle_depth,
                spacing_px=skin.person.wrinkle_spacing / base.cm_per_texel,
                modulation=skin.modulations[tile],
            )
            out.albedo[tile], out.displacement[tile] = expression_textures(base, wr)
            neutral = expression_textures(base, None)
            out.neutral_albedo[tile], out.neutral_displacement[tile] = neutral
        return out


def expression_truth(
    model, weights: dict, *, seed: int, identity_index: int, texture_size: int
) -> ExpressionTruth:
    """The true mesh and textures of expression ``weights`` for a simulated identity
    (:meth:`IdentityTruth.expression`; see :class:`IdentityTruth` for the parameters)."""
    kw = {"seed": seed, "identity_index": identity_index, "texture_size": texture_size}
    return IdentityTruth(model, **kw).expression(weights)
