//! In-distribution / out-of-distribution classification of failure conditions (EVALUATION.md §5), the
//! same computation as the reference `eval/deft_report/ood.py` (tested against it):
//!
//! - ξ is normalized as the model sees it (DESIGN.md §4): positions `2(q − q_lo)/(q_hi − q_lo) − 1`,
//!   velocities `qd / qd_max`, with the nominal limits ([`normalize_xi`]);
//! - global statistic: the Mahalanobis distance `sqrt((ξ − μ)ᵀ Σ⁻¹ (ξ − μ))`, μ and Σ the mean and the
//!   covariance (n − 1 denominator) of the training ξ, Σ with a ridge of `ridge` × its mean variance on
//!   the diagonal;
//! - local statistic: the mean Euclidean distance to the k = 5 nearest training ξ (exact, brute force);
//! - thresholds: the 95th percentile (linear interpolation, numpy's default) of each statistic over
//!   held-out training ξ, which are not part of the fit;
//! - a condition beyond either threshold is OOD.
//!
//! The training ξ come from the dataset's shards ([`fit_dataset`]) or from the file of them shipped
//! beside the model card ([`fit_train_xi`], `super::train_xi`): the same rows in the same order, so
//! the same classifier. The held-out part is a seeded random subset ([`split_heldout`]: 10 %, at most
//! 2000 vectors, at least 2).

use super::train_xi::{TrainXiError, TrainXiRef};
use crate::data::{ShardError, read_shard_embodiments};
use deft_core::embodiment::{Embodiment, XI_LEN};
use deft_core::robot::{DOF, NominalLimits};
use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Why the classifier could not be built.
#[derive(Debug, thiserror::Error)]
pub enum OodError {
    #[error("{what}: need more than k = {k} vectors, got {n}")]
    TooFew {
        what: &'static str,
        k: usize,
        n: usize,
    },
    #[error("vectors of dimension {got}, expected {expected}")]
    Dimension { got: usize, expected: usize },
    #[error("{0} contains a non-finite value")]
    NotFinite(&'static str),
    #[error("the training ξ do not vary: there is no distribution to compare with")]
    Degenerate,
    #[error("the covariance of the training ξ is not positive definite even with the ridge")]
    NotPositiveDefinite,
    #[error("quantile {0} is not in (0, 100)")]
    Quantile(f64),
    #[error("training data {dir}: {reason}")]
    Data { dir: String, reason: String },
    #[error(transparent)]
    Shard(#[from] ShardError),
    #[error(transparent)]
    TrainXi(#[from] TrainXiError),
}

/// A set of vectors of one dimension, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Points {
    pub dim: usize,
    pub data: Vec<f64>,
}

impl Points {
    pub fn new(dim: usize, data: Vec<f64>) -> Result<Self, OodError> {
        if dim == 0 || data.len() % dim != 0 {
            return Err(OodError::Dimension {
                got: data.len(),
                expected: dim,
            });
        }
        Ok(Points { dim, data })
    }

    pub fn from_rows<const D: usize>(rows: &[[f64; D]]) -> Self {
        Points {
            dim: D,
            data: rows.iter().flatten().copied().collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    fn rows(&self) -> impl Iterator<Item = &[f64]> {
        self.data.chunks_exact(self.dim)
    }

    /// The rows at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> Points {
        Points {
            dim: self.dim,
            data: idx.iter().flat_map(|&i| self.row(i)).copied().collect(),
        }
    }
}

/// ξ normalized as the model sees it: `[p(q_min), p(q_max), v(qd_min), v(qd_max)]`.
pub fn normalize_xi(e: &Embodiment, limits: &NominalLimits) -> [f64; XI_LEN] {
    normalize_raw_xi(&e.to_xi(), limits)
}

/// The same for a raw ξ vector `[q_min(7), q_max(7), qd_min(7), qd_max(7)]`.
pub fn normalize_raw_xi(xi: &[f64; XI_LEN], limits: &NominalLimits) -> [f64; XI_LEN] {
    std::array::from_fn(|i| {
        let j = i % DOF;
        if i < 2 * DOF {
            2.0 * (xi[i] - limits.q_min[j]) / (limits.q_max[j] - limits.q_min[j]) - 1.0
        } else {
            xi[i] / limits.qd_max[j]
        }
    })
}

/// numpy's default percentile (linear interpolation between order statistics), `q` in [0, 100].
pub fn percentile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = (q / 100.0).clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    v[lo] + (v[hi] - v[lo]) * frac
}

/// Distances of one query.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OodScore {
    pub mahalanobis: f64,
    pub knn: f64,
    pub ood: bool,
}

/// The thresholds and provenance written into the run's meta file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Thresholds {
    pub mahalanobis: f64,
    pub knn: f64,
    pub k: usize,
    pub quantile: f64,
    pub ridge: f64,
    pub n_train: usize,
    pub n_heldout: usize,
}

