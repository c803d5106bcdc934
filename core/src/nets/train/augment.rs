//! Training-time augmentation: of the log-mel features, and of the curve KeyNet reads.

use tch::Tensor;

use super::PartContext;
use crate::nets::config::{Augment, CurveAugment};
use crate::nets::data::Rng;

/// A log-mel gain of 1 (natural-log units) in normalised units, per band (`1 / std`).
pub(super) fn band_gain(ctx: &PartContext) -> Tensor {
    Tensor::from_slice(&ctx.norm.gain_per_band()).to_device(ctx.device)
}

/// Training-time augmentation of normalised features `[batch, len * rate, bands]`: a random gain
/// (a log-mel offset, `gain_band` per unit of gain), another microphone's response, Gaussian
/// noise and SpecAugment masks (masked cells read 0, the training mean).
pub(crate) fn augment(x: &Tensor, aug: &Augment, gain_band: &Tensor, rng: &mut Rng) -> Tensor {
    let size = x.size();
    let (b, t, f) = (size[0] as usize, size[1] as usize, size[2] as usize);
    let mut x = x.shallow_clone();
    if aug.gain > 0.0 {
        let g: Vec<f32> = (0..b)
            .map(|_| ((rng.unit() * 2.0 - 1.0) * aug.gain) as f32)
            .collect();
        let dev = x.device();
        x = x + Tensor::from_slice(&g).to_device(dev).view([b as i64, 1, 1]) * gain_band;
    }
    if aug.eq > 0.0 {
        let response = microphone(b, f, aug.eq, rng).to_device(x.device());
        x = x + response * gain_band;
    }
    if aug.noise > 0.0 {
        x = &x + rng.normal(&x) * aug.noise;
    }
    if (aug.time_masks > 0 && aug.time_mask > 0) || (aug.freq_masks > 0 && aug.freq_mask > 0) {
        let mut tm = vec![1f32; b * t];
        let mut fm = vec![1f32; b * f];
        for i in 0..b {
            for _ in 0..aug.time_masks {
                let w = rng.below(aug.time_mask + 1).min(t);
                let s = rng.below(t - w + 1);
                tm[i * t + s..i * t + s + w].fill(0.0);
            }
            for _ in 0..aug.freq_masks {
                let w = rng.below(aug.freq_mask + 1).min(f);
                let s = rng.below(f - w + 1);
                fm[i * f + s..i * f + s + w].fill(0.0);
            }
        }
        let dev = x.device();
        x = x
            * Tensor::from_slice(&tm)
                .to_device(dev)
                .view([b as i64, t as i64, 1])
            * Tensor::from_slice(&fm)
                .to_device(dev)
                .view([b as i64, 1, f as i64]);
    }
    x
}

/// `[batch, 1, bands]` log-mel offsets of random microphones: per chunk, three cosines across the
/// bands (a tilt, a bump, a ripple) weighted uniformly in `+-eq`.
fn microphone(batch: usize, bands: usize, eq: f64, rng: &mut Rng) -> Tensor {
    let mut offsets = vec![0f32; batch * bands];
    for row in offsets.chunks_exact_mut(bands) {
        let weights: Vec<f64> = (0..3).map(|_| (rng.unit() * 2.0 - 1.0) * eq).collect();
        for (band, v) in row.iter_mut().enumerate() {
            let at = std::f64::consts::PI * (band as f64 + 0.5) / bands as f64;
            *v = (weights.iter().enumerate())
                .map(|(k, w)| w * (at * (k + 1) as f64).cos())
                .sum::<f64>() as f32;
        }
    }
    Tensor::from_slice(&offsets).view([batch as i64, 1, bands as i64])
}

