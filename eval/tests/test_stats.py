"""The statistics against known values: hand-computed examples, textbook examples, scipy, simulation."""

import itertools
import math

import numpy as np
import pytest
import scipy.stats as st

from deft_report.stats import (
    benjamini_hochberg,
    bootstrap_diff,
    bootstrap_paired_binary,
    bootstrap_rate,
    chi2_independence,
    cluster_bootstrap,
    mann_whitney_binary,
    mann_whitney_u,
    mwu_exact_sf,
    percentile,
    rank_average,
)

# --- bootstrap -----------------------------------------------------------------------------------------


def test_bootstrap_interval_covers_true_mean_of_bernoulli_data():
    rng = np.random.default_rng(7)
    p_true, conditions, pairs = 0.7, 200, 10
    s = rng.binomial(pairs, p_true, size=conditions)
    iv = bootstrap_rate(s, np.full(conditions, pairs), rng=np.random.default_rng(1), n_boot=2000)
    assert iv.low < p_true < iv.high
    assert iv.low <= iv.estimate <= iv.high
    # binomial standard error sqrt(p(1-p)/2000) ≈ 0.0102: the 95 % interval is about ±0.02
    assert 0.03 < iv.high - iv.low < 0.06
    assert iv.n_clusters == conditions and iv.n_trials == conditions * pairs and iv.successes == s.sum()


def test_bootstrap_coverage_is_near_nominal_with_heterogeneous_conditions():
    """Conditions differ (p_c ~ Beta(2, 3), mean 0.4); pairs within a condition share p_c. The cluster
    bootstrap must cover the population mean about 95 % of the time."""
    rng = np.random.default_rng(11)
    covered, runs = 0, 300
    for _ in range(runs):
        p = rng.beta(2.0, 3.0, size=60)
        s = rng.binomial(10, p)
        iv = bootstrap_rate(s, np.full(60, 10), rng=rng, n_boot=400)
        covered += iv.low <= 0.4 <= iv.high
    assert 0.90 <= covered / runs <= 0.985


def test_bootstrap_matches_scipy_percentile_bootstrap():
    """Equal pairs per condition: the pooled rate is the mean of the per-condition rates, so scipy's
    percentile bootstrap of the mean over conditions is the same interval (up to Monte Carlo error)."""
    rng = np.random.default_rng(3)
    rates = rng.binomial(10, rng.uniform(0.2, 0.9, size=80)) / 10
    ours = bootstrap_rate(rates * 10, np.full(80, 10), rng=np.random.default_rng(0), n_boot=8000)
    ref = st.bootstrap((rates,), np.mean, method="percentile", n_resamples=8000, rng=np.random.default_rng(1))
    assert ours.estimate == pytest.approx(rates.mean())
    assert ours.low == pytest.approx(ref.confidence_interval.low, abs=0.006)
    assert ours.high == pytest.approx(ref.confidence_interval.high, abs=0.006)


def test_bootstrap_pools_trials_when_conditions_differ_in_size():
    # 1 of 1 and 1 of 9: pooled 2/10, not the mean of rates (0.556)
    iv = bootstrap_rate([1, 1], [1, 9], rng=np.random.default_rng(0), n_boot=200)
    assert iv.estimate == pytest.approx(0.2)