/// The fitted classifier.
#[derive(Debug, Clone)]
pub struct OodClassifier {
    k: usize,
    quantile: f64,
    ridge: f64,
    train: Points,
    mean: DVector<f64>,
    /// Lower Cholesky factor of the ridged covariance.
    chol: DMatrix<f64>,
    threshold_mahalanobis: f64,
    threshold_knn: f64,
    n_heldout: usize,
}

impl OodClassifier {
    /// Fit μ, Σ and the neighbour set on `train`, thresholds on `heldout` (EVALUATION.md §5:
    /// k = 5, the 95th percentile, ridge 1e-6).
    pub fn fit(train: Points, heldout: &Points) -> Result<Self, OodError> {
        Self::fit_with(train, heldout, 5, 95.0, 1e-6)
    }

    pub fn fit_with(
        train: Points,
        heldout: &Points,
        k: usize,
        quantile: f64,
        ridge: f64,
    ) -> Result<Self, OodError> {
        let d = train.dim;
        if heldout.dim != d {
            return Err(OodError::Dimension {
                got: heldout.dim,
                expected: d,
            });
        }
        let n = train.len();
        if n <= k {
            return Err(OodError::TooFew {
                what: "train",
                k,
                n,
            });
        }
        if heldout.len() < 2 {
            return Err(OodError::TooFew {
                what: "heldout",
                k: 1,
                n: heldout.len(),
            });
        }
        if !(quantile > 0.0 && quantile < 100.0) {
            return Err(OodError::Quantile(quantile));
        }
        if train.data.iter().any(|x| !x.is_finite()) {
            return Err(OodError::NotFinite("train"));
        }
        if heldout.data.iter().any(|x| !x.is_finite()) {
            return Err(OodError::NotFinite("heldout"));
        }
        let mut mean = DVector::<f64>::zeros(d);
        for r in train.rows() {
            for (m, x) in mean.iter_mut().zip(r) {
                *m += x;
            }
        }
        mean /= n as f64;
        let mut cov = DMatrix::<f64>::zeros(d, d);
        let mut c = vec![0.0; d];
        for r in train.rows() {
            for (ci, (x, m)) in c.iter_mut().zip(r.iter().zip(mean.iter())) {
                *ci = x - m;
            }
            for a in 0..d {
                let ca = c[a];
                for b in a..d {
                    cov[(a, b)] += ca * c[b];
                }
            }
        }
        for a in 0..d {
            for b in a..d {
                let v = cov[(a, b)] / (n - 1) as f64;
                cov[(a, b)] = v;
                cov[(b, a)] = v;
            }
        }
        let scale = cov.diagonal().mean();
        if scale <= 0.0 || !scale.is_finite() {
            return Err(OodError::Degenerate);
        }
        for a in 0..d {
            cov[(a, a)] += ridge * scale;
        }
        let chol = nalgebra::Cholesky::new(cov)
            .ok_or(OodError::NotPositiveDefinite)?
            .l();
        let mut clf = OodClassifier {
            k,
            quantile,
            ridge,
            train,
            mean,
            chol,
            threshold_mahalanobis: 0.0,
            threshold_knn: 0.0,
            n_heldout: heldout.len(),
        };
        let (m, kn): (Vec<f64>, Vec<f64>) = (0..heldout.len())
            .into_par_iter()
            .map(|i| {
                let x = heldout.row(i);
                (clf.mahalanobis(x), clf.knn(x))
            })
            .unzip();
        clf.threshold_mahalanobis = percentile(&m, quantile);
        clf.threshold_knn = percentile(&kn, quantile);
        Ok(clf)
    }

    pub fn dim(&self) -> usize {
        self.train.dim
    }

