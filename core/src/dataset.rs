//! Takes as the learning core sees them: dense values and truth keys per channel, and the audio
//! aligned to the animation's frames. Built from the formats; knows nothing about folders.

use std::collections::BTreeMap;

use crate::audio::{Audio, LogMel, MelConfig, MelExtractor, frame_windows};
use crate::curve::{self, Key, Reduction};
use crate::formats::anim::Anim;
use crate::{Error, Result};

/// One shot's animation and audio.
#[derive(Debug, Clone)]
pub struct Take {
    pub name: String,
    /// The character the take is of (`publish.json`'s `character`; empty where unknown): a
    /// cast's condition picks its member by it.
    pub character: String,
    /// The manner the take was animated in (`publish.json`'s `manner`): a cast by manner's
    /// condition picks its member by it.
    pub manner: Option<String>,
    pub fps: f64,
    pub start_frame: i64,
    pub channels: Vec<String>,
    /// `[channel][frame]`, frame 0 at `start_frame`.
    pub values: Vec<Vec<f64>>,
    /// Truth keys per channel: the animator's where the data has them, else the reduction rule's.
    pub keys: Vec<Vec<Key>>,
    /// Whether some channel carries the animator's keys (two or more), not only the reduction
    /// rule's.
    pub animator_keys: bool,
    /// 16 kHz mono; empty for captures without sound.
    pub audio: Vec<f32>,
    /// The animation frame at which the audio starts.
    pub audio_start_frame: f64,
    pub emotion: BTreeMap<String, f64>,
}

impl Take {
    /// A take from an anim (validated here), its audio and its publish metadata.
    pub fn new(
        name: impl Into<String>,
        anim: &Anim,
        audio: Option<&Audio>,
        audio_start_frame: f64,
        emotion: BTreeMap<String, f64>,
    ) -> Result<Self> {
        let name = name.into();
        anim.validate()
            .map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        let n = anim.frame_count();
        let mut values = Vec::with_capacity(anim.channels.len());
        let mut keys = Vec::with_capacity(anim.channels.len());
        for channel in &anim.channels {
            let dense = if channel.samples.is_empty() {
                curve::sample(&channel.keys, anim.start_frame as f64, n)
            } else {
                channel.samples.clone()
            };
            let truth_keys = if channel.keys.is_empty() {
                Reduction::default().reduce(&dense, anim.start_frame as f64)
            } else {
                channel.keys.clone()
            };
            values.push(dense);
            keys.push(truth_keys);
        }
        Ok(Take {
            name,
            character: String::new(),
            manner: None,
            fps: anim.fps,
            start_frame: anim.start_frame,
            channels: anim.channels.iter().map(|c| c.name.clone()).collect(),
            values,
            keys,
            animator_keys: anim.channels.iter().any(|c| c.keys.len() >= 2),
            audio: audio.map(|a| a.samples.clone()).unwrap_or_default(),
            audio_start_frame,
            emotion,
        })
    }

    pub fn frame_count(&self) -> usize {
        self.values.first().map_or(0, Vec::len)
    }

    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels.iter().position(|c| c == name)
    }

    /// Seconds into the audio at which animation frame index 0 starts.
    pub fn audio_offset_seconds(&self) -> f64 {
        (self.start_frame as f64 - self.audio_start_frame) / self.fps
    }

    /// The take cut into `pieces` consecutive takes of (nearly) equal length, each with its
    /// frames, truth keys and the audio under them, named `NAME [i/n]`. A character's single
    /// shot is cut so that what holds a take out (the AudioNets, ridge's penalty) has one to
    /// hold out (docs/networks.md, "One shot").
    pub fn cut(&self, pieces: usize) -> Vec<Take> {
        let (frames, pieces) = (self.frame_count(), pieces.max(1));
        let per_second = f64::from(crate::audio::TARGET_RATE);
        let sample_at = |frame: f64| {
            let s = ((frame - self.audio_start_frame) / self.fps * per_second).round();
            (s.max(0.0) as usize).min(self.audio.len())
        };
        (0..pieces)
            .map(|p| {
                let (lo, hi) = (p * frames / pieces, (p + 1) * frames / pieces);
                let start = self.start_frame + lo as i64;
                let (first, last) = (start as f64, (self.start_frame + hi as i64) as f64);
                let (a, b) = (sample_at(first), sample_at(last));
                Take {
                    name: format!("{} [{}/{pieces}]", self.name, p + 1),
                    character: self.character.clone(),
                    manner: self.manner.clone(),
                    fps: self.fps,
                    start_frame: start,
                    channels: self.channels.clone(),
                    values: self.values.iter().map(|v| v[lo..hi].to_vec()).collect(),
                    keys: (self.keys.iter())
                        .map(|k| {
                            let inside = |k: &&Key| k.frame >= first && k.frame < last;
                            k.iter().filter(inside).copied().collect()
                        })
                        .collect(),
                    animator_keys: self.animator_keys,
                    audio: self.audio[a..b].to_vec(),
                    audio_start_frame: self.audio_start_frame + a as f64 / per_second * self.fps,
                    emotion: self.emotion.clone(),
                }
            })
            .collect()
    }

    /// The log-mel spectrogram of the take's audio.
    pub fn log_mel(&self) -> Result<LogMel> {
        Ok(MelExtractor::new(&MelConfig::default())?.compute(&self.audio))
    }

    /// Log-mel windows centred on every frame: `frames * (2 * context + 1) * bands` values.
    pub fn windows(&self, mel: &LogMel, context: usize) -> Vec<f32> {
        frame_windows(
            mel,
            self.fps,
            self.frame_count(),
            self.audio_offset_seconds(),
            context,
        )
    }
}

