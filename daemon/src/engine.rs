//! The daemon's calls into learning: train a character's model from its takes (optionally
//! fine-tuning a parent bundle), load a bundle, and key a WAV with it. Everything the daemon knows
//! about models goes through the three functions here, so swapping what learns is this module.
//!
//! INTERIM: until the networks of the learning core (C-VAE, AudioNet, KeyNet; DESIGN.md) are
//! committed, this trains a small linear model: per channel, ridge regression from the log-mel
//! bands (pooled over +-40 ms around each frame) to the value, keys by the reduction rule. It is a
//! real model that learns from the data (not a stand-in that returns fixed keys), so the daemon's
//! tests exercise real training, the gate and real key files, but its quality is that of a
//! baseline. Emotion conditioning, the rate and tangent filters and stepped keys are not applied
//! by it.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use audio2rig_core::audio::{Audio, MelConfig, MelExtractor, frame_windows};
use audio2rig_core::character::Character;
use audio2rig_core::curve::Reduction;
use audio2rig_core::dataset::{Take, moving_channels};
use audio2rig_core::device::DeviceChoice;
use audio2rig_core::formats::keys::{AudioRef, KeyChannel, KeyFile, ModelRef};
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::synthetic::gaussian_smooth;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// Nothing to learn from, or input the model cannot use; retrying will not help.
    #[error("{0}")]
    Invalid(String),
    #[error("the bundle is not a model this build can load: {0}")]
    Bundle(String),
    #[error("stopped: the daemon is shutting down")]
    Cancelled,
    #[error(transparent)]
    Core(#[from] audio2rig_core::Error),
}

pub type Result<T, E = EngineError> = std::result::Result<T, E>;

/// What to train.
pub struct TrainRequest<'a> {
    pub character: &'a Character,
    /// Every current take of the character (superseded versions already left out).
    pub takes: &'a [Take],
    /// sha256 of each take's publish.json (same order), for the bundle's manifest.
    pub publish_sha256: &'a [String],
    /// The active model's bundle: fine-tune from it (incremental retraining); `None` trains from
    /// scratch (the first model, the nightly full retrain).
    pub parent: Option<&'a [u8]>,
    /// `quick`, `normal` or `full` (config `training.effort`), and an optional step count.
    pub effort: &'a str,
    pub steps: Option<u32>,
    /// Where the networks run.
    pub device: DeviceChoice,
    /// Set when the daemon shuts down: training stops at its next check.
    pub cancel: &'a AtomicBool,
}

/// A trained candidate.
pub struct Trained {
    pub bundle: Vec<u8>,
    /// Held-out skill (DESIGN.md's metric); the gate reads it.
    pub skill: f64,
    /// Other metrics and notes, kept with the model.
    pub metrics: BTreeMap<String, serde_json::Value>,
}

/// The model kind this engine writes, recorded in every manifest.
pub const ENGINE: &str = "linear-interim-1";

pub fn train(req: &TrainRequest<'_>) -> Result<Trained> {
    let takes: Vec<&Take> = req.takes.iter().filter(|t| !t.audio.is_empty()).collect();
    if takes.is_empty() {
        return Err(EngineError::Invalid(
            "no take with audio to learn from".into(),
        ));
    }
    let owned: Vec<Take> = takes.iter().map(|t| (*t).clone()).collect();
    let channels: Vec<(String, String)> = moving_channels(&owned)
        .into_iter()
        .filter_map(|c| {
            req.character
                .part_of(&c)
                .map(|p| (c.clone(), p.name.clone()))
        })
        .collect();
    if channels.is_empty() {
        return Err(EngineError::Invalid(format!(
            "no moving channel of the takes belongs to a face part of {}",
            req.character.name
        )));
    }
    let lambda = match req.effort {
        "quick" => 1.0,
        _ => 0.3,
    };
    let mut mel = MelExtractor::new(&MelConfig::default())?;
    let mut data = Vec::new();
    for take in &takes {
        if req.cancel.load(Ordering::Relaxed) {
            return Err(EngineError::Cancelled);
        }
        let features = take_features(&mut mel, take);
        let targets: Vec<Vec<f64>> = channels
            .iter()
            .map(|(c, _)| match take.channel_index(c) {
                Some(i) => take.values[i].clone(),
                None => vec![f64::NAN; take.frame_count()],
            })
            .collect();
        data.push((features, targets));
    }
    // Held-out skill on the last take (by name) when there are two or more; then refit on all.
    let skill = if data.len() >= 2 {
        let (held, fit) = data.split_last().expect("two or more");
        let model = fit_linear(fit, &channels, lambda)?;
        holdout_skill(&model, held, fit)
    } else {
        f64::NAN
    };
    if req.cancel.load(Ordering::Relaxed) {
        return Err(EngineError::Cancelled);
    }
    let mut model = fit_linear(&data, &channels, lambda)?;
    model.character = req.character.name.clone();
    model.fps = takes[0].fps;
    let bundle = serde_json::to_vec(&model).map_err(|e| EngineError::Bundle(e.to_string()))?;
    let mut metrics = BTreeMap::new();
    metrics.insert("engine".into(), ENGINE.into());
    metrics.insert("takes".into(), data.len().into());
    metrics.insert("channels".into(), channels.len().into());
    metrics.insert("fine_tuned".into(), req.parent.is_some().into());
    let skill = if skill.is_finite() {
        skill
    } else {
        // One take: nothing held out; the training fit stands in (said so in the metrics).
        metrics.insert("skill_on".into(), "training take (no held-out take)".into());
        holdout_skill(&model, &data[0], &data)
    };
    Ok(Trained {
        bundle,
        skill,
        metrics,
    })
}

