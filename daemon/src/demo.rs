//! `audio2rig demo`: the main job end to end on an embedded default, a small SYNTHETIC character
//! the project generates itself, so it runs anywhere without data.

use std::path::{Path, PathBuf};

use audio2rig_core::audio::write_wav;
use audio2rig_core::formats::anim::{Anim, AnimChannel};
use audio2rig_core::synthetic::{self, SAMPLE_RATE};
use audio2rig_core::{Error, Result};

use crate::evaluate::{self, EvalOptions, EvalReport};
use crate::layout::{Layout, PublishRequest, write_publish};

#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Where the synthetic show is published and the results go.
    pub out: PathBuf,
    /// Training shots (one more is made and held out).
    pub shots: usize,
    pub seconds_per_shot: f64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            out: PathBuf::from("audio2rig-demo"),
            shots: 5,
            seconds_per_shot: 20.0,
        }
    }
}

pub const CHARACTER: &str = "synthetic_sam";
const FPS: f64 = 24.0;

/// Publishes the synthetic shots (the last is held out) and returns their version folders.
pub fn publish_synthetic_show(root: &Path, shots: usize, seconds: f64) -> Result<Vec<PathBuf>> {
    let layout = Layout::new(root);
    let scratch = root.join(".demo-audio");
    std::fs::create_dir_all(&scratch).map_err(|e| Error::io(&scratch, e))?;
    (0..=shots)
        .map(|i| {
            let shot = synthetic::shot(100 + i as u64, seconds, FPS, 1001, 0.0);
            let n = shot.channels[0].2.len() as i64;
            let anim = Anim {
                fps: FPS,
                start_frame: shot.start_frame,
                end_frame: shot.start_frame + n - 1,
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
            let wav = scratch.join(format!("sh{:03}.wav", (i + 1) * 10));
            write_wav(&wav, &shot.audio, SAMPLE_RATE)?;
            let shot_name = format!("sh{:03}", (i + 1) * 10);
            let dir = write_publish(
                &layout,
                &PublishRequest {
                    seq: "sq010",
                    shot: &shot_name,
                    character: CHARACTER,
                    version: None,
                    anim: &anim,
                    audio: Some(&wav),
                    audio_start_frame: shot.start_frame as f64,
                    emotion: shot.emotion.clone(),
                },
            )
            .map_err(|e| Error::Invalid(e.to_string()))?;
            Ok(dir)
        })
        .collect()
}

/// Runs the demo: a fresh synthetic show under `out`, then the eval of the baselines on its
/// held-out shot, with plots.
pub fn run(opts: &DemoOptions) -> Result<EvalReport> {
    let root = opts.out.join("show");
    if root.exists() {
        std::fs::remove_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    }
    let mut dirs = publish_synthetic_show(&root, opts.shots, opts.seconds_per_shot)?;
    let test = dirs
        .pop()
        .ok_or_else(|| Error::Invalid("no shots".into()))?;
    evaluate::run(&EvalOptions {
        train: dirs,
        test,
        validation: None,
        predictions: Vec::new(),
        character: None,
        plots: Some(opts.out.join("plots")),
    })
}
