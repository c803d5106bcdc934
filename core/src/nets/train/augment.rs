//! Training-time augmentation: of the log-mel features, and of the curve KeyNet reads.

use tch::{Device, Kind, Tensor};

use super::PartContext;
use crate::audio::MelConfig;
use crate::nets::config::{Augment, CurveAugment};
use crate::nets::data::Rng;
use crate::nets::features::FeatureNorm;

/// What augmentation needs of the features' normalisation, as tensors on the training device.
pub(crate) struct Bands {
    /// A log-mel gain of 1 (natural-log units) in normalised units, per band (`1 / std`).
    gain: Tensor,
    /// The per-band mean and standard deviation that normalised the features (`FeatureNorm`).
    mean: Tensor,
    std: Tensor,
    /// Seconds per feature sub-step (a frame over the feature rate).
    step: f64,
}

impl Bands {
    pub(crate) fn new(norm: &FeatureNorm, fps: f64, device: Device) -> Self {
        let t = |v: &[f32]| Tensor::from_slice(v).to_device(device);
        Bands {
            gain: t(&norm.gain_per_band()),
            mean: t(&norm.mean),
            std: t(&norm.std),
            step: 1.0 / (fps * norm.rate as f64),
        }
    }

    pub(crate) fn shallow_clone(&self) -> Self {
        Bands {
            gain: self.gain.shallow_clone(),
            mean: self.mean.shallow_clone(),
            std: self.std.shallow_clone(),
            step: self.step,
        }
    }
}

pub(super) fn bands(ctx: &PartContext) -> Bands {
    Bands::new(ctx.norm, ctx.character.fps, ctx.device)
}