def test_bootstrap_degenerate_cases():
    iv = bootstrap_rate([3, 3, 3], [5, 5, 5], rng=np.random.default_rng(0), n_boot=200)
    assert (iv.low, iv.estimate, iv.high) == pytest.approx((0.6, 0.6, 0.6))
    one = bootstrap_rate([2], [4], rng=np.random.default_rng(0), n_boot=200)
    assert (one.low, one.high) == (0.5, 0.5)
    with pytest.raises(ValueError, match="successes"):
        bootstrap_rate([5], [4], rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least one"):
        bootstrap_rate([0], [0], rng=np.random.default_rng(0))


def test_bootstrap_is_reproducible_with_the_seed():
    s, n = [1, 5, 7, 9, 3], [10] * 5
    a = bootstrap_rate(s, n, rng=np.random.default_rng(5), n_boot=500)
    b = bootstrap_rate(s, n, rng=np.random.default_rng(5), n_boot=500)
    c = bootstrap_rate(s, n, rng=np.random.default_rng(6), n_boot=500)
    assert a == b
    assert (a.low, a.high) != (c.low, c.high)


def test_paired_difference_uses_the_pairing():
    """Conditions vary a lot, A is B + 10 pp on every condition: paired, the difference is tight and
    excludes 0; resampled independently it would not be."""
    rng = np.random.default_rng(2)
    base = rng.uniform(0.1, 0.8, size=40)
    n = np.full(40, 100)
    s_b = np.round(base * 100)
    s_a = s_b + 10
    d = bootstrap_diff(s_a, n, s_b, n, rng=np.random.default_rng(0), n_boot=2000)
    assert d.estimate == pytest.approx(0.10)
    assert d.low == pytest.approx(0.10) and d.high == pytest.approx(0.10)  # the difference is 0.10 in every condition
    assert d.p_value == pytest.approx(2 / 2001)  # every replicate > 0: the floor 2/(B+1)
    ra = bootstrap_rate(s_a, n, rng=np.random.default_rng(1), n_boot=2000)
    rb = bootstrap_rate(s_b, n, rng=np.random.default_rng(2), n_boot=2000)
    assert ra.low < rb.high  # the separate intervals overlap: only the paired analysis separates A from B


def test_difference_interval_covers_zero_without_an_effect():
    rng = np.random.default_rng(9)
    p = rng.uniform(0.3, 0.9, size=100)
    s_a, s_b = rng.binomial(10, p), rng.binomial(10, p)
    n = np.full(100, 10)
    d = bootstrap_diff(s_a, n, s_b, n, rng=np.random.default_rng(0), n_boot=2000)
    assert d.low < 0 < d.high
    assert d.p_value > 0.05
    assert d.rate_a - d.rate_b == pytest.approx(d.estimate)


def test_cluster_bootstrap_handles_columns_without_trials():
    s = np.array([[1, 0], [2, 0], [3, 0]], dtype=float)
    n = np.array([[4, 0], [4, 0], [4, 0]], dtype=float)
    rates, diffs = cluster_bootstrap(s, n, rng=np.random.default_rng(0), n_boot=200, diff_pairs=[(0, 1)])
    assert rates[0].estimate == pytest.approx(0.5) and rates[1] is None and diffs == [None]


def test_paired_binary_bootstrap_per_condition():
    # condition 0: A wins all 20 pairs; condition 1: no difference at all; condition 2: A loses 5 of 40
    mean, lo, hi = bootstrap_paired_binary([0, 0, 5], [0, 30, 35], [20, 0, 0], rng=np.random.default_rng(0),
                                           n_boot=2000)
    assert mean == pytest.approx([1.0, 0.0, -0.125])
    assert (lo[0], hi[0]) == (1.0, 1.0) and (lo[1], hi[1]) == (0.0, 0.0)
    # normal approximation of a mean of 40 values in {−1, 0}: −0.125 ± 1.96·sd/√40
    sd = math.sqrt(0.125 * 0.875)
    assert lo[2] == pytest.approx(-0.125 - 1.96 * sd / math.sqrt(40), abs=0.03)
    assert hi[2] == pytest.approx(-0.125 + 1.96 * sd / math.sqrt(40), abs=0.03)


# --- Mann–Whitney U ------------------------------------------------------------------------------------


def test_mwu_textbook_complete_separation():
    # 3 vs 3 completely separated: U = 0; one of C(6, 3) = 20 orderings in each tail: p = 2/20
    r = mann_whitney_u([1, 2, 3], [4, 5, 6])
    assert r.u == 0 and r.method == "exact" and r.p_value == pytest.approx(0.1)


def test_mwu_textbook_conover_males_females():
    # Conover's example (also in scipy's documentation): U1 = 17, exact two-sided p = 1/9
    males, females = [19, 22, 16, 29, 24], [20, 11, 17, 12]
    r = mann_whitney_u(males, females)
    assert r.u == 17 and r.method == "exact"
    assert r.p_value == pytest.approx(1 / 9)
    a = mann_whitney_u(males, females, method="asymptotic")
    assert a.p_value == pytest.approx(st.mannwhitneyu(males, females, method="asymptotic").pvalue)


def test_mwu_u_by_hand_with_ties():
    # x > y pairs count 1, ties 1/2: x=1: 0; x=2 (twice): 0.5 each vs y=2; x=3: 1 (vs 2) + 0.5 (vs 3)
    r = mann_whitney_u([1, 2, 2, 3], [2, 3, 4])
    assert r.u == pytest.approx(2.5) and r.method == "asymptotic"
    assert r.effect == pytest.approx(2.5 / 12)


def test_exact_null_distribution_against_enumeration():
    for m, n in [(1, 1), (2, 3), (3, 4), (4, 4), (2, 6)]:
        values = np.arange(m + n)
        counts = {}
        for xs in itertools.combinations(values, m):
            ys = [v for v in values if v not in xs]
            u = sum(x > y for x in xs for y in ys)
            counts[u] = counts.get(u, 0) + 1
        total = math.comb(m + n, m)
        for u0 in range(m * n + 1):
            expect = sum(c for u, c in counts.items() if u >= u0) / total
            assert mwu_exact_sf(u0, m, n) == pytest.approx(expect, abs=1e-12)


@pytest.mark.parametrize("seed", range(12))
def test_mwu_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n1, n2 = int(rng.integers(2, 40)), int(rng.integers(2, 40))
    if seed % 3 == 0:  # per-condition rates: many ties
        x, y = rng.integers(0, 11, n1) / 10, rng.integers(0, 11, n2) / 10
    elif seed % 3 == 1:
        x, y = rng.normal(size=n1), rng.normal(0.5, 1, size=n2)
    else:  # small samples without ties: exact
        x, y = rng.normal(size=min(n1, 7)), rng.normal(size=n2)
    ours = mann_whitney_u(x, y)
    ref = st.mannwhitneyu(x, y, alternative="two-sided")
    assert ours.u == pytest.approx(ref.statistic)
    assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-14)


