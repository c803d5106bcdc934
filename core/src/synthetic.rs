//! A small synthetic character, for tests and the demo where no real data is at hand. Everything
//! made here is SYNTHETIC: tone "syllables" rather than speech, and controller curves computed from
//! the audio by fixed rules. It exercises the whole pipeline; it says nothing about quality on
//! real animation.

use crate::formats::units::{CurveType, Units};
use std::collections::BTreeMap;
use std::f64::consts::TAU;

use crate::controls::gaussian_smooth;
use crate::curve::{self, Key, Reduction};

/// Sample rate of the synthetic audio (the features' rate, so no resampling is involved).
pub const SAMPLE_RATE: u32 = 16_000;

/// The channels of the synthetic character, in order. The brow rises on the emphasised (high,
/// loud) syllables, as real brows do, so the audio predicts it; the eyelid drifts on a slow sine
/// of random phase that the audio does not carry (only sadness lowers it), so it exercises the
/// fallback to the emotion pose. The last one never moves (it tests that constant channels are
/// dropped).
pub const CHANNELS: [&str; 6] = [
    "jaw_ctrl.translateY",
    "mouth_ctrl.wide",
    "tongue_ctrl.up",
    "brow_ctrl.raise",
    "eye_ctrl.lid",
    "head_ctrl.rotateY",
];

/// One synthetic shot: audio and its animation.
#[derive(Debug, Clone)]
pub struct Shot {
    pub audio: Vec<f32>,
    pub fps: f64,
    pub start_frame: i64,
    pub emotion: BTreeMap<String, f64>,
    /// Per channel (in [`CHANNELS`] order): its animator-style keys and its value at every frame.
    pub channels: Vec<(String, Vec<Key>, Vec<f64>)>,
}

impl Shot {
    /// The shot's animation as an `audio2rig-anim` (keys and samples per channel).
    pub fn anim(&self) -> crate::formats::anim::Anim {
        let n = self.channels.first().map_or(0, |c| c.2.len()) as i64;
        crate::formats::anim::Anim {
            fps: self.fps,
            start_frame: self.start_frame,
            end_frame: self.start_frame + n - 1,
            channels: self
                .channels
                .iter()
                .map(|(name, keys, samples)| crate::formats::anim::AnimChannel {
                    name: name.clone(),
                    keys: keys.clone(),
                    samples: samples.clone(),
                })
                .collect(),
            // The synthetic rig as a Maya scene with the default units would publish it.
            units: Some(Units::default()),
            curve_types: self
                .channels
                .iter()
                .map(|(name, _, _)| (name.clone(), CurveType::guess(name)))
                .collect(),
        }
    }
}

/// A deterministic generator (SplitMix64): the same seed always gives the same shot.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A syllable: a voiced stretch with a pitch and a "vowel" (how much energy sits high).
struct Syllable {
    start: f64,
    end: f64,
    pitch: f64,
    brightness: f64,
    loudness: f64,
}

impl Syllable {
    /// The syllable's loudness at `time`: raised-cosine attack and release, 30 ms each.
    fn envelope(&self, time: f64) -> f64 {
        if time < self.start || time >= self.end {
            return 0.0;
        }
        let edge = 0.03f64.min((self.end - self.start) / 2.0);
        let a = ((time - self.start) / edge).min(1.0);
        let r = ((self.end - time) / edge).min(1.0);
        self.loudness * (0.5 - 0.5 * (std::f64::consts::PI * a.min(r)).cos())
    }
}

/// How one synthetic character animates the same speech: a SYNTHETIC cast's members differ in
/// these, as a show's characters differ in their animators' habits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Multiplies the jaw's opening.
    pub jaw: f64,
    /// Keys only on every `on`th frame from the shot's start (1: on 1s, 2: on 2s).
    pub on: u32,
    /// The lip corner habit: how much the mouth widens with the jaw, beside its own law.
    pub corner: f64,
}

