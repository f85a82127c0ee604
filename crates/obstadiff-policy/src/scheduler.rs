//! DDPM and DDIM noise schedulers with diffusers' settings as used by Diffusion Policy:
//! "squaredcos_cap_v2" betas, ε-prediction (or, diffusers' `prediction_type = "sample"`,
//! the clean sequence), predicted `x0` clipped to `[−1, 1]`; DDPM with "fixed_small"
//! variance, DDIM with η = 0, `set_alpha_to_one` (the last step's `ᾱ_prev` is 1) and
//! "leading" timesteps `arange(N)·(K / N)` reversed, `K / N` by integer division.
//!
//! Pure Rust on `f32` slices: one sample per call, `x` is a flattened `[T, A]` sequence.

use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// `ᾱ(t) = cos²((t + 0.008) / 1.008 · π / 2)`.
fn alpha_bar(t: f64) -> f64 {
    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
        .cos()
        .powi(2)
}

/// What the network predicts (diffusers' `prediction_type`).
///
/// Both train to the same optimum (the posterior mean of `x0` given `x_k` and the
/// observations); they weight the diffusion steps differently. The ε-MSE weighs an error `δ`
/// in the implied `x0` by `ᾱ_k / (1 − ᾱ_k)`: about 0.02 at k = 90, 10⁴ at k = 0. The steps
/// at high noise, the only ones where the observation decides which way the trajectory
/// goes (lower down, `x_k` itself already shows it), thus count for almost nothing, and a
/// short run learns to denoise without looking at the observation. Predicting the clean
/// sequence weighs every step alike.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PredictionType {
    /// The added noise ε (Diffusion Policy's and the paper's choice).
    #[default]
    Epsilon,
    /// The clean action sequence `x0`.
    Sample,
}

/// The training noise schedule of `K` steps.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseSchedule {
    pub betas: Vec<f64>,
    /// `ᾱ_k = ∏_{i ≤ k} (1 − β_i)`.
    pub alphas_cumprod: Vec<f64>,
}

impl NoiseSchedule {
    /// `β_i = min(1 − ᾱ((i + 1)/K) / ᾱ(i/K), 0.999)`.
    pub fn squaredcos_cap_v2(k: usize) -> Result<Self> {
        if k == 0 {
            return Err(Error::Config(
                "num_train_timesteps must be at least 1".into(),
            ));
        }
        let betas: Vec<f64> = (0..k)
            .map(|i| {
                let (t1, t2) = (i as f64 / k as f64, (i + 1) as f64 / k as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
            })
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Ok(Self {
            betas,
            alphas_cumprod,
        })
    }

    pub fn num_train_timesteps(&self) -> usize {
        self.betas.len()
    }

    /// Forward process `x_k = √ᾱ_k·x0 + √(1 − ᾱ_k)·ε`, in place on `x0`.
    pub fn add_noise(&self, x0: &mut [f32], noise: &[f32], k: usize) {
        let a = self.alphas_cumprod[k];
        let (sa, sb) = (a.sqrt() as f32, (1.0 - a).sqrt() as f32);
        for (x, n) in x0.iter_mut().zip(noise) {
            *x = sa * *x + sb * n;
        }
    }

    /// `ᾱ` at `t`, or 1 for `t < 0` (`set_alpha_to_one`).
    fn alpha_prod(&self, t: isize) -> f64 {
        if t < 0 {
            1.0
        } else {
            self.alphas_cumprod[t as usize]
        }
    }

    /// The predicted `x0` (clipped to `[−1, 1]`) and ε from `x_t` and the network's output,
    /// as diffusers: ε of a sample prediction comes from the unclipped `x0`.
    fn predict(
        &self,
        x: &[f32],
        output: &[f32],
        t: usize,
        prediction: PredictionType,
    ) -> (Vec<f32>, Vec<f32>) {
        let a = self.alphas_cumprod[t];
        let (sa, sb) = (a.sqrt(), (1.0 - a).sqrt());
        let (x0, eps): (Vec<f32>, Vec<f32>) = match prediction {
            PredictionType::Epsilon => x
                .iter()
                .zip(output)
                .map(|(&x, &e)| (((x as f64 - sb * e as f64) / sa) as f32, e))
                .unzip(),
            PredictionType::Sample => x
                .iter()
                .zip(output)
                .map(|(&x, &x0)| (x0, ((x as f64 - sa * x0 as f64) / sb) as f32))
                .unzip(),
        };
        (x0.into_iter().map(|v| v.clamp(-1.0, 1.0)).collect(), eps)
    }

    /// "Leading" inference timesteps, descending: `(N − 1 − i)·(K / N)`.
    pub fn timesteps(&self, n: usize) -> Result<Vec<usize>> {
        let k = self.num_train_timesteps();
        if n == 0 || n > k {
            return Err(Error::Config(format!(
                "inference steps {n} must be in 1..={k}"
            )));
        }
        let ratio = k / n;
        Ok((0..n).rev().map(|i| i * ratio).collect())
    }
}

/// Which reverse process to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchedulerKind {
    Ddpm,
    Ddim,
}