/// Per channel name: the mean over all frames of the takes that have it.
pub fn channel_means(takes: &[Take]) -> BTreeMap<String, f64> {
    let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for take in takes {
        for (name, values) in take.channels.iter().zip(&take.values) {
            let entry = sums.entry(name.clone()).or_default();
            entry.0 += values.iter().sum::<f64>();
            entry.1 += values.len();
        }
    }
    sums.into_iter()
        .map(|(name, (sum, n))| (name, sum / n.max(1) as f64))
        .collect()
}

/// A channel whose range over all takes stays below this never moves (FACEGOOD has channels that
/// drift by 5e-5: solver noise, not animation).
pub const STILL_RANGE: f64 = 1e-3;

/// The lowest and highest of `values` (infinities for none).
pub fn value_range(values: &[f64]) -> (f64, f64) {
    values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        })
}

/// Channels that move anywhere in the takes (the others are dropped: nothing to learn), in the
/// order of their first appearance.
pub fn moving_channels(takes: &[Take]) -> Vec<String> {
    let mut range: Vec<(String, f64, f64)> = Vec::new();
    for take in takes {
        for (name, values) in take.channels.iter().zip(&take.values) {
            let (lo, hi) = value_range(values);
            match range.iter_mut().find(|(n, _, _)| n == name) {
                Some(r) => {
                    r.1 = r.1.min(lo);
                    r.2 = r.2.max(hi);
                }
                None => range.push((name.clone(), lo, hi)),
            }
        }
    }
    range
        .into_iter()
        .filter(|(_, lo, hi)| hi - lo > STILL_RANGE)
        .map(|(n, _, _)| n)
        .collect()
}

#[cfg(test)]
mod tests {
    use crate::nets::testing::synthetic_take;

    #[test]
    fn a_cut_take_keeps_its_frames_keys_and_audio_in_place() {
        // The audio starts half a second before the animation.
        let take = synthetic_take(1, 5.0, 24.0, 1001, 0.0).unwrap();
        let mut take = take;
        take.audio_start_frame = 989.0;
        let pieces = take.cut(3);
        assert_eq!(pieces.len(), 3);
        assert_eq!(
            pieces.iter().map(|p| p.frame_count()).sum::<usize>(),
            take.frame_count()
        );
        let mut frame = 0;
        for (i, p) in pieces.iter().enumerate() {
            assert_eq!(p.name, format!("{} [{}/3]", take.name, i + 1));
            assert_eq!(p.start_frame, take.start_frame + frame as i64);
            for (c, values) in p.values.iter().enumerate() {
                assert_eq!(values[..], take.values[c][frame..frame + values.len()]);
                let (first, last) = (
                    p.start_frame as f64,
                    (p.start_frame + values.len() as i64) as f64,
                );
                assert!(p.keys[c].iter().all(|k| k.frame >= first && k.frame < last));
            }
            // The same sound sits under the same frame.
            let at = |t: &super::Take, f: f64| {
                let s = ((f - t.audio_start_frame) / t.fps * 16_000.0).round() as usize;
                t.audio[s]
            };
            let mid = p.start_frame as f64 + 10.0;
            assert_eq!(at(p, mid), at(&take, mid));
            frame += p.frame_count();
        }
        let keys = |t: &[super::Take]| t.iter().map(|p| p.keys[0].len()).sum::<usize>();
        assert_eq!(keys(&pieces), take.keys[0].len());
    }
}