impl Default for Style {
    /// The demo's character: the jaw as it is, on 1s, no corner habit.
    fn default() -> Self {
        Style {
            jaw: 1.0,
            on: 1,
            corner: 0.0,
        }
    }
}

/// The two members of the SYNTHETIC cast of the tests and the cast benchmark: ann opens her jaw
/// half as far as [`Style::default`], on 1s; bob 1.6 times as far, on 2s, and widens his mouth
/// with it.
pub const ANN: (&str, Style) = (
    "ann",
    Style {
        jaw: 0.5,
        on: 1,
        corner: 0.0,
    },
);
pub const BOB: (&str, Style) = (
    "bob",
    Style {
        jaw: 1.6,
        on: 2,
        corner: 0.4,
    },
);

/// Makes a shot of `seconds` of synthetic "speech" with its animation at `fps`. `sadness` in 0..1
/// lowers the brows and shrinks the mouth, so that emotion conditioning has something to learn.
pub fn shot(seed: u64, seconds: f64, fps: f64, start_frame: i64, sadness: f64) -> Shot {
    styled_shot(seed, seconds, fps, start_frame, sadness, &Style::default())
}

/// [`shot`], animated in `style` (the same seed gives the same audio whatever the style).
pub fn styled_shot(
    seed: u64,
    seconds: f64,
    fps: f64,
    start_frame: i64,
    sadness: f64,
    style: &Style,
) -> Shot {
    let mut rng = Rng(seed);
    let syllables = syllables(&mut rng, seconds);
    let audio = audio(&syllables, seconds, &mut rng);
    let n_frames = (seconds * fps).floor() as usize;
    let mut raw = controls(&syllables, n_frames, fps, seed, sadness);
    let jaw = std::mem::take(&mut raw[0]);
    raw[1] = raw[1]
        .iter()
        .zip(&jaw)
        .map(|(w, j)| w + style.corner * j)
        .collect();
    raw[0] = jaw.iter().map(|j| style.jaw * j).collect();
    let channels = CHANNELS
        .iter()
        .zip(raw)
        .map(|(name, values)| {
            let sigma = if name.starts_with("brow") { 3.0 } else { 1.5 };
            let smoothed = gaussian_smooth(&values, sigma);
            // The animator's keys, and the curve they make (the truth an animator would publish).
            let keys = Reduction {
                prominence: 0.02,
                tolerance: 0.01,
            }
            .reduce(&smoothed, start_frame as f64);
            let keys = on_frames(keys, &smoothed, start_frame, style.on);
            let samples = curve::sample(&keys, start_frame as f64, n_frames);
            (name.to_string(), keys, samples)
        })
        .collect();
    let mut emotion = BTreeMap::new();
    if sadness > 0.0 {
        emotion.insert("sad".to_string(), sadness);
    }
    Shot {
        audio,
        fps,
        start_frame,
        emotion,
        channels,
    }
}

/// Keys moved onto every `on`th frame from `start_frame` (their values read from `dense` there,
/// slopes kept); two landing on one frame keep the first. On 1s: as they are.
fn on_frames(keys: Vec<Key>, dense: &[f64], start_frame: i64, on: u32) -> Vec<Key> {
    if on <= 1 {
        return keys;
    }
    let on = i64::from(on);
    let last = dense.len().saturating_sub(1) as i64;
    let mut out: Vec<Key> = Vec::with_capacity(keys.len());
    for mut k in keys {
        let at = ((k.frame as i64 - start_frame + on / 2) / on * on).min(last / on * on);
        if out
            .last()
            .is_some_and(|p| p.frame as i64 == start_frame + at)
        {
            continue;
        }
        k.frame = (start_frame + at) as f64;
        k.value = dense[at as usize];
        out.push(k);
    }
    out
}

