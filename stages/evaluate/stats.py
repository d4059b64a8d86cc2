"""Paired uncertainty of the ablation: every variant against ``base`` on the same test images.

The render variants are paired by construction: image ``i`` of every variant's test shards is
the same sampled face, pose, camera and light, and every model is tested on the same sets. So
the question "does ``full`` beat ``base``" is one about the per-image differences
``d_i = metric(full, i) - metric(base, i)``, and their mean is given with a paired bootstrap
interval: the images are resampled with replacement ``n_boot`` times (the same resampled
indices for the two models, which keeps the pairing), and the 2.5th and 97.5th percentiles of
the resampled mean differences bound the 95 % interval (the percentile bootstrap, Efron and
Tibshirani, "An Introduction to the Bootstrap", 1993, ch. 13). The resampling draws from one
seeded generator, so the same inputs give the same interval.

An interval that does not contain 0 says the difference is larger than what the choice of
test images explains; it says nothing about the variation between training runs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["paired_difference"]

#: Bootstrap resamples and the interval's coverage.
N_BOOT = 10000
LEVEL = 0.95


def paired_difference(
    a, b, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0, chunk: int = 1000
) -> dict:
    """Mean of ``a - b`` over the pairs where both are finite, with a paired bootstrap interval.

    Parameters
    ----------
    a, b : (N,) array_like
        One metric per test image for two models (NaN where an image has no value, e.g. no
        closed eye: such pairs are left out).
    n_boot : int
        Bootstrap resamples.
    level : float
        Coverage of the interval, in (0, 1).
    seed : int
        Seed of the resampling.
    chunk : int
        Resamples drawn per pass (bounds memory at ``chunk * N`` indices).

    Returns
    -------
    dict
        ``mean`` (of ``a - b``), ``low`` and ``high`` (the interval), ``n`` (pairs used) and
        ``excludes_zero``. With no finite pair the values are NaN and ``n`` is 0; with one pair
        the interval is that pair's difference.
    """
    a = np.asarray(a, np.float64).reshape(-1)
    b = np.asarray(b, np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired_difference: a {a.shape} and b {b.shape} differ in length")
    if not 0.0 < level < 1.0 or int(n_boot) < 1:
        raise ValueError(f"paired_difference: level {level} must be in (0, 1), n_boot >= 1")
    d = (a - b)[np.isfinite(a) & np.isfinite(b)]
    n = d.size
    if n == 0:
        nan = float("nan")
        return dict(mean=nan, low=nan, high=nan, n=0, excludes_zero=False)
    gen = np.random.default_rng(int(seed))
    means = np.empty(int(n_boot))
    for s in range(0, int(n_boot), chunk):  # resample blocks, each one vectorised
        k = min(chunk, int(n_boot) - s)
        means[s : s + k] = d[gen.integers(0, n, size=(k, n))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return dict(
        mean=float(d.mean()),
        low=float(low),
        high=float(high),
        n=int(n),
        excludes_zero=bool(low > 0.0 or high < 0.0),
    )