    /// Mahalanobis distance of `x` to the training distribution.
    pub fn mahalanobis(&self, x: &[f64]) -> f64 {
        let d = self.dim();
        // Forward substitution L z = x − μ.
        let mut z = vec![0.0; d];
        for i in 0..d {
            let mut s = x[i] - self.mean[i];
            for (j, zj) in z.iter().enumerate().take(i) {
                s -= self.chol[(i, j)] * zj;
            }
            z[i] = s / self.chol[(i, i)];
        }
        z.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// Mean Euclidean distance of `x` to its k nearest training vectors.
    pub fn knn(&self, x: &[f64]) -> f64 {
        let k = self.k;
        // The k smallest squared distances, ascending.
        let mut best = vec![f64::INFINITY; k];
        for r in self.train.rows() {
            let mut d2 = 0.0;
            for (a, b) in r.iter().zip(x) {
                let t = a - b;
                d2 += t * t;
            }
            if d2 < best[k - 1] {
                let mut i = k - 1;
                while i > 0 && best[i - 1] > d2 {
                    best[i] = best[i - 1];
                    i -= 1;
                }
                best[i] = d2;
            }
        }
        best.iter().map(|d| d.sqrt()).sum::<f64>() / k as f64
    }

    pub fn classify(&self, x: &[f64]) -> OodScore {
        let mahalanobis = self.mahalanobis(x);
        let knn = self.knn(x);
        OodScore {
            mahalanobis,
            knn,
            ood: mahalanobis > self.threshold_mahalanobis || knn > self.threshold_knn,
        }
    }

    pub fn thresholds(&self) -> Thresholds {
        Thresholds {
            mahalanobis: self.threshold_mahalanobis,
            knn: self.threshold_knn,
            k: self.k,
            quantile: self.quantile,
            ridge: self.ridge,
            n_train: self.train.len(),
            n_heldout: self.n_heldout,
        }
    }
}

/// Held-out size for `n` training vectors: 10 %, at most 2000, at least 2 (and fewer than n).
pub fn heldout_size(n: usize) -> usize {
    ((n as f64 * 0.1).round() as usize)
        .clamp(2, 2000)
        .min(n.saturating_sub(1))
}

/// Seeded split of `0..n` into (fit, held-out) index lists, each ascending.
pub fn split_heldout(n: usize, n_heldout: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut crate::sampling::rng(seed));
    let n_heldout = n_heldout.min(n);
    let mut heldout = perm[..n_heldout].to_vec();
    let mut fit = perm[n_heldout..].to_vec();
    heldout.sort_unstable();
    fit.sort_unstable();
    (fit, heldout)
}

/// The seed of the held-out split (fixed: every shard of a run, and every run on the same data, gets
/// the same thresholds).
pub const SPLIT_SEED: u64 = 0x00D5_EED5;