/// The syllables of `seconds` of "speech", with short pauses and now and then a longer one.
fn syllables(rng: &mut Rng, seconds: f64) -> Vec<Syllable> {
    let mut syllables = Vec::new();
    let mut t = rng.range(0.1, 0.4);
    while t < seconds - 0.3 {
        let len = rng.range(0.12, 0.35);
        syllables.push(Syllable {
            start: t,
            end: (t + len).min(seconds),
            pitch: rng.range(110.0, 220.0),
            brightness: rng.range(0.0, 1.0),
            loudness: rng.range(0.4, 1.0),
        });
        // Pauses between syllables, now and then a longer one between "words".
        t += len
            + if rng.range(0.0, 1.0) < 0.25 {
                rng.range(0.3, 0.7)
            } else {
                rng.range(0.03, 0.12)
            };
    }
    syllables
}

/// The syllables' sound at [`SAMPLE_RATE`], over a little noise.
fn audio(syllables: &[Syllable], seconds: f64, rng: &mut Rng) -> Vec<f32> {
    let n_samples = (seconds * SAMPLE_RATE as f64) as usize;
    let mut audio = vec![0f32; n_samples];
    for s in syllables {
        let from = (s.start * SAMPLE_RATE as f64) as usize;
        let to = ((s.end * SAMPLE_RATE as f64) as usize).min(n_samples);
        for (i, sample) in audio.iter_mut().enumerate().take(to).skip(from) {
            let time = i as f64 / SAMPLE_RATE as f64;
            let env = s.envelope(time);
            // Harmonics of the pitch; bright syllables weight the upper ones (around 2-3 kHz).
            let mut v = 0.0;
            for h in 1..=16 {
                let f = s.pitch * h as f64;
                let low = (-((f - 600.0) / 400.0).powi(2)).exp();
                let high = (-((f - 2400.0) / 600.0).powi(2)).exp();
                v += ((1.0 - s.brightness) * low + s.brightness * high) * (TAU * f * time).sin();
            }
            *sample = (0.25 * env * v) as f32;
        }
    }
    // A little noise floor so silence is not digital zero.
    for sample in &mut audio {
        *sample += (rng.range(-1.0, 1.0) * 1e-3) as f32;
    }
    audio
}