/// KeyNet's training curve: the truth `[batch, len, channels]` (normalised) made to look decoded:
/// noise, then Gaussian smoothing, the motion shrunk towards the mean, a small shift in time.
pub(super) fn degrade_curve(v: &Tensor, aug: &CurveAugment, rng: &mut Rng) -> Tensor {
    let size = v.size();
    let (b, n, c) = (size[0], size[1], size[2]);
    let mut x = if aug.noise > 0.0 {
        v + rng.normal(v) * aug.noise
    } else {
        v.shallow_clone()
    };
    let sigma = aug.smooth * rng.unit();
    if sigma > 0.25 {
        let kernel: Vec<f32> = crate::controls::gaussian_kernel(sigma)
            .into_iter()
            .map(|w| w as f32)
            .collect();
        let radius = (kernel.len() / 2) as i64;
        let total: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
        let weight = Tensor::from_slice(&kernel)
            .view([1, 1, 2 * radius + 1])
            .to_device(v.device());
        // Zero padding is the training mean: the chunk's ends ease towards rest.
        x = x
            .permute([0, 2, 1])
            .reshape([b * c, 1, n])
            .conv1d(&weight, None::<Tensor>, [1], [radius], [1], 1)
            .reshape([b, c, n])
            .permute([0, 2, 1]);
    }
    if aug.shrink < 1.0 {
        x = x * (aug.shrink + (1.0 - aug.shrink) * rng.unit());
    }
    if aug.shift > 0 {
        let s = rng.below(2 * aug.shift + 1) as i64 - aug.shift as i64;
        if s != 0 {
            x = x.roll([s], [1]);
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind};

    use super::*;

    fn sine(frames: i64) -> Tensor {
        (Tensor::arange(frames, (Kind::Float, Device::Cpu)) * 0.7)
            .sin()
            .view([1, frames, 1])
    }

    #[test]
    fn a_microphone_shifts_each_chunk_by_a_smooth_curve_over_the_bands_of_its_own() {
        let aug = Augment {
            gain: 0.0,
            noise: 0.0,
            time_masks: 0,
            time_mask: 0,
            freq_masks: 0,
            freq_mask: 0,
            eq: 0.35,
        };
        let (b, t, f) = (4i64, 6i64, 40i64);
        let x = Tensor::zeros([b, t, f], (Kind::Float, Device::Cpu));
        let gain = Tensor::ones([f], (Kind::Float, Device::Cpu));
        let y = augment(&x, &aug, &gain, &mut Rng(3));
        let rows: Vec<Vec<f32>> = (0..b)
            .map(|i| Vec::<f32>::try_from(y.get(i).get(0)).unwrap())
            .collect();
        for (i, row) in (0..b).zip(&rows) {
            // The same offset at every time step of the chunk.
            let last = Vec::<f32>::try_from(y.get(i).get(t - 1)).unwrap();
            assert_eq!(row, &last);
            // Within the three weights' reach, and smooth: neighbouring bands close.
            assert!(row.iter().all(|v| v.abs() <= 3.0 * 0.35 + 1e-6), "{row:?}");
            let steps = row.windows(2).map(|w| (w[1] - w[0]).abs());
            assert!(steps.fold(0f32, f32::max) < 0.1, "{row:?}");
            assert!(row.iter().any(|v| v.abs() > 0.01), "a response, not flat");
        }
        assert_ne!(rows[0], rows[1], "each chunk its own microphone");
        // Off: the features pass unchanged.
        let off = Augment { eq: 0.0, ..aug };
        assert!(augment(&x, &off, &gain, &mut Rng(3)).equal(&x));
    }

    #[test]
    fn a_degraded_curve_is_smaller_and_smoother_and_no_augmentation_keeps_it() {
        let v = sine(64);
        let none = CurveAugment {
            smooth: 0.0,
            shrink: 1.0,
            noise: 0.0,
            shift: 0,
        };
        let same = degrade_curve(&v, &none, &mut Rng(1));
        assert!(same.allclose(&v, 1e-6, 1e-6, false));
        let strong = CurveAugment {
            smooth: 3.0,
            shrink: 0.5,
            noise: 0.0,
            shift: 0,
        };
        // Draws until the smoothing applies (sigma above a quarter frame).
        let mut rng = Rng(7);
        let d = degrade_curve(&v, &strong, &mut rng);
        let amplitude = |t: &Tensor| f64::try_from(t.abs().max()).unwrap();
        let roughness = |t: &Tensor| {
            let n = t.size()[1];
            let dd = t.narrow(1, 2, n - 2) - t.narrow(1, 1, n - 2) * 2.0 + t.narrow(1, 0, n - 2);
            f64::try_from(dd.abs().mean(Kind::Float)).unwrap()
        };
        assert!(amplitude(&d) < amplitude(&v));
        assert!(
            roughness(&d) < 0.9 * roughness(&v),
            "{} vs {}",
            roughness(&d),
            roughness(&v)
        );
        assert_eq!(d.size(), v.size());
    }
}
