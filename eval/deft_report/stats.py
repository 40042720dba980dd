"""Statistics of the report (EVALUATION.md §7), each small enough to check by hand.

- `cluster_bootstrap` (and its one-column / two-column forms `bootstrap_rate`, `bootstrap_diff`):
  percentile bootstrap over *clusters* (failure conditions). An estimate is a pooled rate
  sum(successes) / sum(trials) over the clusters; a replicate draws as many clusters as there are, with
  replacement, and recomputes every estimate from the same draw, so differences are paired by cluster.
- `bootstrap_paired_binary`: per condition, the interval of the paired difference of two planners'
  outcomes over the condition's start–goal pairs.
- `mann_whitney_u`: two-sided Mann–Whitney U, exact null distribution when there are no ties and one
  sample has at most 8 values, else the normal approximation with tie and continuity correction (the same
  rule and formulas as `scipy.stats.mannwhitneyu(method="auto")`); `mann_whitney_binary` is the same
  asymptotic test for 0/1 samples given as counts, vectorized.
- `benjamini_hochberg`: BH step-up adjusted p-values (q-values).
- `chi2_independence`: Pearson χ² test of independence on an r×c table (no Yates correction unless asked).
- `percentile`: linear-interpolation percentile (numpy's default, "type 7").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import special
from scipy.stats import chi2 as _chi2

DEFAULT_BOOTSTRAP = 2000
_CHUNK_ELEMS = 1 << 22  # resampled cluster indices held at once (bounds memory at paper scale)


@dataclass(frozen=True)
class Interval:
    estimate: float
    low: float
    high: float
    n_clusters: int
    n_trials: int
    successes: float

    def as_dict(self) -> dict:
        return {"rate": self.estimate, "ci_low": self.low, "ci_high": self.high,
                "n_conditions": self.n_clusters, "n_trials": self.n_trials, "successes": self.successes}


def _check_clusters(successes, trials, name="clusters"):
    s = np.asarray(successes, dtype=np.float64)
    n = np.asarray(trials, dtype=np.float64)
    if s.shape != n.shape:
        raise ValueError(f"{name}: successes and trials differ in shape ({s.shape} vs {n.shape})")
    if np.any(n < 0) or np.any(s < 0) or np.any(s > n):
        raise ValueError(f"{name}: need 0 <= successes <= trials per cluster")
    return s, n


def resample_weights(rng: np.random.Generator, n_boot: int, n_clusters: int):
    """Yields (slice, W): W[b, c] = how often cluster c is drawn in replicate b (n_clusters draws with
    replacement per replicate), in chunks of replicates that bound memory at paper scale."""
    step = max(1, _CHUNK_ELEMS // max(n_clusters, 1))
    for start in range(0, n_boot, step):
        b = min(step, n_boot - start)
        idx = rng.integers(0, n_clusters, size=(b, n_clusters))
        idx += (np.arange(b) * n_clusters)[:, None]
        w = np.bincount(idx.ravel(), minlength=b * n_clusters).reshape(b, n_clusters).astype(np.float64)
        yield slice(start, start + b), w


def _quantiles(values: np.ndarray, level: float) -> tuple[float, float]:
    alpha = 1.0 - level
    lo, hi = np.quantile(values, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lo), float(hi)


@dataclass(frozen=True)
class DiffInterval:
    estimate: float
    low: float
    high: float
    p_value: float
    n_clusters: int
    rate_a: float
    rate_b: float

    def as_dict(self) -> dict:
        return {"diff": self.estimate, "ci_low": self.low, "ci_high": self.high, "p_boot": self.p_value,
                "n_conditions": self.n_clusters, "rate_a": self.rate_a, "rate_b": self.rate_b}


def cluster_bootstrap(successes, trials, *, rng: np.random.Generator, n_boot: int = DEFAULT_BOOTSTRAP,
                      level: float = 0.95, diff_pairs=()):
    """Pooled rates of m estimates over the same C clusters, with percentile bootstrap intervals.

    `successes`, `trials`: [C, m] (a column with trials 0 on a cluster simply does not use it). One draw of
    clusters per replicate serves every column, so differences between columns are paired by cluster.
    `diff_pairs`: (a, b) column pairs for which the interval of rate_a − rate_b is wanted; both columns
    should be restricted to the clusters they share (zero elsewhere) for a paired comparison.
    Returns ([Interval or None per column], [DiffInterval or None per pair]); None where a column is empty.

    A difference's `p_value` is the two-sided bootstrap p-value 2·min(#{d* ≤ 0}+1, #{d* ≥ 0}+1)/(B+1),
    capped at 1 (the paper's "bootstrap p"); its floor is 2/(B+1).
    """
    s, n = _check_clusters(successes, trials)
    if s.ndim == 1:
        s, n = s[:, None], n[:, None]
    if s.ndim != 2 or s.shape[0] == 0:
        raise ValueError("cluster_bootstrap: need a [C, m] array with at least one cluster")
    c, m = s.shape
    tot_s, tot_n = s.sum(axis=0), n.sum(axis=0)
    used = np.sum(n > 0, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        est = tot_s / tot_n
    reps = np.empty((n_boot, m))
    if c > 1:
        for sl, w in resample_weights(rng, n_boot, c):
            with np.errstate(invalid="ignore", divide="ignore"):
                reps[sl] = (w @ s) / (w @ n)
    else:
        reps[:] = est
    rates = []
    for j in range(m):
        if tot_n[j] <= 0:
            rates.append(None)
            continue
        r = reps[:, j]
        r = r[np.isfinite(r)]  # replicates that drew none of this column's clusters carry no information
        lo, hi = _quantiles(r, level) if used[j] > 1 else (float(est[j]), float(est[j]))
        rates.append(Interval(float(est[j]), lo, hi, int(used[j]), int(tot_n[j]), float(tot_s[j])))
    diffs = []
    for a, b in diff_pairs:
        if tot_n[a] <= 0 or tot_n[b] <= 0:
            diffs.append(None)
            continue
        d = reps[:, a] - reps[:, b]
        d = d[np.isfinite(d)]
        est_d = float(est[a] - est[b])
        clusters = int(np.sum((n[:, a] > 0) | (n[:, b] > 0)))
        if clusters <= 1 or d.size == 0:
            diffs.append(DiffInterval(est_d, est_d, est_d, 1.0, clusters, float(est[a]), float(est[b])))
            continue
        lo, hi = _quantiles(d, level)
        p = min(1.0, 2.0 * min(np.sum(d <= 0) + 1, np.sum(d >= 0) + 1) / (d.size + 1))
        diffs.append(DiffInterval(est_d, lo, hi, float(p), clusters, float(est[a]), float(est[b])))
    return rates, diffs


def bootstrap_rate(successes, trials, *, rng: np.random.Generator, n_boot: int = DEFAULT_BOOTSTRAP,
                   level: float = 0.95) -> Interval:
    """Pooled success rate of the clusters with its percentile bootstrap interval (clusters resampled)."""
    s, n = _check_clusters(np.ravel(successes), np.ravel(trials))
    if s.size == 0 or np.any(n <= 0):
        raise ValueError("bootstrap_rate: need at least one cluster, each with at least one trial")
    return cluster_bootstrap(s, n, rng=rng, n_boot=n_boot, level=level)[0][0]


def bootstrap_diff(s_a, n_a, s_b, n_b, *, rng: np.random.Generator, n_boot: int = DEFAULT_BOOTSTRAP,
                   level: float = 0.95) -> DiffInterval:
    """Pooled rate of A minus pooled rate of B over the same clusters, clusters resampled jointly."""
    cols = [np.ravel(v).astype(np.float64) for v in (s_a, n_a, s_b, n_b)]
    if len({v.size for v in cols}) != 1 or cols[0].size == 0:
        raise ValueError("bootstrap_diff: A and B must be given over the same, non-empty set of clusters")
    if np.any(cols[1] <= 0) or np.any(cols[3] <= 0):
        raise ValueError("bootstrap_diff: every cluster needs trials of both A and B")
    s = np.stack([cols[0], cols[2]], axis=1)
    n = np.stack([cols[1], cols[3]], axis=1)
    return cluster_bootstrap(s, n, rng=rng, n_boot=n_boot, level=level, diff_pairs=[(0, 1)])[1][0]


def bootstrap_paired_binary(minus, zero, plus, *, rng: np.random.Generator, n_boot: int = DEFAULT_BOOTSTRAP,
                            level: float = 0.95):
    """Mean paired difference a − b of binary outcomes per group (one group per condition, one pair of
    outcomes per start–goal pair) with its percentile bootstrap interval over the pairs of the group.

    A paired difference is −1, 0 or +1, so a group is its three counts (`minus`, `zero`, `plus`, arrays
    over groups) and a replicate a multinomial draw of them. Returns arrays (mean, low, high).
    """
    counts = np.stack([np.atleast_1d(np.asarray(v, dtype=np.int64)) for v in (minus, zero, plus)], axis=1)
    if np.any(counts < 0):
        raise ValueError("bootstrap_paired_binary: counts must be >= 0")
    n = counts.sum(axis=1)
    if np.any(n == 0):
        raise ValueError("bootstrap_paired_binary: every group needs at least one pair")
    mean = (counts[:, 2] - counts[:, 0]) / n
    low, high = np.empty(n.size), np.empty(n.size)
    alpha = 1.0 - level
    step = max(1, _CHUNK_ELEMS // (3 * n_boot))
    for start in range(0, n.size, step):
        sl = slice(start, min(n.size, start + step))
        ng, cg = n[sl], counts[sl]
        # multinomial (minus, zero, plus) as two binomials: minus ~ B(n, p−), plus | minus ~ B(n − minus, p+ / (1 − p−))
        p_minus = cg[:, 0] / ng
        rest = 1.0 - p_minus
        p_plus = np.divide(cg[:, 2] / ng, rest, out=np.zeros(ng.size), where=rest > 0)
        d_minus = rng.binomial(ng, p_minus, size=(n_boot, ng.size))
        d_plus = rng.binomial(ng - d_minus, np.minimum(p_plus, 1.0))
        reps = (d_plus - d_minus) / ng
        low[sl], high[sl] = np.quantile(reps, [alpha / 2.0, 1.0 - alpha / 2.0], axis=0)
    return mean, low, high


# --- Mann–Whitney U ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MWUResult:
    u: float  # U statistic of the first sample (number of (x, y) pairs with x > y, ties counting 1/2)
    p_value: float
    method: str  # "exact" or "asymptotic"
    n1: int
    n2: int

    @property
    def effect(self) -> float:
        """Common-language effect size U / (n1 n2): P(x > y) + P(x = y)/2."""
        return self.u / (self.n1 * self.n2)


def rank_average(values) -> tuple[np.ndarray, np.ndarray]:
    """Ranks 1..n with ties given their average rank, and the sizes of the tie groups."""
    v = np.asarray(values, dtype=np.float64)
    order = np.argsort(v, kind="mergesort")
    sv = v[order]
    boundaries = np.flatnonzero(np.diff(sv)) + 1
    starts = np.concatenate(([0], boundaries))
    ends = np.concatenate((boundaries, [sv.size]))
    avg = (starts + ends + 1) / 2.0  # mean of ranks starts+1 .. ends
    ranks = np.empty(v.size)
    ranks[order] = np.repeat(avg, ends - starts)
    return ranks, (ends - starts)


@lru_cache(maxsize=256)
def _u_pmf(m: int, n: int) -> np.ndarray:
    """Null distribution P(U = u), u = 0..m·n, of the U of a sample of m against one of n (no ties).

    Recurrence on the largest of the m + n values: with probability m/(m+n) it is an x (adding n to U),
    else a y (adding nothing). Iterates over n with the smaller size in the inner loop, so a sample of
    8 against one of thousands stays cheap.
    """
    if m > n:
        return _u_pmf(n, m)  # U of the m-sample and of the n-sample have the same null distribution
    prev = [np.ones(1) for _ in range(m + 1)]  # f(m', 0): U = 0 with certainty
    for nn in range(1, n + 1):
        cur = [np.ones(1)]  # f(0, nn)
        for mm in range(1, m + 1):
            size = mm * nn + 1
            f = np.zeros(size)
            f[: prev[mm].size] += (nn / (mm + nn)) * prev[mm]  # largest is a y
            f[nn:] += (mm / (mm + nn)) * cur[mm - 1]  # largest is an x: it beats all nn y's
            cur.append(f)
        prev = cur
    return prev[m]


def mwu_exact_sf(u: float, m: int, n: int) -> float:
    """P(U ≥ u) under H0 for sample sizes m, n without ties."""
    pmf = _u_pmf(m, n)
    k = max(0, math.ceil(u - 1e-9))
    return float(min(1.0, pmf[k:].sum()))


def mann_whitney_u(x, y, *, method: str = "auto", continuity: bool = True) -> MWUResult:
    """Two-sided Mann–Whitney U test of x against y."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.size == 0 or y.size == 0:
        raise ValueError("mann_whitney_u: both samples need at least one value")
    if np.any(~np.isfinite(x)) or np.any(~np.isfinite(y)):
        raise ValueError("mann_whitney_u: samples must be finite")
    if method not in ("auto", "exact", "asymptotic"):
        raise ValueError(f"mann_whitney_u: unknown method {method!r}")
    n1, n2 = x.size, y.size
    ranks, ties = rank_average(np.concatenate((x, y)))
    u1 = float(ranks[:n1].sum() - n1 * (n1 + 1) / 2.0)
    u2 = n1 * n2 - u1
    u_big = max(u1, u2)
    has_ties = bool(np.any(ties > 1))
    if method == "auto":
        method = "asymptotic" if (n1 > 8 and n2 > 8) or has_ties else "exact"
    if method == "exact":
        p = 2.0 * mwu_exact_sf(u_big, n1, n2)
    else:
        n = n1 + n2
        tie_term = float(np.sum(ties.astype(np.float64) ** 3 - ties))
        var = n1 * n2 / 12.0 * ((n + 1) - tie_term / (n * (n - 1))) if n > 1 else 0.0
        num = u_big - n1 * n2 / 2.0 - (0.5 if continuity else 0.0)
        if var <= 0.0:  # every value equal: no evidence either way
            p = 1.0
        else:
            p = 2.0 * float(special.ndtr(-num / math.sqrt(var)))
    return MWUResult(u1, float(min(1.0, max(0.0, p))), method, n1, n2)


def mann_whitney_binary(k1, n1, k2, n2, *, continuity: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided Mann–Whitney U for 0/1 samples given as counts (k ones out of n), vectorized over groups.

    The same test as `mann_whitney_u(method="asymptotic")` on the expanded samples: U1 counts the (x, y)
    pairs with x = 1, y = 0 plus half the ties; tie groups are the zeros and the ones. Returns (U1, p).
    """
    k1, n1, k2, n2 = (np.asarray(v, dtype=np.float64) for v in (k1, n1, k2, n2))
    if np.any(n1 < 1) or np.any(n2 < 1) or np.any((k1 < 0) | (k1 > n1)) or np.any((k2 < 0) | (k2 > n2)):
        raise ValueError("mann_whitney_binary: need n >= 1 and 0 <= k <= n in both samples")
    z1, z2 = n1 - k1, n2 - k2
    u1 = k1 * z2 + 0.5 * (k1 * k2 + z1 * z2)
    n = n1 + n2
    t_one, t_zero = k1 + k2, z1 + z2
    tie = t_one ** 3 - t_one + t_zero ** 3 - t_zero
    with np.errstate(invalid="ignore", divide="ignore"):
        var = n1 * n2 / 12.0 * ((n + 1) - tie / (n * (n - 1)))
    u_big = np.maximum(u1, n1 * n2 - u1)
    num = u_big - n1 * n2 / 2.0 - (0.5 if continuity else 0.0)
    ok = np.isfinite(var) & (var > 0)
    p = np.ones_like(u1)
    p[ok] = np.minimum(1.0, 2.0 * special.ndtr(-num[ok] / np.sqrt(var[ok])))
    return u1, p


# --- multiple testing ----------------------------------------------------------------------------------

def benjamini_hochberg(p_values) -> np.ndarray:
    """Benjamini–Hochberg adjusted p-values: q_(i) = min_{j ≥ i} p_(j) · m / j, capped at 1."""
    p = np.asarray(p_values, dtype=np.float64).ravel()
    if p.size == 0:
        return p.copy()
    if np.any(~np.isfinite(p)) or np.any(p < 0) or np.any(p > 1):
        raise ValueError("benjamini_hochberg: p-values must lie in [0, 1]")
    m = p.size
    order = np.argsort(p, kind="mergesort")
    scaled = p[order] * m / np.arange(1, m + 1)
    q_sorted = np.minimum.accumulate(scaled[::-1])[::-1]
    q = np.empty(m)
    q[order] = np.minimum(q_sorted, 1.0)
    return q


# --- χ² test of independence ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Chi2Result:
    statistic: float
    p_value: float
    dof: int
    expected: np.ndarray


def chi2_independence(table, *, yates: bool = False) -> Chi2Result:
    """Pearson χ² test of independence of rows and columns of a contingency table of counts.

    Rows or columns that are all zero are dropped (they carry no information and would give a zero
    expected count). `yates` applies Yates' continuity correction, only meaningful for 2×2 tables.
    """
    t = np.asarray(table, dtype=np.float64)
    if t.ndim != 2:
        raise ValueError("chi2_independence: the table must be 2-D")
    if np.any(t < 0) or np.any(~np.isfinite(t)):
        raise ValueError("chi2_independence: counts must be finite and non-negative")
    t = t[t.sum(axis=1) > 0][:, t.sum(axis=0) > 0]
    if t.shape[0] < 2 or t.shape[1] < 2:
        raise ValueError("chi2_independence: need at least two non-empty rows and two non-empty columns")
    total = t.sum()
    expected = np.outer(t.sum(axis=1), t.sum(axis=0)) / total
    dev = np.abs(t - expected)
    dof = (t.shape[0] - 1) * (t.shape[1] - 1)
    if yates and dof == 1:
        dev = np.maximum(dev - 0.5, 0.0)
    stat = float(np.sum(dev ** 2 / expected))
    return Chi2Result(stat, float(_chi2.sf(stat, dof)), dof, expected)


def percentile(values, q: float) -> float:
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("percentile: no values")
    return float(np.percentile(v, q))