/// A loaded model, ready to key WAVs. Cheap to share between threads.
#[derive(Debug)]
pub struct Model {
    linear: Linear,
    id: String,
}

impl Model {
    /// The model's content id (key files name it).
    pub fn id(&self) -> &str {
        &self.id
    }
}

pub fn load(bytes: &[u8], _device: DeviceChoice) -> Result<Model> {
    let linear: Linear =
        serde_json::from_slice(bytes).map_err(|e| EngineError::Bundle(e.to_string()))?;
    if linear.format != ENGINE {
        return Err(EngineError::Bundle(format!(
            "its format is {:?}, this build reads {ENGINE:?}",
            linear.format
        )));
    }
    let id = format!(
        "{}-{}",
        linear.character,
        &audio2rig_core::formats::sha256_bytes(bytes)[..16]
    );
    Ok(Model { linear, id })
}

/// What to key.
pub struct InferRequest<'a> {
    pub character: &'a Character,
    pub audio: &'a Audio,
    pub settings: &'a Settings,
    pub audio_sha256: &'a str,
    pub model: ModelRef,
}

pub fn infer(model: &Model, req: &InferRequest<'_>) -> Result<KeyFile> {
    let m = &model.linear;
    let fps = req.character.fps;
    let seconds = req.audio.duration_seconds();
    let n = ((seconds * fps).floor() as usize).max(1);
    let mut mel = MelExtractor::new(&MelConfig::default())?;
    let logmel = mel.compute(&req.audio.samples);
    let windows = frame_windows(&logmel, fps, n, 0.0, CONTEXT);
    let features = pool(&windows, n, logmel.bands);
    let density = req.settings.key_density.unwrap_or(1.0).max(1e-3);
    let reduction = Reduction {
        prominence: 0.02 / density,
        tolerance: 0.02 / density,
    };
    let value_filter = req.settings.filters.as_ref().and_then(|f| f.value.clone());
    let mut channels = Vec::new();
    for c in &m.channels {
        let mut values: Vec<f64> = features.iter().map(|x| c.predict(m, x)).collect();
        let part_smooth = req
            .character
            .parts
            .iter()
            .find(|p| p.name == c.part)
            .map_or(0.0, |p| p.smooth);
        let sigma = req
            .settings
            .smooth
            .get(&c.part)
            .copied()
            .unwrap_or(part_smooth.max(1.0));
        values = gaussian_smooth(&values, sigma);
        if let Some(f) = &value_filter {
            values.iter_mut().for_each(|v| *v = f.apply(*v));
        }
        let keys = reduction.reduce(&values, 0.0);
        if !keys.is_empty() {
            channels.push(KeyChannel {
                name: c.name.clone(),
                part: c.part.clone(),
                keys,
            });
        }
    }
    Ok(KeyFile {
        fps,
        start_frame: 0,
        end_frame: n as i64 - 1,
        character: req.character.name.clone(),
        model: req.model.clone(),
        audio: AudioRef {
            sha256: req.audio_sha256.to_string(),
        },
        settings: req.settings.clone(),
        channels,
    })
}

/// Mel frames each side of a frame's centre that are pooled (+-40 ms).
const CONTEXT: usize = 4;

#[derive(Debug, Serialize, Deserialize)]
struct Linear {
    format: String,
    character: String,
    fps: f64,
    feature_mean: Vec<f64>,
    feature_std: Vec<f64>,
    channels: Vec<LinearChannel>,
}

#[derive(Debug, Serialize, Deserialize)]
struct LinearChannel {
    name: String,
    part: String,
    bias: f64,
    weights: Vec<f64>,
}

impl LinearChannel {
    fn predict(&self, m: &Linear, x: &[f64]) -> f64 {
        self.bias
            + x.iter()
                .zip(&m.feature_mean)
                .zip(&m.feature_std)
                .zip(&self.weights)
                .map(|(((x, mu), sd), w)| (x - mu) / sd * w)
                .sum::<f64>()
    }
}

