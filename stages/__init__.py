"""Mesh-tension driven expression wrinkles: the importable stage package.

Every stage's logic lives here; ``workflow/scripts`` only adapts the Snakemake
object to these functions. Nothing in this package imports ``snakemake``.
"""

import os

__version__ = "0.1.0"


def _no_numpy_hugepages() -> None:
    """Stop numpy advising transparent huge pages for its arrays.

    With the kernel's THP ``defrag`` set to ``madvise`` (Debian's default), every page fault
    on an advised array compacts memory synchronously. The stages allocate many short-lived
    texture-sized arrays, and that compaction was a third of the simulator's CPU time: one
    4096 px identity with 8 expressions took 144 s with the advice and 124 s without it
    (tests/bench/bench_simulate.py). ``NUMPY_MADVISE_HUGEPAGE=1`` in the environment keeps it.
    """
    if os.environ.get("NUMPY_MADVISE_HUGEPAGE") == "1":
        return
    try:
        from numpy.core import multiarray  # numpy's private module: guarded, as it may move
    except ImportError:  # pragma: no cover - other numpy layouts
        return
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    if setter is not None:
        setter(False)


_no_numpy_hugepages()
