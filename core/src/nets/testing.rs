//! SYNTHETIC takes for tests, benchmarks and the demo (see [`crate::synthetic`]).

use crate::Result;
use crate::audio::Audio;
use crate::dataset::Take;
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
    let anim = shot.anim();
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
