//! The direct-regression baseline: log-mel -> three convolutions -> one bidirectional GRU ->
//! a dense layer onto the moving channels, trained on value and velocity MSE with a fixed
//! schedule and its final weights. No latent, no keys: the plainest network that regresses the
//! curves from the audio, so that the networks are judged against more than a linear map.

// `x = x + y` on tensors on purpose: tch's `+=` adds in place.
#![allow(clippy::assign_op_pattern)]

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use crate::dataset::{Take, channel_means};
use crate::metrics;
use crate::nets::config::{Augment, EncoderConfig, Schedule};
use crate::nets::data::{self, Rng, TakeTensors};
use crate::nets::dropout::{self, Dropout};
use crate::nets::encoder::Encoder;
use crate::nets::features::{self, FeatureNorm};
use crate::nets::train::{Bands, FitPlan, Net, Silent, augment, channel_weights, fit};
use crate::{Error, Result};

/// The baseline's design and schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GruConfig {
    pub seed: u64,
    /// Log-mel sub-steps per frame (4 at 30 fps: 120 per second, about the mel's 100).
    pub rate: usize,
    pub floor: f32,
    /// Three convolutions of 128 channels (the first at the sub-frame rate, then two stride-2
    /// ones down to the frame rate), a GRU of 128 per direction.
    pub encoder: EncoderConfig,
    /// Training chunks of this many seconds, this many per batch.
    pub chunk_seconds: f64,
    pub batch: usize,
    /// Gradient steps in all (a fixed cosine schedule; the final weights are kept).
    pub steps: usize,
    pub lr: f64,
    pub velocity_weight: f64,
    pub augment: Augment,
}

impl Default for GruConfig {
    fn default() -> Self {
        GruConfig {
            seed: 1,
            rate: 4,
            floor: -16.0,
            encoder: EncoderConfig {
                channels: vec![128, 128, 128],
                kernel: 5,
                frame_layers: 0,
                gru_hidden: 128,
                dropout: 0.3,
            },
            chunk_seconds: 4.0,
            batch: 16,
            steps: 400,
            lr: 2e-3,
            velocity_weight: 1.0,
            augment: Augment {
                // +-6 dB: ln(10^0.6).
                gain: 1.38,
                noise: 0.0,
                ..Augment::default()
            },
        }
    }
}

/// Gradient steps per progress epoch (only the report's granularity).
const STEPS_PER_EPOCH: usize = 10;

/// A trained direct regression.
pub struct GruBaseline {
    pub channels: Vec<String>,
    mean: Vec<f64>,
    std: Vec<f64>,
    norm: FeatureNorm,
    _vs: nn::VarStore,
    encoder: Encoder,
    head: nn::Linear,
    device: Device,
}

