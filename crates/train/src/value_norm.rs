//! Running mean / variance of returns for value normalisation (MAPPO's
//! ValueNorm): critics predict normalised values; GAE works on
//! denormalised ones.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    pub mean: f64,
    pub var: f64,
    pub count: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        Self { mean: 0.0, var: 1.0, count: 1e-4 }
    }
}

impl ValueNorm {
    /// Merges a batch of returns (parallel-variance formula).
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = xs.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / n;
        let delta = mean - self.mean;
        let total = self.count + n;
        let m2 = self.var * self.count + var * n + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.var = m2 / total;
        self.count = total;
    }

    fn std(&self) -> f64 {
        (self.var + 1e-5).sqrt()
    }

    pub fn normalize(&self, x: f32) -> f32 {
        ((f64::from(x) - self.mean) / self.std()) as f32
    }

    pub fn denormalize(&self, x: f32) -> f32 {
        (f64::from(x) * self.std() + self.mean) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_moments_match_the_whole_sample() {
        let mut n = ValueNorm { mean: 0.0, var: 0.0, count: 0.0 };
        n.update(&[1.0, 2.0, 3.0]);
        n.update(&[10.0]);
        assert!((n.mean - 4.0).abs() < 1e-12);
        // population variance of 1, 2, 3, 10: (9 + 4 + 1 + 36) / 4 = 12.5
        assert!((n.var - 12.5).abs() < 1e-12);
        let x = 7.0;
        assert!((n.denormalize(n.normalize(x)) - x).abs() < 1e-5);
    }
}
