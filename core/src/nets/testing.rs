//! SYNTHETIC takes for tests, benchmarks and the demo (see [`crate::synthetic`]).

use tch::Device;

use super::{Bundle, Silent, TrainConfig, TrainInput, train};
use crate::Result;
use crate::audio::Audio;
use crate::character::Character;
use crate::dataset::Take;
use crate::synthetic::{self, SAMPLE_RATE, Style};

/// Trains `character` on `takes` from scratch on the CPU, silently, with no validation take and
/// placeholder publish hashes (a test's or benchmark's model, not a show's).
pub fn train_on_cpu(character: &Character, takes: &[Take], config: TrainConfig) -> Result<Bundle> {
    let input = TrainInput {
        character,
        takes,
        publish_sha256: vec!["0".repeat(64); takes.len()],
        validation: None,
        config,
        parent: None,
        device: Device::Cpu,
    };
    train(&input, &mut Silent)
}

/// A synthetic shot as a take (animator keys and samples; `sadness` in 0..1 labels it `sad`).
pub fn synthetic_take(
    seed: u64,
    seconds: f64,
    fps: f64,
    start_frame: i64,
    sadness: f64,
) -> Result<Take> {
    styled_take(
        seed,
        seconds,
        (fps, start_frame),
        sadness,
        ("", &Style::default()),
    )
}

/// A synthetic shot of character `who.0`, animated in its style `who.1`, as a take named
/// `synthetic/<character>/sh<seed>` (at `at.0` fps from frame `at.1`).
pub fn styled_take(
    seed: u64,
    seconds: f64,
    at: (f64, i64),
    sadness: f64,
    who: (&str, &Style),
) -> Result<Take> {
    let (fps, start_frame) = at;
    let shot = synthetic::styled_shot(seed, seconds, fps, start_frame, sadness, who.1);
    let anim = shot.anim();
    let audio = Audio {
        samples: shot.audio,
        sample_rate: SAMPLE_RATE,
        source_rate: SAMPLE_RATE,
        source_channels: 1,
    };
    let name = match who.0 {
        "" => format!("synthetic/sh{seed:03}"),
        character => format!("synthetic/{character}/sh{seed:03}"),
    };
    let mut take = Take::new(name, &anim, Some(&audio), start_frame as f64, shot.emotion)?;
    take.character = who.0.to_string();
    Ok(take)
}