def test_mwu_all_equal_gives_p_one():
    assert mann_whitney_u([1, 1, 1], [1, 1]).p_value == 1.0
    with pytest.raises(ValueError):
        mann_whitney_u([], [1])


def test_mwu_binary_counts_equal_expanded_samples():
    rng = np.random.default_rng(4)
    n1, n2 = rng.integers(1, 30, 50), rng.integers(1, 30, 50)
    k1, k2 = rng.binomial(n1, 0.6), rng.binomial(n2, 0.4)
    u, p = mann_whitney_binary(k1, n1, k2, n2)
    for i in range(50):
        x = np.r_[np.ones(k1[i]), np.zeros(n1[i] - k1[i])]
        y = np.r_[np.ones(k2[i]), np.zeros(n2[i] - k2[i])]
        r = mann_whitney_u(x, y, method="asymptotic")
        assert u[i] == pytest.approx(r.u) and p[i] == pytest.approx(r.p_value, rel=1e-9, abs=1e-15)


def test_rank_average():
    ranks, ties = rank_average([10, 20, 20, 5])
    assert ranks.tolist() == [2.0, 3.5, 3.5, 1.0] and sorted(ties.tolist()) == [1, 1, 2]


# --- Benjamini–Hochberg --------------------------------------------------------------------------------


def test_bh_hand_computed():
    # sorted: 0.005 (·4/1 = 0.02), 0.01 (·4/2 = 0.02), 0.03 (·4/3 = 0.04), 0.04 (·4/4 = 0.04)
    q = benjamini_hochberg([0.01, 0.04, 0.03, 0.005])
    assert q == pytest.approx([0.02, 0.04, 0.04, 0.02])