/// The shard files of a dataset folder: those its `manifest.json` lists, or every
/// `shard-*.safetensors` in name order when there is no manifest (yet).
pub fn dataset_shards(dir: &Path) -> Result<Vec<PathBuf>, OodError> {
    let data_err = |reason: String| OodError::Data {
        dir: dir.display().to_string(),
        reason,
    };
    let manifest = dir.join("manifest.json");
    if manifest.is_file() {
        let text = std::fs::read_to_string(&manifest).map_err(|e| data_err(e.to_string()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| data_err(format!("manifest.json: {e}")))?;
        let files: Vec<PathBuf> = v["shards"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|s| s["file"].as_str())
                    .map(|f| dir.join(f))
                    .collect()
            })
            .unwrap_or_default();
        if files.is_empty() {
            return Err(data_err("manifest.json lists no shards".into()));
        }
        return Ok(files);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| data_err(e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("shard-") && n.ends_with(".safetensors"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(data_err(
            "no manifest.json and no shard-*.safetensors".into(),
        ));
    }
    Ok(files)
}

/// Every raw training ξ of a dataset folder as stored (f32 values), in dataset order: the shards as
/// [`dataset_shards`] lists them, the samples in shard order.
pub fn read_dataset_xi(dir: &Path) -> Result<Vec<[f64; XI_LEN]>, OodError> {
    let shards = dataset_shards(dir)?;
    let per_shard: Vec<Vec<[f64; XI_LEN]>> = shards
        .par_iter()
        .map(|p| read_shard_embodiments(p))
        .collect::<Result<_, _>>()?;
    Ok(per_shard.into_iter().flatten().collect())
}

fn normalized(raw: &[[f64; XI_LEN]], limits: &NominalLimits) -> Points {
    let rows: Vec<[f64; XI_LEN]> = raw.iter().map(|xi| normalize_raw_xi(xi, limits)).collect();
    Points::from_rows(&rows)
}

/// Every training ξ of a dataset folder, normalized.
pub fn load_training_xi(dir: &Path, limits: &NominalLimits) -> Result<Points, OodError> {
    Ok(normalized(&read_dataset_xi(dir)?, limits))
}

/// Fit the classifier on raw training ξ in dataset order: every ξ normalized, a seeded held-out part
/// ([`SPLIT_SEED`]) for the thresholds. The same rows in the same order give the same classifier, bit
/// for bit, whether they come from the shards or from a training-ξ file.
pub fn fit_raw(raw: &[[f64; XI_LEN]], limits: &NominalLimits) -> Result<OodClassifier, OodError> {
    let all = normalized(raw, limits);
    let n = all.len();
    let (fit, heldout) = split_heldout(n, heldout_size(n), SPLIT_SEED);
    OodClassifier::fit(all.select(&fit), &all.select(&heldout))
}

/// Fit the classifier on a dataset folder ([`read_dataset_xi`], then [`fit_raw`]).
pub fn fit_dataset(dir: &Path, limits: &NominalLimits) -> Result<OodClassifier, OodError> {
    fit_raw(&read_dataset_xi(dir)?, limits)
}

/// Fit the classifier on the training ξ a model card ships ([`TrainXiRef::load`]: hash and count
/// checked), the same classifier as [`fit_dataset`] on the dataset they were taken from.
pub fn fit_train_xi(r: &TrainXiRef, limits: &NominalLimits) -> Result<OodClassifier, OodError> {
    fit_raw(&r.load()?, limits)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn percentile_matches_numpy_linear() {
        // np.percentile([1, 2, 3, 4], 95) = 3.85; [5] -> 5; [0, 10] at 25 -> 2.5.
        assert!((percentile(&[4.0, 1.0, 3.0, 2.0], 95.0) - 3.85).abs() < 1e-12);
        assert_eq!(percentile(&[5.0], 95.0), 5.0);
        assert!((percentile(&[10.0, 0.0], 25.0) - 2.5).abs() < 1e-12);
    }

    #[test]
    fn distances_of_a_standard_gaussian() {
        // Standard normal data in 3-D: Mahalanobis ≈ Euclidean norm, thresholds near the χ(3)
        // 95th percentile (2.80).
        let mut r = crate::sampling::rng(1);
        let normal = rand_distr::StandardNormal;
        let mut draw = |n: usize| {
            let data: Vec<f64> = (0..3 * n).map(|_| r.sample::<f64, _>(normal)).collect();
            Points::new(3, data).unwrap()
        };
        let train = draw(20_000);
        let heldout = draw(4000);
        let clf = OodClassifier::fit(train, &heldout).unwrap();
        let x = [1.0, 2.0, -2.0];
        assert!(
            (clf.mahalanobis(&x) - 3.0).abs() < 0.1,
            "{}",
            clf.mahalanobis(&x)
        );
        let t = clf.thresholds();
        assert!((t.mahalanobis - 2.80).abs() < 0.1, "{t:?}");
        assert!(!clf.classify(&[0.1, 0.0, 0.2]).ood);
        assert!(clf.classify(&[4.0, 0.0, 0.0]).ood);
    }

    #[test]
    fn knn_is_the_mean_of_the_k_nearest() {
        // Points on a line at 0, 1, ..., 9: from 0.2 the five nearest are 0, 1, 2, 3, 4.
        let rows: Vec<[f64; 2]> = (0..10)
            .map(|i| [i as f64, if i % 2 == 0 { 0.0 } else { 1e-3 }])
            .collect();
        let heldout = Points::from_rows(&[[0.5, 0.0], [3.5, 0.0]]);
        let clf = OodClassifier::fit(Points::from_rows(&rows), &heldout).unwrap();
        let expected = [0.2f64, 0.8, 1.8, 2.8, 3.8]
            .iter()
            .enumerate()
            .map(|(i, dx)| (dx * dx + if i % 2 == 1 { 1e-6 } else { 0.0 }).sqrt())
            .sum::<f64>()
            / 5.0;
        assert!((clf.knn(&[0.2, 0.0]) - expected).abs() < 1e-12);
    }

    #[test]
    fn normalization_maps_the_nominal_limits_to_plus_minus_one() {
        let limits = deft_core::Robot::panda().unwrap().limits;
        let x = normalize_xi(&Embodiment::nominal(&limits), &limits);
        for j in 0..DOF {
            assert!((x[j] + 1.0).abs() < 1e-12);
            assert!((x[DOF + j] - 1.0).abs() < 1e-12);
            assert!((x[2 * DOF + j] + 1.0).abs() < 1e-12);
            assert!((x[3 * DOF + j] - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn split_is_a_partition() {
        let (fit, ho) = split_heldout(100, heldout_size(100), 3);
        assert_eq!(ho.len(), 10);
        let mut all: Vec<usize> = fit.iter().chain(&ho).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        assert_eq!(split_heldout(100, 10, 3), (fit, ho));
        assert_eq!(heldout_size(120_000), 2000);
        assert_eq!(heldout_size(5), 2);
    }
}
