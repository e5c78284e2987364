"""training.significance.welch_t_test on hand-computed cases, a table value, and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from training.significance import welch_t_test


def test_equal_sizes_and_spreads_give_the_pooled_degrees_of_freedom() -> None:
    # b has sample variance 3.5; a = b + shift with shift = 2 sqrt(2 * 3.5 / 6): t = 2, and with
    # equal sizes and variances Welch-Satterthwaite gives df = 2 (n - 1) = 10. Student's t table:
    # P(|T_10| > 2.0) = 0.0734.
    b = np.arange(6.0)
    a = b + 2 * math.sqrt(2 * 3.5 / 6)
    test = welch_t_test(a, b)
    assert test.t == pytest.approx(2.0)
    assert test.df == pytest.approx(10.0)
    assert test.p == pytest.approx(0.0734, abs=5e-5)
    assert welch_t_test(b, a).t == pytest.approx(-2.0)  # two-sided: the same p
    assert welch_t_test(b, a).p == pytest.approx(test.p)


def test_unequal_variances_by_hand() -> None:
    a, b = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 4.0, 8.0])
    va, vb = 1.0 / 3, (np.var(b, ddof=1)) / 4  # sample variances 1 and 14.25
    t = (2.0 - 3.0) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 3)
    test = welch_t_test(a, b)
    assert (test.t, test.df) == (pytest.approx(t), pytest.approx(df))
    assert 0.0 < test.p < 1.0


def test_undefined_cases_are_nan() -> None:
    assert math.isnan(welch_t_test([1.0], [1.0, 2.0]).p)
    assert math.isnan(welch_t_test([1.0, 1.0], [2.0, 2.0]).t)
    kept = welch_t_test([1.0, 2.0, np.nan], [0.0, 0.5])  # NaNs dropped
    assert kept == welch_t_test([1.0, 2.0], [0.0, 0.5])


def test_against_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for size_a, size_b in ((3, 3), (5, 2), (10, 7)):
        a, b = rng.normal(0.0, 1.0, size_a), rng.normal(0.5, 3.0, size_b)
        ours, theirs = welch_t_test(a, b), stats.ttest_ind(a, b, equal_var=False)
        assert ours.t == pytest.approx(theirs.statistic)
        assert ours.p == pytest.approx(theirs.pvalue)
        assert ours.df == pytest.approx(theirs.df)
