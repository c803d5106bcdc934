//! Log-mel spectrogram. The conventions are listed in the module docs of [`crate::audio`].

use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{RealFftPlanner, RealToComplex};

use crate::error::{Error, Result};

/// Log-mel parameters. `Default` is the project's feature: 16 kHz, 80 bands, 25 ms Hann window
/// (400 samples) in a 512-point FFT, 10 ms hop, Slaney mel scale and area normalisation over
/// 0-8000 Hz, natural log of power floored at 1e-10.
#[derive(Debug, Clone, PartialEq)]
pub struct MelConfig {
    pub sample_rate: u32,
    pub n_fft: usize,
    pub win_length: usize,
    pub hop_length: usize,
    pub n_mels: usize,
    pub f_min: f64,
    pub f_max: f64,
    /// Mel power below this is clamped before the log; `ln(power_floor)` is the value of silence.
    pub power_floor: f32,
}

impl Default for MelConfig {
    fn default() -> Self {
        MelConfig {
            sample_rate: 16_000,
            n_fft: 512,
            win_length: 400,
            hop_length: 160,
            n_mels: 80,
            f_min: 0.0,
            f_max: 8_000.0,
            power_floor: 1e-10,
        }
    }
}

impl MelConfig {
    /// The log value of silence (and of everything at or below the floor).
    pub fn log_floor(&self) -> f32 {
        self.power_floor.ln()
    }

    /// Mel frames per second (100 for the default 10 ms hop).
    pub fn frames_per_second(&self) -> f64 {
        f64::from(self.sample_rate) / self.hop_length as f64
    }

    fn validate(&self) -> Result<()> {
        let bad = |why: &str| Err(Error::Invalid(format!("mel config: {why}: {self:?}")));
        if self.sample_rate == 0 || self.hop_length == 0 || self.n_mels == 0 {
            return bad("sample rate, hop and band count must be positive");
        }
        if self.n_fft < 2 || self.win_length == 0 || self.win_length > self.n_fft {
            return bad("need 0 < win_length <= n_fft and n_fft >= 2");
        }
        let nyquist = f64::from(self.sample_rate) / 2.0;
        if !(self.f_min >= 0.0 && self.f_min < self.f_max && self.f_max <= nyquist) {
            return bad("need 0 <= f_min < f_max <= sample_rate / 2");
        }
        if !(self.power_floor > 0.0 && self.power_floor.is_finite()) {
            return bad("power_floor must be positive and finite");
        }
        Ok(())
    }
}

/// A log-mel spectrogram, row-major `[frame][band]`. Frame `t` is centred on sample
/// `t * hop` (time `t / frames_per_second`).
#[derive(Debug, Clone, PartialEq)]
pub struct LogMel {
    pub frames: usize,
    pub bands: usize,
    pub data: Vec<f32>,
    /// Mel frames per second (100 by default).
    pub frames_per_second: f64,
    /// The value of a silent band, `ln(power_floor)`; used to pad outside the audio.
    pub floor: f32,
}

impl LogMel {
    /// The bands of frame `t`; panics if `t >= frames` like slice indexing.
    pub fn frame(&self, t: usize) -> &[f32] {
        &self.data[t * self.bands..(t + 1) * self.bands]
    }
}

/// One triangle, stored over its nonzero FFT bins only.
#[derive(Debug, Clone)]
struct Filter {
    first_bin: usize,
    weights: Vec<f32>,
}

/// Below this many frames per thread (about 40 s at 100 frames a second) `compute` stays on
/// one thread: a thread's start costs more than it saves.
const PARALLEL_FRAMES: usize = 4096;

/// Computes log-mel spectrograms. Holds the window, the sparse filterbank, the FFT plan and the
/// work buffers, so one extractor per thread does no per-frame allocation.
pub struct MelExtractor {
    config: MelConfig,
    window: Vec<f32>,
    filters: Vec<Filter>,
    fft: Arc<dyn RealToComplex<f32>>,
    frame: Vec<f32>,
    spectrum: Vec<Complex<f32>>,
    scratch: Vec<Complex<f32>>,
    power: Vec<f32>,
    /// Offset of the window's first sample from the frame centre (-200 by default).
    window_offset: isize,
}

