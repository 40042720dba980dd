//! The noise schedule and the scheduler steps (skip-aware DDPM posterior, DDIM), exactly as the Python
//! reference sampler (`models/train/deft_train/sampler.py`) computes them: arithmetic in f64, the state
//! stored as f32 (the ONNX input type) after each step.
//!
//! Few-step pitfall (diffusers, January 2023): when skipping, the previous timestep is `t − stride`,
//! never `t − 1`, and α_t is `ᾱ_t / ᾱ_prev`.

/// Why a step count or a scheduler name is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScheduleError {
    #[error("inference steps must be in [1, {train_steps}], got {steps}")]
    StepsOutOfRange { steps: usize, train_steps: usize },
    #[error("unknown scheduler `{name}`: expected ddpm or ddim")]
    UnknownScheduler { name: String },
}

/// Which update rule moves a sample from t to t − stride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scheduler {
    /// DDPM posterior with the "fixed small" variance; draws noise at every step with t > 0.
    Ddpm,
    /// DDIM with stochasticity `eta` (0: deterministic).
    Ddim { eta: f64 },
}

impl std::str::FromStr for Scheduler {
    type Err = ScheduleError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ddpm" => Ok(Scheduler::Ddpm),
            "ddim" => Ok(Scheduler::Ddim { eta: 0.0 }),
            other => Err(ScheduleError::UnknownScheduler {
                name: other.to_string(),
            }),
        }
    }
}

impl Scheduler {
    /// Whether the step at timestep `t` consumes noise.
    pub fn needs_noise(self, t: i64) -> bool {
        match self {
            Scheduler::Ddpm => t > 0,
            Scheduler::Ddim { eta } => eta > 0.0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Scheduler::Ddpm => "ddpm",
            Scheduler::Ddim { .. } => "ddim",
        }
    }
}

/// Descending "leading" timesteps: `(K − 1 − i) · (N / K)` for i = 0..K.
pub fn inference_timesteps(
    num_train_timesteps: usize,
    k: usize,
) -> Result<Vec<i64>, ScheduleError> {
    let stride = inference_stride(num_train_timesteps, k)?;
    Ok((0..k).map(|i| ((k - 1 - i) * stride) as i64).collect())
}

/// `N / K` (integer division); K must be in 1..=N.
pub fn inference_stride(num_train_timesteps: usize, k: usize) -> Result<usize, ScheduleError> {
    if k == 0 || k > num_train_timesteps {
        return Err(ScheduleError::StepsOutOfRange {
            steps: k,
            train_steps: num_train_timesteps,
        });
    }
    Ok(num_train_timesteps / k)
}

/// ᾱ table and the step rules.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub alphas_cumprod: Vec<f64>,
    /// ᾱ used when the previous timestep is negative (the clean end).
    pub final_alpha_cumprod: f64,
    pub ddpm_variance_min: f64,
}

impl Schedule {
    pub fn num_train_timesteps(&self) -> usize {
        self.alphas_cumprod.len()
    }

    fn alpha_cumprod(&self, t: i64) -> f64 {
        if t < 0 {
            self.final_alpha_cumprod
        } else {
            // Timesteps come from `inference_timesteps`, always < N; clamp defensively.
            self.alphas_cumprod[(t as usize).min(self.alphas_cumprod.len() - 1)]
        }
    }

