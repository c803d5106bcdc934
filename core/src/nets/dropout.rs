//! Training-time randomness drawn from a training run's own generator instead of libtorch's
//! global one, so that networks can train on threads side by side and still give the same
//! weights for the same seed and `threads` (libtorch's generator is one for the process: threads
//! drawing from it at once would take each other's numbers in whatever order they ran). Another
//! `threads` changes libtorch's reductions, and with them the weights.

use std::cell::RefCell;

use tch::Tensor;

use super::data::Rng;

/// Where a forward pass draws its dropout masks.
pub enum Dropout<'a> {
    /// No dropout (inference, scoring).
    Off,
    /// Training: masks from this generator.
    On(&'a RefCell<Rng>),
}

impl Dropout<'_> {
    /// Inverted dropout: each element kept with probability `1 - p` and scaled by `1 / (1 - p)`.
    pub fn apply(&self, x: &Tensor, p: f64) -> Tensor {
        match self {
            Dropout::On(rng) if p > 0.0 => {
                let u = rng.borrow_mut().uniform(x);
                x * u.ge(p).to_kind(x.kind()) * (1.0 / (1.0 - p))
            }
            _ => x.shallow_clone(),
        }
    }
}

impl Rng {
    /// A tensor shaped like `like` (its kind and device) of uniform draws in [0, 1).
    pub fn uniform(&mut self, like: &Tensor) -> Tensor {
        let n = like.numel();
        // 24 bits: every f32 in [0, 1) that step apart.
        let v: Vec<f32> = (0..n)
            .map(|_| (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
            .collect();
        Tensor::from_slice(&v)
            .view(like.size().as_slice())
            .to_kind(like.kind())
            .to_device(like.device())
    }

    /// A tensor shaped like `like` of standard normal draws (Box-Muller).
    pub fn normal(&mut self, like: &Tensor) -> Tensor {
        let n = like.numel();
        let mut v = Vec::with_capacity(n + 1);
        while v.len() < n {
            // 1 - unit() is in (0, 1]: the logarithm stays finite.
            let r = (-2.0 * (1.0 - self.unit()).ln()).sqrt();
            let a = std::f64::consts::TAU * self.unit();
            v.push((r * a.cos()) as f32);
            v.push((r * a.sin()) as f32);
        }
        v.truncate(n);
        Tensor::from_slice(&v)
            .view(like.size().as_slice())
            .to_kind(like.kind())
            .to_device(like.device())
    }
}

/// The generator of a network's dropout masks, as a [`RefCell`] that [`Dropout::On`] borrows.
pub fn generator(seed: u64) -> RefCell<Rng> {
    RefCell::new(Rng(seed))
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind};

    use super::*;

    #[test]
    fn dropout_keeps_about_one_minus_p_scaled_and_repeats_for_a_seed() {
        let x = Tensor::ones([200, 50], (Kind::Float, Device::Cpu));
        let g = generator(9);
        let y = Dropout::On(&g).apply(&x, 0.25);
        let kept = f64::try_from(y.ne(0.0).to_kind(Kind::Float).mean(Kind::Float)).unwrap();
        assert!((kept - 0.75).abs() < 0.02, "kept {kept}");
        // Kept elements are scaled so that the mean stays.
        let scaled = f64::try_from(y.max()).unwrap();
        assert!((scaled - 1.0 / 0.75).abs() < 1e-6);
        // The same seed draws the same mask; off leaves the input alone.
        assert!(y.equal(&Dropout::On(&generator(9)).apply(&x, 0.25)));
        assert!(Dropout::Off.apply(&x, 0.25).equal(&x));
    }

    #[test]
    fn normal_draws_have_mean_zero_and_unit_variance() {
        let like = Tensor::zeros([20_001], (Kind::Float, Device::Cpu));
        let z = Rng(3).normal(&like);
        assert_eq!(z.size(), vec![20_001]);
        let mean = f64::try_from(z.mean(Kind::Float)).unwrap();
        let std = f64::try_from(z.std(true)).unwrap();
        assert!(
            mean.abs() < 0.03 && (std - 1.0).abs() < 0.03,
            "{mean} {std}"
        );
    }
}