/// Training-time augmentation of normalised features `[batch, len * rate, bands]`: another voice
/// (its formants moved), another room
/// (a reverberant tail), a random gain (a log-mel offset), another microphone's response,
/// Gaussian noise and SpecAugment masks (masked cells read 0, the training mean).
pub(crate) fn augment(x: &Tensor, aug: &Augment, bands: &Bands, rng: &mut Rng) -> Tensor {
    let size = x.size();
    let (b, t, f) = (size[0] as usize, size[1] as usize, size[2] as usize);
    let mut x = x.shallow_clone();
    if aug.warp > 0.0 {
        x = voice(&x, aug, bands, rng);
    }
    if aug.reverb > 0.0 {
        x = room(&x, aug, bands, rng);
    }
    let gain_band = &bands.gain;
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

/// Power a reverberant tail falls by, to its end (60 dB: the reverberation time's definition).
const TAIL_DECAY: f64 = 1e-6;
/// The longest tail, in seconds, whatever the reverberation time (the taps cost time).
const MAX_TAIL_S: f64 = 1.0;

/// Another room: per chunk, a diffuse tail on the mel power. A reverberation time uniform within
/// 0.1 s and `aug.reverb`, and the tail's energy against the direct sound's uniform within -15
/// and 0 dB; the power decays exponentially, and the tail of a chunk's first sub-steps, whose
/// sound came before it, is missing.
fn room(x: &Tensor, aug: &Augment, bands: &Bands, rng: &mut Rng) -> Tensor {
    let size = x.size();
    let (b, t, f) = (size[0], size[1], size[2]);
    let taps = ((aug.reverb.min(MAX_TAIL_S) / bands.step).ceil() as i64).clamp(1, t);
    let mut kernel = vec![0f32; (b * (taps + 1)) as usize];
    for row in kernel.chunks_exact_mut(taps as usize + 1) {
        let rt60 = 0.1 + rng.unit() * (aug.reverb - 0.1).max(0.0);
        let ratio = 10f64.powf(-1.5 * rng.unit());
        let d = TAIL_DECAY.powf(bands.step / rt60);
        // Cross-correlation order: the direct sound last, the tail's oldest tap first.
        let tail: Vec<f64> = (1..=taps).map(|k| d.powi(k as i32)).collect();
        let total: f64 = tail.iter().sum();
        for (k, h) in tail.iter().enumerate() {
            row[taps as usize - 1 - k] = (ratio * h / total) as f32;
        }
        row[taps as usize] = 1.0;
    }
    let dev = x.device();
    let weight = Tensor::from_slice(&kernel)
        .to_device(dev)
        .view([b, 1, 1, taps + 1])
        .expand([b, f, 1, taps + 1], false)
        .reshape([b * f, 1, taps + 1]);
    let power = (x * &bands.std + &bands.mean).exp();
    let heard = power
        .permute([0, 2, 1])
        .reshape([1, b * f, t])
        .constant_pad_nd([taps, 0])
        .conv1d(&weight, None::<Tensor>, [1], [0], [1], b * f)
        .reshape([b, f, t])
        .permute([0, 2, 1]);
    ((heard.log() - &bands.mean) / &bands.std).to_kind(Kind::Float)
}

/// Another voice (vocal tract length perturbation): per chunk, every frequency scaled by a factor
/// uniform within 1 +- `aug.warp`, so that what sat at f sits at factor x f. Each band reads the
/// log-mel where its centre frequency over the factor falls (linear between bands, the end bands
/// held beyond the range).
fn voice(x: &Tensor, aug: &Augment, bands: &Bands, rng: &mut Rng) -> Tensor {
    let size = x.size();
    let (b, f) = (size[0], size[2] as usize);
    let mel = MelConfig {
        n_mels: f,
        ..MelConfig::default()
    };
    // `[batch, source band, band]`: each column the weights band j reads its sources with.
    let mut weights = vec![0f32; b as usize * f * f];
    for w in weights.chunks_exact_mut(f * f) {
        let factor = 1.0 + (rng.unit() * 2.0 - 1.0) * aug.warp;
        for j in 0..f {
            let at = mel.band_at_hz(mel.band_centre_hz(j) / factor);
            let at = at.clamp(0.0, (f - 1) as f64);
            let k = at.floor() as usize;
            let frac = at - k as f64;
            w[k * f + j] += (1.0 - frac) as f32;
            if k + 1 < f {
                w[(k + 1) * f + j] += frac as f32;
            }
        }
    }
    let w = Tensor::from_slice(&weights)
        .to_device(x.device())
        .view([b, f as i64, f as i64]);
    let log_mel = x * &bands.std + &bands.mean;
    ((log_mel.bmm(&w) - &bands.mean) / &bands.std).to_kind(Kind::Float)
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

    /// Bands normalised by mean 0 and std 1 (normalised = natural-log units), 25 fps x 4
    /// sub-steps: 10 ms a step.
    fn unit_bands(bands: usize) -> Bands {
        let norm = FeatureNorm {
            rate: 4,
            floor: -23.0,
            per_take: false,
            bands,
            mean: vec![0.0; bands],
            std: vec![1.0; bands],
        };
        Bands::new(&norm, 25.0, Device::Cpu)
    }

    /// Every augmentation off.
    fn nothing() -> Augment {
        Augment {
            gain: 0.0,
            noise: 0.0,
            time_masks: 0,
            time_mask: 0,
            freq_masks: 0,
            freq_mask: 0,
            eq: 0.0,
            reverb: 0.0,
            warp: 0.0,
        }
    }

    #[test]
    fn another_voice_moves_a_formant_by_its_factor_and_keeps_a_flat_spectrum() {
        let aug = Augment {
            warp: 0.2,
            ..nothing()
        };
        let (b, t, f) = (4i64, 3i64, 80usize);
        let mel = MelConfig::default();
        // One formant: band 40 (about 1.7 kHz) loud, the others at -5.
        let mut cells = vec![-5f32; b as usize * t as usize * f];
        for row in cells.chunks_exact_mut(f) {
            row[40] = 0.0;
        }
        let x = Tensor::from_slice(&cells).view([b, t, f as i64]);
        let y = augment(&x, &aug, &unit_bands(f), &mut Rng(9));
        // Each chunk's factor: the one draw per chunk that the voice takes.
        let mut rng = Rng(9);
        let factors: Vec<f64> = (0..b)
            .map(|_| 1.0 + (rng.unit() * 2.0 - 1.0) * aug.warp)
            .collect();
        for i in 0..b {
            let row: Vec<f32> = Vec::try_from(y.get(i).get(0)).unwrap();
            // The same voice at every step of the chunk, nothing louder than the formant.
            assert_eq!(row, Vec::<f32>::try_from(y.get(i).get(t - 1)).unwrap());
            assert!(
                row.iter().all(|&v| (-5.0 - 1e-4..=1e-4).contains(&v)),
                "{row:?}"
            );
            // The peak's centre of mass, in Hz over the formant's: the chunk's factor.
            let weight: Vec<f64> = row.iter().map(|&v| f64::from(v) + 5.0).collect();
            let centre = weight
                .iter()
                .enumerate()
                .map(|(j, w)| j as f64 * w)
                .sum::<f64>()
                / weight.iter().sum::<f64>();
            let hz = |band: f64| {
                let (k, frac) = (band.floor() as usize, band.fract());
                mel.band_centre_hz(k) * (1.0 - frac) + mel.band_centre_hz(k + 1) * frac
            };
            let factor = hz(centre) / mel.band_centre_hz(40);
            assert!(
                (factor - factors[i as usize]).abs() < 0.005,
                "{factor} {factors:?}"
            );
        }
        assert!(
            factors.windows(2).all(|w| (w[0] - w[1]).abs() > 0.01),
            "each chunk its own voice: {factors:?}"
        );
        // A flat spectrum stays flat, whatever the factor.
        let flat = Tensor::full([b, t, f as i64], -2.0, (Kind::Float, Device::Cpu));
        let y = augment(&flat, &aug, &unit_bands(f), &mut Rng(9));
        assert!(y.allclose(&flat, 1e-5, 1e-5, false));
        let off = Augment { warp: 0.0, ..aug };
        assert!(augment(&x, &off, &unit_bands(f), &mut Rng(9)).equal(&x));
    }

    #[test]
    fn another_room_adds_a_decaying_tail_after_each_sound() {
        let aug = Augment {
            reverb: 0.6,
            ..nothing()
        };
        // Silence (ln power -10) with one loud sub-step (ln power 0) at step 20 of 200.
        let (b, t, f) = (3i64, 200i64, 2i64);
        let mut cells = vec![-10f32; (b * t * f) as usize];
        for i in 0..b {
            for band in 0..f {
                cells[((i * t + 20) * f + band) as usize] = 0.0;
            }
        }
        let x = Tensor::from_slice(&cells).view([b, t, f]);
        let y = augment(&x, &aug, &unit_bands(f as usize), &mut Rng(5));
        let mut tails = Vec::new();
        for i in 0..b {
            let band0: Vec<f32> = Vec::try_from(y.get(i).select(1, 0)).unwrap();
            // Before the sound, only the silence's own tail: at most doubling its power (0 dB),
            // and growing from the chunk's start, where the sound before it is missing.
            let before = &band0[..20];
            assert_eq!(before[0], -10.0);
            assert!(before.iter().all(|&v| v < -10.0 + 2f32.ln()), "{before:?}");
            assert!(before.windows(2).all(|w| w[1] >= w[0]), "{before:?}");
            // The direct sound keeps its level (the silence's tail is negligible beside it).
            assert!(band0[20].abs() < 1e-3, "{}", band0[20]);
            // After it a tail above the silence, falling step by step.
            let tail = &band0[21..60];
            assert!(tail[0] > -10.0 + 0.5, "{tail:?}");
            assert!(tail.windows(2).all(|w| w[1] <= w[0] + 1e-5), "{tail:?}");
            // The same room in every band of the chunk.
            let band1: Vec<f32> = Vec::try_from(y.get(i).select(1, 1)).unwrap();
            assert_eq!(band0, band1);
            tails.push(band0[30]);
        }
        assert!(
            tails[0] != tails[1] && tails[1] != tails[2],
            "each chunk its own room"
        );
        let off = Augment { reverb: 0.0, ..aug };
        assert!(augment(&x, &off, &unit_bands(f as usize), &mut Rng(5)).equal(&x));
    }

    #[test]
    fn a_microphone_shifts_each_chunk_by_a_smooth_curve_over_the_bands_of_its_own() {
        let aug = Augment {
            eq: 0.35,
            ..nothing()
        };
        let (b, t, f) = (4i64, 6i64, 40i64);
        let x = Tensor::zeros([b, t, f], (Kind::Float, Device::Cpu));
        let gain = unit_bands(f as usize);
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
