"""Mesh-tension driven expression wrinkles: the importable stage package.

Every stage's logic lives here; ``workflow/scripts`` only adapts the Snakemake
object to these functions. Nothing in this package imports ``snakemake``.
"""

__version__ = "0.1.0"
