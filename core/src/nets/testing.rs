//! SYNTHETIC takes for tests, benchmarks and the demo (see [`crate::synthetic`]).

use crate::Result;
use crate::audio::Audio;
use crate::dataset::Take;
use crate::formats::anim::{Anim, AnimChannel};
use crate::synthetic::{self, SAMPLE_RATE};

/// A synthetic shot as a take (animator keys and samples; `sadness` in 0..1 labels it `sad`).
pub fn synthetic_take(
    seed: u64,
    seconds: f64,
    fps: f64,
    start_frame: i64,
    sadness: f64,
) -> Result<Take> {
    let shot = synthetic::shot(seed, seconds, fps, start_frame, sadness);
    let n = shot.channels[0].2.len() as i64;
    let anim = Anim {
        fps,
        start_frame,
        end_frame: start_frame + n - 1,
        channels: shot
            .channels
            .iter()
            .map(|(name, keys, samples)| AnimChannel {
                name: name.clone(),
                keys: keys.clone(),
                samples: samples.clone(),
            })
            .collect(),
    };
    let audio = Audio {
        samples: shot.audio,
        sample_rate: SAMPLE_RATE,
        source_rate: SAMPLE_RATE,
        source_channels: 1,
    };
    Take::new(
        format!("synthetic/sh{seed:03}"),
        &anim,
        Some(&audio),
        start_frame as f64,
        shot.emotion,
    )
}
