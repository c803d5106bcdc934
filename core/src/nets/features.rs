//! The networks' audio input: the take's log-mel, computed once, sampled `rate` times per
//! animation frame (linear interpolation between mel frames), clamped from below and normalised
//! per band with the training statistics.

use serde::{Deserialize, Serialize};

use crate::audio::{LogMel, MelConfig, MelExtractor};
use crate::dataset::Take;
use crate::{Error, Result};

/// Sub-frame log-mel, row-major `[frames * rate][bands]`.
///
/// Sub-step `j` of animation frame `i` sits at `offset + (i + (j + 0.5) / rate) / fps` seconds
/// into the audio (the sub-steps of a frame are centred on the frame's centre, the convention of
/// [`crate::audio::frame_windows`]); it reads the mel frames either side of that time, linearly
/// weighted. Outside the audio reads as silence (`floor`).
pub fn subframe_mel(
    mel: &LogMel,
    fps: f64,
    frames: usize,
    offset_seconds: f64,
    rate: usize,
    floor: f32,
) -> Vec<f32> {
    let bands = mel.bands;
    let available = mel.frames.min(mel.data.len() / bands.max(1));
    let mut out = Vec::with_capacity(frames * rate * bands);
    let silent = vec![floor; bands];
    // A mel frame's bands, or silence outside the audio; whole rows, so that the loop over the
    // bands below is a plain loop over two slices (a take's features are 10-20 million values).
    let row = |t: i64| -> &[f32] {
        if t < 0 || t as usize >= available {
            &silent
        } else {
            &mel.data[t as usize * bands..(t as usize + 1) * bands]
        }
    };
    for i in 0..frames {
        for j in 0..rate {
            let time = offset_seconds + (i as f64 + (j as f64 + 0.5) / rate as f64) / fps;
            let pos = time * mel.frames_per_second;
            if !pos.is_finite() {
                out.extend_from_slice(&silent);
                continue;
            }
            let base = pos.floor();
            let frac = (pos - base) as f32;
            let t = base as i64;
            let (a, b) = (row(t), row(t.saturating_add(1)));
            out.extend(
                a.iter()
                    .zip(b)
                    .map(|(&a, &b)| a.max(floor) * (1.0 - frac) + b.max(floor) * frac),
            );
        }
    }
    out
}

/// A take's sub-frame log-mel on its own frame axis (`None` for a take without audio), not yet
/// normalised.
pub fn take_features(take: &Take, rate: usize, floor: f32) -> Result<Option<Vec<f32>>> {
    if take.audio.is_empty() {
        return Ok(None);
    }
    let mel = take.log_mel()?;
    Ok(Some(subframe_mel(
        &mel,
        take.fps,
        take.frame_count(),
        take.audio_offset_seconds(),
        rate,
        floor,
    )))
}

/// The log-mel of 16 kHz mono audio with the project's feature settings.
pub fn log_mel(audio: &[f32]) -> Result<LogMel> {
    Ok(MelExtractor::new(&MelConfig::default())?.compute(audio))
}