/// A reverse process with `N` inference steps.
#[derive(Clone, Debug)]
pub struct Scheduler {
    pub schedule: NoiseSchedule,
    pub kind: SchedulerKind,
    pub prediction: PredictionType,
    /// Descending timesteps of one re-plan.
    pub timesteps: Vec<usize>,
}

impl Scheduler {
    pub fn new(
        schedule: NoiseSchedule,
        kind: SchedulerKind,
        prediction: PredictionType,
        inference_steps: usize,
    ) -> Result<Self> {
        let timesteps = schedule.timesteps(inference_steps)?;
        Ok(Self {
            schedule,
            kind,
            prediction,
            timesteps,
        })
    }

    /// One reverse step at `timesteps[index]` given the network's `output` (ε or `x0`, as
    /// `prediction`): `x` (`x_t`) becomes `x_{t − K/N}`. DDPM draws its noise from `rng`;
    /// DDIM (η = 0) is deterministic.
    pub fn step<R: rand::Rng + ?Sized>(
        &self,
        output: &[f32],
        index: usize,
        x: &mut [f32],
        rng: &mut R,
    ) {
        let t = self.timesteps[index];
        let k = self.schedule.num_train_timesteps();
        let prev = t as isize - (k / self.timesteps.len()) as isize;
        let a_t = self.schedule.alpha_prod(t as isize);
        let a_prev = self.schedule.alpha_prod(prev);
        let (x0, eps) = self.schedule.predict(x, output, t, self.prediction);
        match self.kind {
            SchedulerKind::Ddim => {
                let (sp, dir) = (a_prev.sqrt(), (1.0 - a_prev).sqrt());
                for ((x, &x0), &e) in x.iter_mut().zip(&x0).zip(&eps) {
                    *x = (sp * x0 as f64 + dir * e as f64) as f32;
                }
            }
            SchedulerKind::Ddpm => {
                let beta_t = 1.0 - a_t / a_prev;
                let c0 = a_prev.sqrt() * beta_t / (1.0 - a_t);
                let ct = (1.0 - beta_t).sqrt() * (1.0 - a_prev) / (1.0 - a_t);
                let sigma = if t > 0 {
                    ((1.0 - a_prev) / (1.0 - a_t) * beta_t).max(1e-20).sqrt()
                } else {
                    0.0
                };
                for (x, &x0) in x.iter_mut().zip(&x0) {
                    let z: f64 = if sigma > 0.0 {
                        rng.sample(StandardNormal)
                    } else {
                        0.0
                    };
                    *x = (c0 * x0 as f64 + ct * *x as f64 + sigma * z) as f32;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn alpha_bar_table_matches_closed_form() {
        let s = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        for k in 0..100 {
            // Without the 0.999 cap the product telescopes to ᾱ((k+1)/K)/ᾱ(0).
            let closed = alpha_bar((k + 1) as f64 / 100.0) / alpha_bar(0.0);
            if s.betas[..=k].iter().all(|&b| b < 0.999) {
                assert!((s.alphas_cumprod[k] - closed).abs() < 1e-12, "k = {k}");
            }
        }
        assert!((s.betas[99] - 0.999).abs() < 1e-12, "last beta is capped");
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn timesteps_are_leading_and_descending() {
        let s = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        assert_eq!(
            s.timesteps(100).unwrap(),
            (0..100).rev().collect::<Vec<_>>()
        );
        let t16 = s.timesteps(16).unwrap();
        assert_eq!((t16[0], t16[15], t16.len()), (90, 0, 16));
        assert!(s.timesteps(0).is_err() && s.timesteps(101).is_err());
    }

    #[test]
    fn ddim_step_with_true_noise_recovers_x0() {
        let s = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let x0: Vec<f32> = (0..112).map(|i| ((i as f32) * 0.37).sin() * 0.9).collect();
        let noise: Vec<f32> = (0..112).map(|_| rng.sample(StandardNormal)).collect();
        for n in [1usize, 10, 100] {
            let sched =
                Scheduler::new(s.clone(), SchedulerKind::Ddim, PredictionType::Epsilon, n).unwrap();
            // Noise at the last step (t = 0 for N = 100 is the final step → x0 exactly).
            let idx = n - 1;
            let t = sched.timesteps[idx];
            let mut x = x0.clone();
            s.add_noise(&mut x, &noise, t);
            sched.step(&noise, idx, &mut x, &mut rng);
            let err = x
                .iter()
                .zip(&x0)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(err < 1e-4, "N = {n}: err {err}");
        }
        // A middle step with the true ε lands on the forward marginal of the previous step.
        let sched =
            Scheduler::new(s.clone(), SchedulerKind::Ddim, PredictionType::Epsilon, 10).unwrap();
        let mut x = x0.clone();
        s.add_noise(&mut x, &noise, sched.timesteps[3]);
        sched.step(&noise, 3, &mut x, &mut rng);
        let mut expected = x0.clone();
        s.add_noise(&mut expected, &noise, sched.timesteps[4]);
        let err = x
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 1e-4, "middle step err {err}");
    }

    #[test]
    fn sample_prediction_with_the_true_x0_steps_like_the_true_noise() {
        let s = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let x0: Vec<f32> = (0..112).map(|i| ((i as f32) * 0.21).cos() * 0.8).collect();
        let noise: Vec<f32> = (0..112).map(|_| rng.sample(StandardNormal)).collect();
        for kind in [SchedulerKind::Ddim, SchedulerKind::Ddpm] {
            let by = |prediction| Scheduler::new(s.clone(), kind, prediction, 10).unwrap();
            let (eps_sched, x0_sched) = (by(PredictionType::Epsilon), by(PredictionType::Sample));
            for index in [0, 4, 9] {
                let mut x = x0.clone();
                s.add_noise(&mut x, &noise, eps_sched.timesteps[index]);
                let (mut a, mut b) = (x.clone(), x);
                eps_sched.step(&noise, index, &mut a, &mut ChaCha8Rng::seed_from_u64(5));
                x0_sched.step(&x0, index, &mut b, &mut ChaCha8Rng::seed_from_u64(5));
                let err = a
                    .iter()
                    .zip(&b)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f32::max);
                // ε from x0 divides by √(1 − ᾱ) (≈ 0.03 at t = 0): f32 rounding only.
                assert!(err < 1e-3, "{kind:?} index {index}: {err}");
            }
        }
    }

    #[test]
    fn ddpm_final_step_is_x0_and_noise_is_seeded() {
        let s = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        let sched =
            Scheduler::new(s.clone(), SchedulerKind::Ddpm, PredictionType::Epsilon, 100).unwrap();
        let x0 = vec![0.5f32; 14];
        let noise = vec![0.3f32; 14];
        let mut x = x0.clone();
        s.add_noise(&mut x, &noise, 0);
        sched.step(&noise, 99, &mut x, &mut ChaCha8Rng::seed_from_u64(0));
        assert!(x.iter().all(|v| (v - 0.5).abs() < 1e-4));
        let run = |seed| {
            let mut x = vec![0.1f32; 14];
            sched.step(&noise, 10, &mut x, &mut ChaCha8Rng::seed_from_u64(seed));
            x
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