impl GruBaseline {
    /// Trains on every take of `train` (each must have audio) onto `channels`.
    pub fn fit(
        train: &[Take],
        channels: &[String],
        config: &GruConfig,
        device: Device,
    ) -> Result<Self> {
        if train.is_empty() || channels.is_empty() {
            return Err(Error::Invalid(
                "the GRU baseline needs training takes and channels".into(),
            ));
        }
        let _turn = crate::nets::turn::seeded(config.seed as i64);
        let mut raw = Vec::with_capacity(train.len());
        for t in train {
            raw.push(
                features::take_features(t, config.rate, config.floor)?.ok_or_else(|| {
                    Error::Invalid(format!("{}: the GRU baseline needs audio", t.name))
                })?,
            );
        }
        let bands = crate::audio::MelConfig::default().n_mels;
        let refs: Vec<&[f32]> = raw.iter().map(Vec::as_slice).collect();
        let norm = FeatureNorm::fit(&refs, bands, config.rate, config.floor)?;
        let means = channel_means(train);
        let (mean, std): (Vec<f64>, Vec<f64>) = channels
            .iter()
            .map(|c| {
                let vals: Vec<f64> = train
                    .iter()
                    .filter_map(|t| t.channel_index(c).map(|i| &t.values[i]))
                    .flatten()
                    .copied()
                    .collect();
                (
                    means.get(c).copied().unwrap_or(0.0),
                    metrics::std(&vals).max(1e-3),
                )
            })
            .unzip();
        let tensors: Vec<TakeTensors> = train
            .iter()
            .zip(raw)
            .map(|(t, mut f)| {
                norm.apply(&mut f);
                let f = Tensor::from_slice(&f)
                    .view([(t.frame_count() * config.rate) as i64, bands as i64])
                    .to_device(device);
                let part = data::PartTargets {
                    channels,
                    mean: &mean,
                    std: &std,
                    key_sigma: 0.0,
                };
                data::take_tensors(t, Some(&f), &[], &part, device)
            })
            .collect();
        let vs = nn::VarStore::new(device);
        let encoder = Encoder::new(&(vs.root() / "encoder"), bands as i64, 0, &config.encoder);
        let head = nn::linear(
            vs.root() / "head",
            encoder.out_dim,
            channels.len() as i64,
            Default::default(),
        );
        let refs: Vec<&TakeTensors> = tensors.iter().collect();
        let shortest = tensors.iter().map(|t| t.frames).min().unwrap_or(0);
        let fps = train[0].fps;
        let len = ((config.chunk_seconds * fps).round() as usize).clamp(8, shortest.max(8));
        if shortest < len {
            return Err(Error::Invalid(format!(
                "the GRU baseline needs takes of at least {len} frames"
            )));
        }
        let weights = channel_weights(&std, 1.0, device);
        let bands = Bands::new(&norm, fps, device);
        let mut rng = Rng(config.seed ^ 0x6A0B_A5E1);
        let drops = dropout::generator(config.seed ^ 0x6A0B_D409);
        let mut step = |rng: &mut Rng| {
            let b = data::sample_batch(&refs, rng, config.batch, len, config.rate);
            let x = augment(&b.features, &config.augment, &bands, rng);
            let y = encoder.forward(&x, None, &Dropout::On(&drops)).apply(&head);
            let mut loss = ((&y - &b.values).square() * &weights).mean(Kind::Float);
            if config.velocity_weight > 0.0 {
                let l = len as i64;
                let dy = y.narrow(1, 1, l - 1) - y.narrow(1, 0, l - 1);
                let dt = b.values.narrow(1, 1, l - 1) - b.values.narrow(1, 0, l - 1);
                loss = loss
                    + ((dy - dt).square() * &weights).mean(Kind::Float) * config.velocity_weight;
            }
            loss
        };
        let schedule = Schedule {
            epochs: config.steps.div_ceil(STEPS_PER_EPOCH),
            lr: config.lr,
            ..Schedule::default()
        };
        fit(
            &vs,
            &FitPlan {
                schedule: &schedule,
                epochs: schedule.epochs,
                steps: STEPS_PER_EPOCH,
                part: "all",
                net: Net::Baseline,
            },
            &mut rng,
            &mut step,
            &mut Silent,
        )?;
        Ok(GruBaseline {
            channels: channels.to_vec(),
            mean,
            std,
            norm,
            _vs: vs,
            encoder,
            head,
            device,
        })
    }

    /// Dense predictions `[channel][frame]` for a take's audio.
    pub fn predict(&self, take: &Take) -> Result<Vec<Vec<f64>>> {
        let _guard = tch::no_grad_guard();
        let mut f = features::take_features(take, self.norm.rate, self.norm.floor)?
            .ok_or_else(|| Error::Invalid(format!("{}: the take has no audio", take.name)))?;
        self.norm.apply(&mut f);
        let n = take.frame_count();
        let x = Tensor::from_slice(&f)
            .view([(n * self.norm.rate) as i64, self.norm.bands as i64])
            .to_device(self.device);
        let y = self
            .encoder
            .forward_take(&x, None, n, self.norm.rate, &|h| h.apply(&self.head));
        Ok(crate::infer::value_units(
            data::columns(&y),
            Some(&self.mean),
            &self.std,
        ))
    }
}
