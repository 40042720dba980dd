"""In-distribution / out-of-distribution classification of failure conditions (EVALUATION.md §5).

Reference implementation; `deft eval` may compute the same thing itself and write `mahalanobis`, `knn`
and `ood` into each trial.

- global statistic: Mahalanobis distance of ξ to the training ξ, sqrt((ξ − μ)ᵀ Σ⁻¹ (ξ − μ)) with μ, Σ the
  mean and covariance of the training ξ (Σ gets a ridge of `ridge` × its mean variance on the diagonal so
  that a direction the training set never varies in gives a large but finite distance);
- local statistic: mean Euclidean distance to the k = 5 nearest training ξ;
- thresholds: the 95th percentile of each statistic over *held-out* training ξ (not used to fit μ, Σ or
  the neighbour set, so the threshold is that of fresh in-distribution draws);
- a condition beyond either threshold is OOD, otherwise ID. With two statistics, each exceeded by 5 % of
  in-distribution draws, between 90 % and 95 % of fresh in-distribution conditions come out ID (closer to
  95 % the more the statistics agree).

Distances are taken in the space the vectors are given in. Pass ξ normalized as the model sees it
(DESIGN.md §4, `normalize_xi`): positions 2(q − q_lo)/(q_hi − q_lo) − 1, velocities qd/qd_max, so that
radians and radians per second weigh alike. (Mahalanobis is unaffected by that per-dimension affine map;
the k-NN distance is not.)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, solve_triangular

REPO_ROOT = Path(__file__).resolve().parents[2]


def _as_matrix(x, name: str, dim: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty [n, d] array, got shape {np.shape(x)}")
    if dim is not None and a.shape[1] != dim:
        raise ValueError(f"{name}: expected vectors of dimension {dim}, got {a.shape[1]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values")
    return a


def panda_limits(urdf: str | Path | None = None):
    """Nominal (q_lo, q_hi, qd_max) of the movable joints of models/panda.urdf, in document order."""
    path = Path(urdf) if urdf is not None else REPO_ROOT / "models" / "panda.urdf"
    root = ET.parse(path).getroot()
    lo, hi, vel = [], [], []
    for joint in root.iter("joint"):
        if joint.get("type") not in ("revolute", "continuous", "prismatic"):
            continue
        if "finger" in (joint.get("name") or ""):
            continue
        lim = joint.find("limit")
        if lim is None:
            raise ValueError(f"{path}: joint {joint.get('name')} has no <limit>")
        lo.append(float(lim.get("lower")))
        hi.append(float(lim.get("upper")))
        vel.append(float(lim.get("velocity")))
    return np.array(lo), np.array(hi), np.array(vel)


def normalize_xi(xi, q_lo, q_hi, qd_max) -> np.ndarray:
    """Raw ξ = [q_min(N), q_max(N), qd_min(N), qd_max(N)] → the model's normalized ξ (DESIGN.md §4)."""
    q_lo, q_hi, qd_max = (np.asarray(v, dtype=np.float64) for v in (q_lo, q_hi, qd_max))
    n = q_lo.size
    x = _as_matrix(xi, "xi", 4 * n)
    out = np.empty_like(x)
    out[:, : 2 * n] = 2.0 * (x[:, : 2 * n] - np.tile(q_lo, 2)) / np.tile(q_hi - q_lo, 2) - 1.0
    out[:, 2 * n:] = x[:, 2 * n:] / np.tile(qd_max, 2)
    return out