impl std::fmt::Debug for MelExtractor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MelExtractor")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl MelExtractor {
    pub fn new(config: &MelConfig) -> Result<Self> {
        config.validate()?;
        let fft = RealFftPlanner::<f32>::new().plan_fft_forward(config.n_fft);
        let n_bins = config.n_fft / 2 + 1;
        // librosa centres a short window in the FFT frame: it starts (n_fft - win) / 2 into a
        // frame that starts n_fft / 2 before the centre. Only those win_length samples are
        // nonzero, and they go at the start of the FFT buffer: a circular shift changes the
        // phase of every bin but not its power.
        let window_offset =
            ((config.n_fft - config.win_length) / 2) as isize - (config.n_fft / 2) as isize;
        Ok(MelExtractor {
            window: hann_periodic(config.win_length),
            filters: slaney_filterbank(config),
            frame: fft.make_input_vec(),
            spectrum: fft.make_output_vec(),
            scratch: fft.make_scratch_vec(),
            power: vec![0.0; n_bins],
            fft,
            window_offset,
            config: config.clone(),
        })
    }

    pub fn config(&self) -> &MelConfig {
        &self.config
    }

    /// Number of mel frames for `len` samples: `1 + len / hop` (the last one centred at or
    /// before the end), 0 for no samples.
    pub fn frame_count(&self, len: usize) -> usize {
        if len == 0 {
            0
        } else {
            1 + len / self.config.hop_length
        }
    }

    /// The log-mel spectrogram of `samples` (at `config().sample_rate`). A long signal is cut
    /// into one run of frames per core: each frame depends on its samples alone, so the result
    /// is the same to the bit (a 30-minute take's features took a tenth of inference serially).
    pub fn compute(&mut self, samples: &[f32]) -> LogMel {
        self.compute_on(samples, crate::parallel::cores().min(8))
    }

    /// [`Self::compute`] on at most `threads` threads.
    pub fn compute_on(&mut self, samples: &[f32], threads: usize) -> LogMel {
        let frames = self.frame_count(samples.len());
        let bands = self.config.n_mels;
        let per = frames.div_ceil(threads.max(1)).max(PARALLEL_FRAMES);
        let data = if frames <= per {
            self.frames(samples, 0..frames)
        } else {
            let this = &*self;
            let runs: Vec<_> = (0..frames)
                .step_by(per)
                .map(|t0| t0..frames.min(t0 + per))
                .collect();
            crate::parallel::map_in_order(&runs, runs.len(), |_, run| {
                this.worker().frames(samples, run.clone())
            })
            .concat()
        };
        LogMel {
            frames,
            bands,
            data,
            frames_per_second: self.config.frames_per_second(),
            floor: self.config.log_floor(),
        }
    }

    /// The log-mel of frames `range`, bands of each frame in a row.
    fn frames(&mut self, samples: &[f32], range: std::ops::Range<usize>) -> Vec<f32> {
        let mut data = Vec::with_capacity(range.len() * self.config.n_mels);
        for t in range {
            self.power_spectrum(samples, t);
            self.mel_frame(&mut data);
        }
        data
    }

    /// An extractor of the same plan and filters with buffers of its own, for another thread.
    fn worker(&self) -> MelExtractor {
        MelExtractor {
            config: self.config.clone(),
            window: self.window.clone(),
            filters: self.filters.clone(),
            frame: self.fft.make_input_vec(),
            spectrum: self.fft.make_output_vec(),
            scratch: self.fft.make_scratch_vec(),
            power: vec![0.0; self.power.len()],
            fft: self.fft.clone(),
            window_offset: self.window_offset,
        }
    }

    /// |FFT|^2 of frame `t` into `self.power`, zeros outside the signal.
    fn power_spectrum(&mut self, samples: &[f32], t: usize) {
        let win = self.window.len();
        let start = (t * self.config.hop_length) as isize + self.window_offset;
        let (head, tail) = self.frame.split_at_mut(win);
        if start >= 0 && start as usize + win <= samples.len() {
            let src = &samples[start as usize..start as usize + win];
            for ((d, &s), &w) in head.iter_mut().zip(src).zip(&self.window) {
                *d = s * w;
            }
        } else {
            // Edge frames: zero padding outside the signal.
            for (n, (d, &w)) in head.iter_mut().zip(&self.window).enumerate() {
                let i = start + n as isize;
                *d = if i >= 0 && (i as usize) < samples.len() {
                    samples[i as usize] * w
                } else {
                    0.0
                };
            }
        }
        // realfft uses the input as scratch, so the tail is re-zeroed every frame.
        tail.fill(0.0);
        self.fft
            .process_with_scratch(&mut self.frame, &mut self.spectrum, &mut self.scratch)
            .expect("FFT buffers come from the plan they are used with");
        for (p, c) in self.power.iter_mut().zip(&self.spectrum) {
            *p = c.re * c.re + c.im * c.im;
        }
    }

    fn mel_frame(&self, out: &mut Vec<f32>) {
        let floor = self.config.power_floor;
        out.extend(self.filters.iter().map(|f| {
            let bins = &self.power[f.first_bin..f.first_bin + f.weights.len()];
            let e: f32 = bins.iter().zip(&f.weights).map(|(p, w)| p * w).sum();
            e.max(floor).ln()
        }));
    }
}