/// Per-band statistics of the training features, stored in the bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureNorm {
    pub rate: usize,
    pub floor: f32,
    /// Each take normalised by its own statistics (the stored ones are then unused).
    #[serde(default)]
    pub per_take: bool,
    pub bands: usize,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl FeatureNorm {
    /// Mean and standard deviation per band over every sub-step of the given feature sequences.
    pub fn fit(features: &[&[f32]], bands: usize, rate: usize, floor: f32) -> Result<Self> {
        if bands == 0 {
            return Err(Error::Invalid("features have no bands".into()));
        }
        let mut sum = vec![0f64; bands];
        let mut sq = vec![0f64; bands];
        let mut n = 0usize;
        for f in features {
            for row in f.chunks_exact(bands) {
                for (b, &v) in row.iter().enumerate() {
                    sum[b] += f64::from(v);
                    sq[b] += f64::from(v) * f64::from(v);
                }
                n += 1;
            }
        }
        if n == 0 {
            return Err(Error::Invalid(
                "no audio to compute feature statistics from".into(),
            ));
        }
        let mean: Vec<f32> = sum.iter().map(|s| (s / n as f64) as f32).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .map(|(s, &m)| ((s / n as f64 - f64::from(m).powi(2)).max(0.0).sqrt() as f32).max(1e-3))
            .collect();
        Ok(FeatureNorm {
            rate,
            floor,
            per_take: false,
            bands,
            mean,
            std,
        })
    }

    /// Normalises features in place (with the take's own statistics when `per_take`).
    pub fn apply(&self, features: &mut [f32]) {
        if self.per_take {
            if let Ok(own) = FeatureNorm::fit(&[&*features], self.bands, self.rate, self.floor) {
                for row in features.chunks_exact_mut(self.bands) {
                    for ((v, m), s) in row.iter_mut().zip(&own.mean).zip(&own.std) {
                        *v = (*v - m) / s;
                    }
                }
            }
            return;
        }
        for row in features.chunks_exact_mut(self.bands) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }

    /// The natural-log gain offset `g` expressed per band in normalised units (`g / std`).
    pub fn gain_per_band(&self) -> Vec<f32> {
        self.std.iter().map(|s| 1.0 / s).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(frames: usize, bands: usize) -> LogMel {
        LogMel {
            frames,
            bands,
            data: (0..frames * bands)
                .map(|x| (x / bands) as f32 + 0.01 * (x % bands) as f32)
                .collect(),
            frames_per_second: 100.0,
            floor: -23.0,
        }
    }

    #[test]
    fn sub_steps_interpolate_between_mel_frames() {
        let mel = ramp(100, 2);
        // 25 fps, rate 4: frame 0's sub-steps at 5, 15, 25, 35 ms -> mel positions 0.5 .. 3.5.
        let f = subframe_mel(&mel, 25.0, 2, 0.0, 4, -50.0);
        assert_eq!(f.len(), 2 * 4 * 2);
        let band0: Vec<f32> = f.chunks(2).map(|r| r[0]).collect();
        for (got, want) in band0.iter().zip([0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5]) {
            assert!((got - want).abs() < 1e-5, "{band0:?}");
        }
        // Outside the audio: the floor; the floor also clamps quiet bands.
        let f = subframe_mel(&mel, 25.0, 1, -1.0, 1, 0.25);
        assert!(f.iter().all(|&v| v == 0.25));
        // Across the last mel frame (99): towards the floor, band by band; then the floor.
        let f = subframe_mel(&mel, 50.0, 2, 0.98, 2, -50.0);
        let want = [
            [98.5 * 1.0, 98.51],
            [99.0 * 0.5 + -50.0 * 0.5, 99.01 * 0.5 + -50.0 * 0.5],
            [-50.0, -50.0],
            [-50.0, -50.0],
        ];
        for (got, want) in f.chunks(2).zip(want) {
            assert!(
                (got[0] - want[0]).abs() < 1e-3 && (got[1] - want[1]).abs() < 1e-3,
                "{f:?}"
            );
        }
    }

    #[test]
    fn normalisation_gives_zero_mean_unit_std() {
        let mel = ramp(50, 3);
        let mut f = subframe_mel(&mel, 30.0, 10, 0.0, 2, -50.0);
        let norm = FeatureNorm::fit(&[&f], 3, 2, -50.0).unwrap();
        norm.apply(&mut f);
        let n = f.len() / 3;
        let mean: f32 = f.chunks(3).map(|r| r[1]).sum::<f32>() / n as f32;
        let var: f32 = f.chunks(3).map(|r| r[1] * r[1]).sum::<f32>() / n as f32;
        assert!(mean.abs() < 1e-4 && (var - 1.0).abs() < 1e-3);
    }
}
