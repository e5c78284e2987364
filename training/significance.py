"""Small statistics over seeds: Welch's two-sample t-test."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class WelchTest:
    """A two-sided Welch t-test of ``mean(a) - mean(b)``.

    Attributes:
        t: the statistic ``(mean(a) - mean(b)) / sqrt(var(a) / n_a + var(b) / n_b)`` (sample
            variances, ``ddof=1``).
        df: the Welch-Satterthwaite degrees of freedom
            ``(v_a + v_b)^2 / (v_a^2 / (n_a - 1) + v_b^2 / (n_b - 1))``, ``v = var / n``.
        p: the two-sided p-value, ``2 P(T_df > |t|)`` for Student's t with ``df`` degrees of
            freedom.
    """

    t: float
    df: float
    p: float


def welch_t_test(a: np.ndarray, b: np.ndarray) -> WelchTest:
    """Welch's unequal-variance t-test of two samples ``[n_a]``, ``[n_b]`` (NaNs dropped).

    All three figures are NaN when either sample has fewer than 2 values or neither varies (the
    test is undefined there).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if len(a) < 2 or len(b) < 2:
        return WelchTest(math.nan, math.nan, math.nan)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return WelchTest(math.nan, math.nan, math.nan)
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    p = 2 * stats.t.sf(abs(t), df)
    return WelchTest(float(t), float(df), float(p))