    /// One update of `x` in place, from `t` to `t_prev`, given the clamped and inpainted x̂0 and the
    /// step's noise (required when `scheduler.needs_noise(t)`; ignored otherwise).
    pub fn step(
        &self,
        scheduler: Scheduler,
        x: &mut [f32],
        x0_hat: &[f32],
        t: i64,
        t_prev: i64,
        noise: Option<&[f32]>,
    ) {
        let a_t = self.alpha_cumprod(t);
        let a_p = self.alpha_cumprod(t_prev);
        match scheduler {
            Scheduler::Ddpm => {
                let alpha = a_t / a_p;
                let beta = 1.0 - alpha;
                let c_x0 = a_p.sqrt() * beta / (1.0 - a_t);
                let c_xt = alpha.sqrt() * (1.0 - a_p) / (1.0 - a_t);
                let std = ((1.0 - a_p) / (1.0 - a_t) * beta)
                    .max(self.ddpm_variance_min)
                    .sqrt();
                let noise = noise.filter(|_| t > 0);
                for i in 0..x.len() {
                    let mut v = c_x0 * x0_hat[i] as f64 + c_xt * x[i] as f64;
                    if let Some(n) = noise {
                        v += std * n[i] as f64;
                    }
                    x[i] = v as f32;
                }
            }
            Scheduler::Ddim { eta } => {
                let sigma = eta * ((1.0 - a_p) / (1.0 - a_t)).sqrt() * (1.0 - a_t / a_p).sqrt();
                let c_eps = (1.0 - a_p - sigma * sigma).max(0.0).sqrt();
                let noise = noise.filter(|_| eta > 0.0);
                for i in 0..x.len() {
                    let x0 = x0_hat[i] as f64;
                    let eps = (x[i] as f64 - a_t.sqrt() * x0) / (1.0 - a_t).sqrt();
                    let mut v = a_p.sqrt() * x0 + c_eps * eps;
                    if let Some(n) = noise {
                        v += sigma * n[i] as f64;
                    }
                    x[i] = v as f32;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cosine(n: usize) -> Schedule {
        // squaredcos_cap_v2, as the card's schedule.
        let f = |t: f64| {
            ((t / n as f64 + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let mut ac = Vec::new();
        let mut prod = 1.0;
        for i in 0..n {
            let beta = (1.0 - f(i as f64 + 1.0) / f(i as f64)).min(0.999);
            prod *= 1.0 - beta;
            ac.push(prod);
        }
        Schedule {
            alphas_cumprod: ac,
            final_alpha_cumprod: 1.0,
            ddpm_variance_min: 1e-20,
        }
    }

    #[test]
    fn timesteps_skip_by_stride() {
        assert_eq!(
            inference_timesteps(100, 5).unwrap(),
            vec![80, 60, 40, 20, 0]
        );
        assert_eq!(inference_timesteps(100, 25).unwrap().len(), 25);
        assert_eq!(inference_timesteps(100, 100).unwrap()[0], 99);
        assert_eq!(
            inference_timesteps(100, 0),
            Err(ScheduleError::StepsOutOfRange {
                steps: 0,
                train_steps: 100
            })
        );
        let e = inference_timesteps(100, 101).unwrap_err();
        assert_eq!(
            e.to_string(),
            "inference steps must be in [1, 100], got 101"
        );
        assert_eq!(
            "euler".parse::<Scheduler>(),
            Err(ScheduleError::UnknownScheduler {
                name: "euler".into()
            })
        );
    }

    #[test]
    fn last_step_returns_x0_and_ddim_is_exact_on_consistent_inputs() {
        let s = cosine(100);
        // At t = 0 with prev < 0 (ᾱ_prev = 1), DDPM returns x̂0 exactly (no noise at t = 0).
        let x0 = vec![0.3f32, -0.7, 0.1];
        let mut x = vec![1.0f32, 2.0, -1.0];
        s.step(Scheduler::Ddpm, &mut x, &x0, 0, -4, None);
        for (a, b) in x.iter().zip(&x0) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
        // DDIM from x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε lands on sqrt(ᾱ_p) x0 + sqrt(1 − ᾱ_p) ε.
        let (t, tp) = (60i64, 40i64);
        let eps = [0.5f64, -1.2, 0.8];
        let (at, ap) = (s.alphas_cumprod[60], s.alphas_cumprod[40]);
        let mut xt: Vec<f32> = (0..3)
            .map(|i| (at.sqrt() * x0[i] as f64 + (1.0 - at).sqrt() * eps[i]) as f32)
            .collect();
        s.step(Scheduler::Ddim { eta: 0.0 }, &mut xt, &x0, t, tp, None);
        for i in 0..3 {
            let want = ap.sqrt() * x0[i] as f64 + (1.0 - ap).sqrt() * eps[i];
            assert!((xt[i] as f64 - want).abs() < 1e-5);
        }
    }

    #[test]
    fn ddpm_uses_the_skip_aware_alpha() {
        let s = cosine(100);
        // With stride 20 the posterior mean uses α = ᾱ_t / ᾱ_{t−20}, not 1 − β_t.
        let x0 = vec![0.0f32];
        let mut x = vec![1.0f32];
        s.step(Scheduler::Ddpm, &mut x, &x0, 60, 40, None);
        let (at, ap) = (s.alphas_cumprod[60], s.alphas_cumprod[40]);
        let alpha = at / ap;
        let want = alpha.sqrt() * (1.0 - ap) / (1.0 - at);
        assert!((x[0] as f64 - want).abs() < 1e-6);
        let single = (1.0 - (1.0 - s.alphas_cumprod[60] / s.alphas_cumprod[59])).sqrt()
            * (1.0 - s.alphas_cumprod[59])
            / (1.0 - at);
        assert!(
            (x[0] as f64 - single).abs() > 1e-3,
            "must differ from the t−1 formula"
        );
    }
}