def knn_mean_distance(queries, reference, k: int = 5, *, chunk_elems: int = 1 << 23) -> np.ndarray:
    """Mean Euclidean distance of each query to its k nearest reference points (exact, chunked)."""
    q = _as_matrix(queries, "queries")
    r = _as_matrix(reference, "reference", q.shape[1])
    if k < 1 or k > r.shape[0]:
        raise ValueError(f"k = {k} must lie in 1..{r.shape[0]} (reference size)")
    r_sq = np.einsum("ij,ij->i", r, r)
    out = np.empty(q.shape[0])
    step = max(1, chunk_elems // r.shape[0])
    for start in range(0, q.shape[0], step):
        qc = q[start:start + step]
        d2 = np.einsum("ij,ij->i", qc, qc)[:, None] + r_sq[None, :] - 2.0 * qc @ r.T
        np.maximum(d2, 0.0, out=d2)
        nearest = np.partition(d2, k - 1, axis=1)[:, :k] if k < r.shape[0] else d2
        out[start:start + step] = np.sqrt(nearest).mean(axis=1)
    return out


@dataclass
class OODClassifier:
    k: int = 5
    quantile: float = 95.0
    ridge: float = 1e-6

    def fit(self, train, heldout) -> OODClassifier:
        """Fit μ, Σ and the neighbour set on `train`; thresholds from `heldout` (disjoint from train)."""
        tr = _as_matrix(train, "train")
        ho = _as_matrix(heldout, "heldout", tr.shape[1])
        if tr.shape[0] <= self.k:
            raise ValueError(f"train: need more than k = {self.k} vectors, got {tr.shape[0]}")
        if ho.shape[0] < 2:
            raise ValueError("heldout: need at least 2 vectors for a percentile")
        if not 0.0 < self.quantile < 100.0:
            raise ValueError(f"quantile must lie in (0, 100), got {self.quantile}")
        self.train_ = tr
        self.mean_ = tr.mean(axis=0)
        cov = np.atleast_2d(np.cov(tr, rowvar=False))
        scale = float(np.mean(np.diag(cov)))
        if scale <= 0.0:
            raise ValueError("train: every vector is the same; there is no distribution to compare with")
        cov = cov + self.ridge * scale * np.eye(cov.shape[0])
        self.chol_ = cho_factor(cov, lower=True)[0]
        self.threshold_mahalanobis_ = float(np.percentile(self.mahalanobis(ho), self.quantile))
        self.threshold_knn_ = float(np.percentile(self.knn(ho), self.quantile))
        self.n_heldout_ = int(ho.shape[0])
        return self

    @classmethod
    def fit_split(cls, xi, *, heldout_fraction: float = 0.1, seed: int = 0, **kw) -> OODClassifier:
        """Split training ξ at random into fit and held-out parts, then `fit`."""
        x = _as_matrix(xi, "xi")
        if not 0.0 < heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must lie in (0, 1), got {heldout_fraction}")
        perm = np.random.default_rng(seed).permutation(x.shape[0])
        n_ho = max(2, int(round(heldout_fraction * x.shape[0])))
        return cls(**kw).fit(x[perm[n_ho:]], x[perm[:n_ho]])

    def _check_fitted(self):
        if not hasattr(self, "chol_"):
            raise RuntimeError("OODClassifier: call fit first")

    def mahalanobis(self, x) -> np.ndarray:
        self._check_fitted()
        d = _as_matrix(x, "x", self.mean_.size) - self.mean_
        z = solve_triangular(self.chol_, d.T, lower=True)
        return np.sqrt(np.sum(z * z, axis=0))

    def knn(self, x) -> np.ndarray:
        self._check_fitted()
        return knn_mean_distance(x, self.train_, self.k)

    def classify(self, x) -> dict:
        """{'mahalanobis', 'knn', 'ood'} arrays, one entry per row of x."""
        m, n = self.mahalanobis(x), self.knn(x)
        return {"mahalanobis": m, "knn": n,
                "ood": (m > self.threshold_mahalanobis_) | (n > self.threshold_knn_)}

    def thresholds(self) -> dict:
        """What `deft eval` writes into meta.json's `thresholds` (plus provenance)."""
        self._check_fitted()
        return {"mahalanobis": self.threshold_mahalanobis_, "knn": self.threshold_knn_, "k": self.k,
                "quantile": self.quantile, "n_train": int(self.train_.shape[0]), "n_heldout": self.n_heldout_}