/// Periodic Hann (scipy `get_window('hann', n)`, librosa's default): `0.5 - 0.5 cos(2 pi k / n)`.
fn hann_periodic(n: usize) -> Vec<f32> {
    (0..n)
        .map(|k| {
            let x = std::f64::consts::TAU * k as f64 / n as f64;
            (0.5 - 0.5 * x.cos()) as f32
        })
        .collect()
}

impl MelConfig {
    /// The mel of the filterbank's corner `i` (fractional: band `j`'s centre is corner `j + 1`):
    /// `n_mels + 2` corners evenly spaced in mel over [f_min, f_max].
    fn corner_mel(&self, i: f64) -> f64 {
        let (lo, hi) = (hz_to_mel(self.f_min), hz_to_mel(self.f_max));
        lo + (hi - lo) * i / (self.n_mels + 1) as f64
    }

    /// Band `band`'s centre frequency in Hz.
    pub(crate) fn band_centre_hz(&self, band: usize) -> f64 {
        mel_to_hz(self.corner_mel(band as f64 + 1.0))
    }

    /// The fractional band whose centre would sit at `hz` (the inverse of
    /// [`Self::band_centre_hz`], outside 0..n_mels beyond the end bands).
    pub(crate) fn band_at_hz(&self, hz: f64) -> f64 {
        let (lo, hi) = (hz_to_mel(self.f_min), hz_to_mel(self.f_max));
        (hz_to_mel(hz) - lo) / (hi - lo) * (self.n_mels + 1) as f64 - 1.0
    }
}

/// Slaney's mel scale (Auditory Toolbox, librosa `htk=False`): linear below 1 kHz at 3 mel per
/// 200 Hz, logarithmic above with 27 mel per factor 6.4.
pub(crate) fn hz_to_mel(hz: f64) -> f64 {
    const F_SP: f64 = 200.0 / 3.0;
    const MIN_LOG_HZ: f64 = 1000.0;
    const MIN_LOG_MEL: f64 = MIN_LOG_HZ / F_SP;
    let logstep = 6.4f64.ln() / 27.0;
    if hz >= MIN_LOG_HZ {
        MIN_LOG_MEL + (hz / MIN_LOG_HZ).ln() / logstep
    } else {
        hz / F_SP
    }
}

pub(crate) fn mel_to_hz(mel: f64) -> f64 {
    const F_SP: f64 = 200.0 / 3.0;
    const MIN_LOG_HZ: f64 = 1000.0;
    const MIN_LOG_MEL: f64 = MIN_LOG_HZ / F_SP;
    let logstep = 6.4f64.ln() / 27.0;
    if mel >= MIN_LOG_MEL {
        MIN_LOG_HZ * (logstep * (mel - MIN_LOG_MEL)).exp()
    } else {
        F_SP * mel
    }
}

