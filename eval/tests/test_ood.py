"""The reference ID/OOD classifier (EVALUATION.md §5) on synthetic data."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import mahalanobis as scipy_mahalanobis

from deft_report.ood import OODClassifier, knn_mean_distance, normalize_xi, panda_limits
from deft_report.synthetic import k_probabilities


def test_gaussian_training_draws_are_id_about_95_percent_and_far_points_ood():
    rng = np.random.default_rng(0)
    d = 28
    a = rng.normal(size=(d, d)) / np.sqrt(d)
    cov = a @ a.T + 0.1 * np.eye(d)
    mean = rng.normal(size=d)
    draw = lambda n: rng.multivariate_normal(mean, cov, size=n)  # noqa: E731
    clf = OODClassifier().fit(draw(3000), draw(1000))
    fresh = clf.classify(draw(2000))
    # each statistic is exceeded by ~5 % of fresh in-distribution draws; the union by 5–10 %
    assert 0.025 < np.mean(fresh["mahalanobis"] > clf.threshold_mahalanobis_) < 0.08
    assert 0.025 < np.mean(fresh["knn"] > clf.threshold_knn_) < 0.08
    assert 0.88 <= np.mean(~fresh["ood"]) <= 0.97
    far = clf.classify(draw(200) + 3.0 * np.sqrt(np.diag(cov)))  # 3 sd away in every coordinate
    assert far["ood"].all()
    assert (far["mahalanobis"] > clf.threshold_mahalanobis_).all() and (far["knn"] > clf.threshold_knn_).all()


def test_local_statistic_catches_a_gap_the_global_one_misses():
    """Two clusters: their midpoint is near the global mean (small Mahalanobis) but far from every
    training point (large 5-NN distance): OOD only because of the local statistic."""
    rng = np.random.default_rng(1)
    d = 6
    centre = np.zeros(d)
    centre[0] = 4.0
    draw = lambda n: np.vstack([rng.normal(size=(n // 2, d)) * 0.3 + centre,  # noqa: E731
                                rng.normal(size=(n - n // 2, d)) * 0.3 - centre])
    clf = OODClassifier().fit(draw(2000), draw(600))
    gap = clf.classify(np.zeros((1, d)))
    assert gap["mahalanobis"][0] < clf.threshold_mahalanobis_
    assert gap["knn"][0] > clf.threshold_knn_
    assert gap["ood"][0]
    assert np.mean(clf.classify(draw(1000))["ood"]) < 0.12


def test_mahalanobis_and_knn_against_scipy():
    rng = np.random.default_rng(2)
    train, held, q = rng.normal(size=(400, 5)), rng.normal(size=(50, 5)), rng.normal(size=(20, 5)) * 2
    clf = OODClassifier(ridge=0.0).fit(train, held)
    vi = np.linalg.inv(np.cov(train, rowvar=False))
    expect = [scipy_mahalanobis(x, train.mean(axis=0), vi) for x in q]
    assert clf.mahalanobis(q) == pytest.approx(expect, rel=1e-9)
    dist, _ = cKDTree(train).query(q, k=5)
    assert clf.knn(q) == pytest.approx(dist.mean(axis=1), rel=1e-9)
    assert knn_mean_distance(q, train, k=5, chunk_elems=1000) == pytest.approx(dist.mean(axis=1), rel=1e-9)
    assert clf.threshold_knn_ == pytest.approx(np.percentile(cKDTree(train).query(held, k=5)[0].mean(axis=1), 95))


def test_held_out_points_set_the_thresholds_not_the_training_points():
    # a training point's own nearest neighbour would be itself; thresholds come from held-out points only
    rng = np.random.default_rng(3)
    train, held = rng.normal(size=(500, 4)), rng.normal(size=(200, 4))
    clf = OODClassifier().fit(train, held)
    assert clf.threshold_knn_ > np.percentile(clf.knn(train), 95)
    th = clf.thresholds()
    assert th["n_train"] == 500 and th["n_heldout"] == 200 and th["k"] == 5 and th["quantile"] == 95.0


def _sample_xi(rng, n, limits, *, narrow=False):
    """Raw failure ξ drawn like EVALUATION.md §3 (narrow=True: all seven joints, ranges of 1–3 %)."""
    q_lo, q_hi, qd_max = limits
    out = np.tile(np.r_[q_lo, q_hi, -qd_max, qd_max], (n, 1))
    for i in range(n):
        k = 7 if narrow else int(rng.choice(np.arange(1, 8), p=k_probabilities()))
        ftype = "both" if narrow else ["angle", "velocity", "both"][int(rng.integers(3))]
        for j in rng.choice(7, size=k, replace=False):
            w = rng.uniform(0.01, 0.03) if narrow else rng.uniform(0.05, 0.95)
            if ftype in ("angle", "both"):
                width = 0.0 if (not narrow and rng.random() < 0.2) else w * (q_hi[j] - q_lo[j])
                lo = rng.uniform(q_lo[j], q_hi[j] - width)
                out[i, j], out[i, 7 + j] = lo, lo + width
            if ftype in ("velocity", "both"):
                v = w * qd_max[j]
                side = rng.random()
                out[i, 14 + j] = 0.0 if side < 0.1 else -v
                out[i, 21 + j] = 0.0 if 0.1 <= side < 0.2 else v
    return out


def test_panda_failure_conditions():
    limits = panda_limits()
    assert limits[0].size == 7 and np.all(limits[1] > limits[0]) and np.all(limits[2] > 0)
    rng = np.random.default_rng(4)
    norm = lambda x: normalize_xi(x, *limits)  # noqa: E731
    clf = OODClassifier.fit_split(norm(_sample_xi(rng, 3000, limits)), heldout_fraction=0.2, seed=0)
    fresh = clf.classify(norm(_sample_xi(rng, 1500, limits)))
    assert 0.87 <= np.mean(~fresh["ood"]) <= 0.97
    severe = clf.classify(norm(_sample_xi(rng, 200, limits, narrow=True)))
    assert np.mean(severe["ood"]) > 0.9


def test_normalization_maps_nominal_limits_to_unit_box():
    q_lo, q_hi, qd = panda_limits()
    nominal = np.r_[q_lo, q_hi, -qd, qd]
    ones = np.ones(7)
    assert normalize_xi(nominal, q_lo, q_hi, qd)[0] == pytest.approx(np.r_[-ones, ones, -ones, ones])
    with pytest.raises(ValueError, match="dimension 28"):
        normalize_xi(np.zeros(27), q_lo, q_hi, qd)


def test_input_errors():
    with pytest.raises(RuntimeError, match="fit first"):
        OODClassifier().classify(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="more than k"):
        OODClassifier().fit(np.zeros((5, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dimension 3"):
        OODClassifier().fit(np.random.default_rng(0).normal(size=(20, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        OODClassifier().fit(np.full((20, 3), np.nan), np.zeros((4, 3)))