/// Each channel's value at every frame (in [`CHANNELS`] order), before the animator's smoothing.
fn controls(
    syllables: &[Syllable],
    n_frames: usize,
    fps: f64,
    seed: u64,
    sadness: f64,
) -> [Vec<f64>; 6] {
    // The animation lags the sound slightly and is smoothed like an animator's curve.
    let frame_time = |i: usize| (i as f64 + 0.5) / fps;
    let at = |time: f64, f: &dyn Fn(&Syllable, f64) -> f64| -> f64 {
        syllables.iter().map(|s| f(s, time)).fold(0.0, f64::max)
    };
    let open = |time: f64| at(time - 0.02, &|s, t| s.envelope(t));
    let wide = |time: f64| at(time - 0.02, &|s, t| s.envelope(t) * s.brightness);
    let tongue = |time: f64| {
        at(time, &|s, t| {
            s.envelope(t) * (1.0 - s.brightness) * (s.pitch - 110.0) / 110.0
        })
    };
    // Emphasis: the syllables pitched above 160 Hz, by how high and loud, a little later than
    // the sound; the brow follows it slowly (more smoothing below).
    let emphasis = |time: f64| {
        at(time - 0.06, &|s, t| {
            s.envelope(t) * ((s.pitch - 160.0) / 60.0).clamp(0.0, 1.0)
        })
    };
    let mouth_scale = 1.0 - 0.4 * sadness;
    [
        (0..n_frames)
            .map(|i| 0.8 * mouth_scale * open(frame_time(i)))
            .collect(),
        (0..n_frames)
            .map(|i| 0.6 * mouth_scale * wide(frame_time(i)))
            .collect(),
        (0..n_frames).map(|i| 0.5 * tongue(frame_time(i))).collect(),
        (0..n_frames)
            .map(|i| 0.3 + 0.3 * emphasis(frame_time(i)) - 0.25 * sadness)
            .collect(),
        (0..n_frames)
            .map(|i| {
                0.5 + 0.12 * (TAU * frame_time(i) / 2.3 + 1.7 * seed as f64).sin() - 0.2 * sadness
            })
            .collect(),
        vec![0.0; n_frames],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shots_are_deterministic_and_animated() {
        let a = shot(7, 4.0, 24.0, 1001, 0.0);
        let b = shot(7, 4.0, 24.0, 1001, 0.0);
        assert_eq!(a.audio, b.audio);
        assert_eq!(a.channels.len(), CHANNELS.len());
        let jaw = &a.channels[0].2;
        assert_eq!(jaw.len(), 96);
        assert!(
            jaw.iter().cloned().fold(0.0, f64::max) > 0.2,
            "the jaw opens"
        );
        assert!(
            a.channels[5].2.iter().all(|&v| v == 0.0),
            "the head never moves"
        );
        assert_ne!(shot(8, 4.0, 24.0, 1001, 0.0).audio, a.audio);
    }

    #[test]
    fn the_brow_rises_on_emphasis_and_the_lid_ignores_the_audio() {
        let a = shot(7, 8.0, 24.0, 0, 0.0);
        let brow = &a.channels[3].2;
        let (lo, hi) = brow
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        assert!(hi - lo > 0.05, "the brow moves: {lo}..{hi}");
        // Where the jaw is shut for a while (silence), the brow is back at rest.
        let jaw = &a.channels[0].2;
        let rest = (0..jaw.len()).filter(|&i| jaw[i] < 1e-3).map(|i| brow[i]);
        assert!(rest.fold(0.0, f64::max) < lo + 0.6 * (hi - lo));
        // Two shots with different audio share the lid's law but not its phase.
        let b = shot(8, 8.0, 24.0, 0, 0.0);
        assert_ne!(a.channels[4].2, b.channels[4].2);
    }

    #[test]
    fn styles_change_the_jaw_the_corner_and_the_keying_not_the_audio() {
        let plain = shot(9, 6.0, 24.0, 1001, 0.0);
        let style = Style {
            jaw: 1.5,
            on: 2,
            corner: 0.3,
        };
        let styled = styled_shot(9, 6.0, 24.0, 1001, 0.0, &style);
        assert_eq!(plain.audio, styled.audio);
        let peak = |s: &Shot, c: usize| s.channels[c].2.iter().cloned().fold(0.0, f64::max);
        assert!(peak(&styled, 0) > 1.3 * peak(&plain, 0));
        assert!(peak(&styled, 1) > peak(&plain, 1) + 0.05);
        // On 2s: every key sits an even number of frames from the start (not so on 1s).
        for (_, keys, _) in &styled.channels {
            assert!(keys.iter().all(|k| (k.frame as i64 - 1001) % 2 == 0));
        }
        assert!(
            plain.channels[0]
                .1
                .iter()
                .any(|k| (k.frame as i64 - 1001) % 2 == 1)
        );
    }

    #[test]
    fn sadness_lowers_the_brows() {
        let mean = |s: &Shot| s.channels[3].2.iter().sum::<f64>() / s.channels[3].2.len() as f64;
        assert!(mean(&shot(1, 4.0, 24.0, 0, 1.0)) < mean(&shot(1, 4.0, 24.0, 0, 0.0)) - 0.2);
    }

    #[test]
    fn smoothing_keeps_a_constant_and_spreads_a_spike() {
        assert!(
            gaussian_smooth(&[2.0; 9], 2.0)
                .iter()
                .all(|v| (v - 2.0).abs() < 1e-12)
        );
        let spike = gaussian_smooth(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 1.0);
        assert!(spike[3] < 1.0 && spike[2] > 0.0 && (spike[2] - spike[4]).abs() < 1e-12);
    }
}