def test_bh_step_up_takes_the_minimum_from_above():
    # raw p·m/rank = 0.05, 0.05, 0.05, 0.05, 0.05 for p = 0.01 … 0.05; and a large p caps at 1
    assert benjamini_hochberg([0.01, 0.02, 0.03, 0.04, 0.05]) == pytest.approx([0.05] * 5)
    # p·m/rank = [0.03, 0.06, 0.03] → step-up minimum from the top: [0.03, 0.03, 0.03]
    assert benjamini_hochberg([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.04, 0.04])
    assert benjamini_hochberg([0.9, 0.95]) == pytest.approx([0.95, 0.95])


def test_bh_matches_scipy():
    p = np.random.default_rng(0).uniform(size=200) ** 3
    assert benjamini_hochberg(p) == pytest.approx(st.false_discovery_control(p, method="bh"))
    assert benjamini_hochberg([]).size == 0
    with pytest.raises(ValueError):
        benjamini_hochberg([0.5, 1.5])


# --- χ² ------------------------------------------------------------------------------------------------


def test_chi2_hand_computed_2x2():
    # totals 30/70 × 40/60 of 100: expected [[12, 18], [28, 42]]; χ² = 4/12 + 4/18 + 4/28 + 4/42
    r = chi2_independence([[10, 20], [30, 40]])
    assert r.expected == pytest.approx(np.array([[12, 18], [28, 42]]))
    assert r.statistic == pytest.approx(4 / 12 + 4 / 18 + 4 / 28 + 4 / 42)
    assert r.dof == 1
    assert r.p_value == pytest.approx(math.erfc(math.sqrt(r.statistic / 2)))  # χ²₁ tail = P(|Z| > √χ²)


def test_chi2_yates_hand_computed():
    # |O − E| = 2 in every cell, corrected to 1.5: χ² = 2.25 · (1/12 + 1/18 + 1/28 + 1/42)
    r = chi2_independence([[10, 20], [30, 40]], yates=True)
    assert r.statistic == pytest.approx(2.25 * (1 / 12 + 1 / 18 + 1 / 28 + 1 / 42))
    assert r.statistic == pytest.approx(st.chi2_contingency([[10, 20], [30, 40]], correction=True).statistic)


def test_chi2_textbook_independence_example():
    # A 2×3 table (e.g. Agresti-style): compare the statistic, dof and p with scipy
    table = [[762, 327, 468], [484, 239, 477]]
    r = chi2_independence(table)
    ref = st.chi2_contingency(table, correction=False)
    assert r.statistic == pytest.approx(ref.statistic) and r.dof == ref.dof == 2
    assert r.p_value == pytest.approx(ref.pvalue)
    assert r.statistic == pytest.approx(30.07, abs=0.01)


@pytest.mark.parametrize("seed", range(5))
def test_chi2_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    t = rng.integers(1, 200, size=(int(rng.integers(2, 6)), 2))
    ref = st.chi2_contingency(t, correction=False)
    r = chi2_independence(t)
    assert (r.statistic, r.p_value, r.dof) == pytest.approx((ref.statistic, ref.pvalue, ref.dof))
    if t.shape[0] == 2:
        yates = st.chi2_contingency(t, correction=True)
        assert chi2_independence(t, yates=True).statistic == pytest.approx(yates.statistic)


def test_chi2_drops_empty_rows_and_rejects_degenerate_tables():
    assert chi2_independence([[5, 5], [0, 0], [2, 8]]).dof == 1
    with pytest.raises(ValueError, match="two non-empty"):
        chi2_independence([[5, 0], [7, 0]])


def test_percentile_linear_interpolation():
    v = np.arange(1, 101)
    assert percentile(v, 50) == pytest.approx(50.5) and percentile(v, 95) == pytest.approx(95.05)