/// librosa's `filters.mel(htk=False, norm='slaney')`: `n_mels` triangles with corners at
/// `n_mels + 2` points evenly spaced in mel over [f_min, f_max], evaluated at the FFT bin
/// frequencies `k * sr / n_fft`, each scaled by `2 / (upper - lower corner in Hz)` so that
/// every triangle has the same area.
fn slaney_filterbank(c: &MelConfig) -> Vec<Filter> {
    let n_bins = c.n_fft / 2 + 1;
    let corners: Vec<f64> = (0..c.n_mels + 2)
        .map(|i| mel_to_hz(c.corner_mel(i as f64)))
        .collect();
    let bin_hz = f64::from(c.sample_rate) / c.n_fft as f64;
    (0..c.n_mels)
        .map(|m| {
            let (left, centre, right) = (corners[m], corners[m + 1], corners[m + 2]);
            let norm = 2.0 / (right - left);
            let weight = |k: usize| {
                let f = k as f64 * bin_hz;
                let rise = (f - left) / (centre - left);
                let fall = (right - f) / (right - centre);
                rise.min(fall).max(0.0) * norm
            };
            let nonzero: Vec<usize> = (0..n_bins).filter(|&k| weight(k) > 0.0).collect();
            match (nonzero.first(), nonzero.last()) {
                (Some(&a), Some(&b)) => Filter {
                    first_bin: a,
                    weights: (a..=b).map(|k| weight(k) as f32).collect(),
                },
                // A triangle narrower than a bin: no energy, so the band reads as the floor.
                _ => Filter {
                    first_bin: 0,
                    weights: Vec::new(),
                },
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_signal_on_threads_is_the_one_thread_result_to_the_bit() {
        let config = MelConfig::default();
        let mut mel = MelExtractor::new(&config).unwrap();
        // Three runs' worth of frames and a ragged end; a chirp so that no two frames match.
        let n = 3 * PARALLEL_FRAMES * config.hop_length + 1234;
        let samples: Vec<f32> = (0..n)
            .map(|i| {
                let t = i as f64 / config.sample_rate as f64;
                (0.3 * (t * (200.0 + 40.0 * t)).sin()) as f32
            })
            .collect();
        let frames = mel.frame_count(n);
        let serial = mel.frames(&samples, 0..frames);
        let threaded = mel.compute_on(&samples, 3);
        assert_eq!(threaded.frames, frames);
        assert!(threaded.data == serial, "the threaded log-mel differs");
    }

    #[test]
    fn mel_scale_round_trips_and_is_slaney() {
        for hz in [0.0, 100.0, 999.0, 1000.0, 4000.0, 8000.0] {
            assert!((mel_to_hz(hz_to_mel(hz)) - hz).abs() < 1e-9);
        }
        assert!((hz_to_mel(1000.0) - 15.0).abs() < 1e-12);
        assert!((hz_to_mel(6400.0) - 42.0).abs() < 1e-12);
    }

    #[test]
    fn filterbank_is_sparse_and_contiguous() {
        let c = MelConfig::default();
        let fb = slaney_filterbank(&c);
        assert_eq!(fb.len(), 80);
        for f in &fb {
            assert!(!f.weights.is_empty());
            assert!(f.weights.iter().all(|&w| w > 0.0));
            assert!(f.first_bin + f.weights.len() <= 257);
        }
        // Low triangles span a couple of bins, high ones dozens.
        assert!(fb[0].weights.len() <= 3);
        assert!(fb[79].weights.len() > 10);
    }

    #[test]
    fn rejects_bad_config() {
        let c = MelConfig {
            win_length: 600,
            ..MelConfig::default()
        };
        assert!(MelExtractor::new(&c).is_err());
        let c = MelConfig {
            f_max: 9000.0,
            ..MelConfig::default()
        };
        assert!(MelExtractor::new(&c).is_err());
    }
}