fn take_features(mel: &mut MelExtractor, take: &Take) -> Vec<Vec<f64>> {
    let logmel = mel.compute(&take.audio);
    let windows = frame_windows(
        &logmel,
        take.fps,
        take.frame_count(),
        take.audio_offset_seconds(),
        CONTEXT,
    );
    pool(&windows, take.frame_count(), logmel.bands)
}

/// `[frame][band]`: the mean of each band over the window.
fn pool(windows: &[f32], frames: usize, bands: usize) -> Vec<Vec<f64>> {
    let width = 2 * CONTEXT + 1;
    (0..frames)
        .map(|f| {
            let w = &windows[f * width * bands..(f + 1) * width * bands];
            (0..bands)
                .map(|b| {
                    (0..width).map(|k| f64::from(w[k * bands + b])).sum::<f64>() / width as f64
                })
                .collect()
        })
        .collect()
}

type TakeData = (Vec<Vec<f64>>, Vec<Vec<f64>>);

// Matrix code reads best with indices.
#[allow(clippy::needless_range_loop)]
fn fit_linear(data: &[TakeData], channels: &[(String, String)], lambda: f64) -> Result<Linear> {
    let dims = data
        .first()
        .and_then(|(x, _)| x.first())
        .map_or(0, Vec::len);
    let rows: Vec<&Vec<f64>> = data.iter().flat_map(|(x, _)| x).collect();
    if rows.len() < 2 || dims == 0 {
        return Err(EngineError::Invalid("too few frames to learn from".into()));
    }
    let count = rows.len() as f64;
    let mean: Vec<f64> = (0..dims)
        .map(|d| rows.iter().map(|r| r[d]).sum::<f64>() / count)
        .collect();
    let std: Vec<f64> = (0..dims)
        .map(|d| {
            let var = rows.iter().map(|r| (r[d] - mean[d]).powi(2)).sum::<f64>() / count;
            var.sqrt().max(1e-6)
        })
        .collect();
    let z: Vec<Vec<f64>> = rows
        .iter()
        .map(|r| (0..dims).map(|d| (r[d] - mean[d]) / std[d]).collect())
        .collect();
    let mut out = Vec::new();
    for (ci, (name, part)) in channels.iter().enumerate() {
        let y: Vec<f64> = data
            .iter()
            .flat_map(|(_, t)| t[ci].iter().copied())
            .collect();
        let used: Vec<usize> = (0..y.len()).filter(|&i| y[i].is_finite()).collect();
        // Every channel stays (the held-out skill indexes them in order); one no take has holds 0.
        let y_mean = used.iter().map(|&i| y[i]).sum::<f64>() / used.len().max(1) as f64;
        // (Z'Z + lambda n I) w = Z'(y - mean)
        let mut a = vec![vec![0.0; dims]; dims];
        let mut b = vec![0.0; dims];
        for &i in &used {
            let zi = &z[i];
            let yi = y[i] - y_mean;
            for p in 0..dims {
                b[p] += zi[p] * yi;
                for q in p..dims {
                    a[p][q] += zi[p] * zi[q];
                }
            }
        }
        for p in 0..dims {
            a[p][p] += lambda * used.len() as f64 * 1e-2;
            for q in 0..p {
                a[p][q] = a[q][p];
            }
        }
        let weights = cholesky_solve(a, b)
            .ok_or_else(|| EngineError::Invalid("the features are degenerate".into()))?;
        out.push(LinearChannel {
            name: name.clone(),
            part: part.clone(),
            bias: y_mean,
            weights,
        });
    }
    Ok(Linear {
        format: ENGINE.into(),
        character: String::new(),
        fps: 0.0,
        feature_mean: mean,
        feature_std: std,
        channels: out,
    })
}

#[allow(clippy::needless_range_loop)]
fn cholesky_solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for j in 0..n {
        let mut d = a[j][j];
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        let d = d.sqrt();
        a[j][j] = d;
        for i in j + 1..n {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
    Some(b)
}

/// Skill (1 - SSE / SSE of the training mean pose) of the model on one take, pooled over channels.
fn holdout_skill(model: &Linear, held: &TakeData, fit: &[TakeData]) -> f64 {
    let (mut sse, mut still) = (0.0, 0.0);
    for (ci, c) in model.channels.iter().enumerate() {
        let train: Vec<f64> = fit
            .iter()
            .flat_map(|(_, t)| t[ci].iter().copied())
            .filter(|v| v.is_finite())
            .collect();
        let mean = train.iter().sum::<f64>() / train.len().max(1) as f64;
        for (x, &y) in held.0.iter().zip(&held.1[ci]) {
            if y.is_finite() {
                sse += (c.predict(model, x) - y).powi(2);
                still += (mean - y).powi(2);
            }
        }
    }
    1.0 - sse / still.max(1e-12)
}
