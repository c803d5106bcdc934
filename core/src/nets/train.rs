//! Training every face part of a character: the C-VAE first, then AudioNet against its latent
//! (through the frozen decoder onto the values, with a velocity loss), and KeyNet on its own;
//! early stopping on a validation take, the key threshold calibrated there, validation metrics,
//! and an emotion probe where the data has several emotions. The result is a [`Bundle`].

// `x = x + y` on tensors on purpose: tch's `+=` adds in place, which would write into tensors
// that autograd or the cached training data still hold.
#![allow(clippy::assign_op_pattern)]

use std::collections::BTreeMap;
use std::time::Instant;

use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor, nn};

use super::bundle::{
    Bundle, BundleHeader, EmotionProbe, FORMAT, FORMAT_VERSION, FitReport, KeySource,
    ManifestEntry, ParentRef, PartHeader, PartMetrics, PartNets, PartTraining, SkippedPart,
    SlopeSource, TrainingSummary,
};
use super::config::{Augment, CurveAugment, KeyLoss, Schedule, TrainConfig};
use super::data::{self, INFER_CHUNK, INFER_OVERLAP, Rng, TakeTensors};
use super::features::{self, FeatureNorm};
use crate::character::Character;
use crate::curve::{self, Reduction};
use crate::dataset::{Take, moving_channels};
use crate::formats::settings::{Settings, TangentFilter};
use crate::infer::{Keying, PartDense, keynet_curve, part_dense, part_keys};
use crate::metrics::{self, Scores, Series};
use crate::{Error, Result};

/// Which network a progress event is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Net {
    Cvae,
    AudioNet,
    KeyNet,
}

impl std::fmt::Display for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Net::Cvae => "C-VAE",
            Net::AudioNet => "AudioNet",
            Net::KeyNet => "KeyNet",
        })
    }
}

/// Receives training progress (the command line draws bars from it; tests ignore it).
pub trait Progress {
    fn start(&mut self, _part: &str, _net: Net, _epochs: usize) {}
    fn epoch(&mut self, _part: &str, _net: Net, _epoch: usize, _train: f64, _val: f64, _best: f64) {
    }
    fn finish(&mut self, _part: &str, _net: Net, _report: &FitReport) {}
    fn message(&mut self, _text: &str) {}
    /// Asked before every epoch: `true` stops training, which then returns [`Error::Stopped`]
    /// (the daemon stops this way when it shuts down). Never, by default.
    fn stop(&mut self) -> bool {
        false
    }
}

/// Progress that goes nowhere.
pub struct Silent;
impl Progress for Silent {}

/// What to train on.
pub struct TrainInput<'a> {
    pub character: &'a Character,
    pub takes: &'a [Take],
    /// sha256 of each take's publish.json (same order as `takes`), for the manifest.
    pub publish_sha256: Vec<String>,
    /// Index of the validation take; default the last.
    pub validation: Option<usize>,
    pub config: TrainConfig,
    /// Incremental training: start from this bundle's weights, with a shorter schedule.
    pub parent: Option<&'a Bundle>,
    pub device: Device,
}

/// Trains every part of the character and returns the bundle.
pub fn train(input: &TrainInput, progress: &mut dyn Progress) -> Result<Bundle> {
    let started = Instant::now();
    let config = &input.config;
    config
        .validate()
        .map_err(|e| Error::Invalid(format!("training config: {e}")))?;
    let takes = input.takes;
    if takes.len() < 2 {
        return Err(Error::Invalid(format!(
            "training needs at least two takes (one validates), got {}",
            takes.len()
        )));
    }
    let fps = takes[0].fps;
    if let Some(t) = takes.iter().find(|t| t.fps != fps) {
        return Err(Error::Invalid(format!(
            "takes at different frame rates: {} is at {} fps, {} at {fps} fps",
            t.name, t.fps, takes[0].name
        )));
    }
    let val_index = input.validation.unwrap_or(takes.len() - 1);
    if val_index >= takes.len() {
        return Err(Error::Invalid("validation take index out of range".into()));
    }
    seed_everything(config);

    // Audio features once per take, normalised with the training (or the parent's) statistics.
    let rate = config.features.rate;
    let mut raw_features: Vec<Option<Vec<f32>>> = Vec::with_capacity(takes.len());
    for take in takes {
        raw_features.push(if take.audio.is_empty() {
            None
        } else {
            let mel = take.log_mel()?;
            Some(features::subframe_mel(
                &mel,
                fps,
                take.frame_count(),
                take.audio_offset_seconds(),
                rate,
                config.features.floor,
            ))
        });
    }
    let bands = crate::audio::MelConfig::default().n_mels;
    let norm = match input.parent {
        Some(p) => p.header.features.clone(),
        None => {
            let train_feats: Vec<&[f32]> = raw_features
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != val_index)
                .filter_map(|(_, f)| f.as_deref())
                .collect();
            if train_feats.is_empty() {
                FeatureNorm {
                    rate,
                    floor: config.features.floor,
                    per_take: false,
                    bands,
                    mean: vec![0.0; bands],
                    std: vec![1.0; bands],
                }
            } else {
                let mut norm = FeatureNorm::fit(&train_feats, bands, rate, config.features.floor)?;
                norm.per_take = config.features.per_take;
                norm
            }
        }
    };
    let feature_tensors: Vec<Option<Tensor>> = raw_features
        .into_iter()
        .zip(takes)
        .map(|(f, take)| {
            f.map(|mut f| {
                norm.apply(&mut f);
                Tensor::from_slice(&f)
                    .view([(take.frame_count() * rate) as i64, bands as i64])
                    .to_device(input.device)
            })
        })
        .collect();

    let moving = moving_channels(takes);
    let mut all_channels: Vec<String> = Vec::new();
    for t in takes {
        for c in &t.channels {
            if !all_channels.contains(c) {
                all_channels.push(c.clone());
            }
        }
    }
    let mut parts = Vec::new();
    let mut blobs = Vec::new();
    let mut skipped = Vec::new();
    let mut part_training = Vec::new();
    for part in &input.character.parts {
        let members: Vec<&String> = all_channels
            .iter()
            .filter(|c| {
                input
                    .character
                    .part_of(c)
                    .is_some_and(|p| p.name == part.name)
            })
            .collect();
        let channels: Vec<String> = members
            .iter()
            .filter(|c| moving.contains(c))
            .map(|c| (*c).clone())
            .collect();
        let constants: BTreeMap<String, f64> = members
            .iter()
            .filter(|c| !moving.contains(c))
            .map(|c| ((*c).clone(), channel_mean(takes, c)))
            .collect();
        let largest_std = channels
            .iter()
            .map(|c| channel_std(takes, c))
            .fold(0.0, f64::max);
        if channels.is_empty() || largest_std < config.min_part_std {
            let reason = if members.is_empty() {
                "no channel of the data belongs to the part".to_string()
            } else if channels.is_empty() {
                format!("none of its {} channels moves in the data", members.len())
            } else {
                format!(
                    "its {} moving channel(s) barely move (largest std {largest_std:.4} < \
                     min_part_std {}); held at their mean",
                    channels.len(),
                    config.min_part_std
                )
            };
            let mut constants = constants;
            for c in &channels {
                constants.insert(c.clone(), channel_mean(takes, c));
            }
            progress.message(&format!("part {}: skipped ({reason})", part.name));
            skipped.push(SkippedPart {
                name: part.name.clone(),
                reason,
                constants,
            });
            continue;
        }
        let part_started = Instant::now();
        let parent_part = input.parent.and_then(|p| {
            p.header
                .parts
                .iter()
                .position(|h| h.name == part.name && h.channels == channels)
                .map(|i| (p, i))
        });
        if input.parent.is_some() && parent_part.is_none() {
            progress.message(&format!(
                "part {}: its channels differ from the parent's, training it from scratch",
                part.name
            ));
        }
        let ctx = PartContext {
            character: input.character,
            takes,
            features: &feature_tensors,
            val_index,
            config,
            device: input.device,
            rate,
            bands,
            part: &part.name,
            norm: &norm,
        };
        let (header, part_blobs, mut report) =
            train_part(&ctx, channels, constants, parent_part, progress)?;
        report.seconds = part_started.elapsed().as_secs_f64();
        parts.push(header);
        blobs.extend(part_blobs);
        part_training.push(report);
    }
    if parts.is_empty() {
        return Err(Error::Invalid(format!(
            "no part of character {:?} has a moving channel in the data: nothing to train",
            input.character.name
        )));
    }

    let manifest = takes
        .iter()
        .enumerate()
        .map(|(i, t)| ManifestEntry {
            name: t.name.clone(),
            publish_sha256: input.publish_sha256.get(i).cloned().unwrap_or_default(),
            frames: t.frame_count(),
            emotion: t.emotion.clone(),
            validation: i == val_index,
        })
        .collect();
    let mut bundle = Bundle {
        header: BundleHeader {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            id: String::new(),
            version: input.parent.map_or(1, |p| p.header.version + 1),
            parent: input.parent.map(|p| ParentRef {
                id: p.header.id.clone(),
                version: p.header.version,
            }),
            created_at: crate::formats::publish::rfc3339_utc(std::time::SystemTime::now()),
            character: input.character.clone(),
            config: config.clone(),
            fps,
            features: norm,
            parts,
            skipped_parts: skipped,
            manifest,
            training: TrainingSummary {
                seconds: started.elapsed().as_secs_f64(),
                parts: part_training,
                incremental: input.parent.is_some(),
            },
        },
        blobs,
    };
    bundle.header.id = bundle.compute_id()?;
    Ok(bundle)
}

fn seed_everything(config: &TrainConfig) {
    tch::manual_seed(config.seed as i64);
    let threads = if config.threads > 0 {
        config.threads
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    };
    tch::set_num_threads(threads as i32);
}

/// Each network's training draws (dropout, noise) from its own seed, so that changing one
/// network's design leaves the others' training as it was.
fn seed_network(config: &TrainConfig, part: &str, net: Net) {
    seed_draws(
        config,
        part,
        match net {
            Net::Cvae => 0x0C0A_E000,
            Net::AudioNet => 0x0A0D_1000,
            Net::KeyNet => 0x0CEF_5000,
        },
    );
}

fn seed_draws(config: &TrainConfig, part: &str, salt: u64) {
    tch::manual_seed((config.seed ^ hash_name(part) ^ salt) as i64 & i64::MAX);
}

fn channel_std(takes: &[Take], name: &str) -> f64 {
    let vals: Vec<f64> = takes
        .iter()
        .filter_map(|t| t.channel_index(name).map(|i| &t.values[i]))
        .flatten()
        .copied()
        .collect();
    metrics::std(&vals)
}

fn channel_mean(takes: &[Take], name: &str) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for t in takes {
        if let Some(i) = t.channel_index(name) {
            sum += t.values[i].iter().sum::<f64>();
            n += t.values[i].len();
        }
    }
    sum / n.max(1) as f64
}

struct PartContext<'a> {
    character: &'a Character,
    takes: &'a [Take],
    features: &'a [Option<Tensor>],
    val_index: usize,
    config: &'a TrainConfig,
    device: Device,
    rate: usize,
    bands: usize,
    part: &'a str,
    norm: &'a FeatureNorm,
}

fn train_part(
    ctx: &PartContext,
    channels: Vec<String>,
    constants: BTreeMap<String, f64>,
    parent: Option<(&Bundle, usize)>,
    progress: &mut dyn Progress,
) -> Result<(PartHeader, [Vec<u8>; 3], PartTraining)> {
    let config = ctx.config;
    let c = channels.len();
    let n_cond = ctx.character.emotions.len();
    let (mean, std) = match parent {
        Some((p, i)) => (
            p.header.parts[i].mean.clone(),
            p.header.parts[i].std.clone(),
        ),
        None => {
            let train: Vec<&Take> = ctx
                .takes
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != ctx.val_index)
                .map(|(_, t)| t)
                .collect();
            channels
                .iter()
                .map(|name| {
                    let vals: Vec<f64> = train
                        .iter()
                        .filter_map(|t| t.channel_index(name).map(|i| &t.values[i]))
                        .flatten()
                        .copied()
                        .collect();
                    let m = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
                    let s = metrics::std(&vals).max(1e-3);
                    (m, s)
                })
                .unzip()
        }
    };
    let mut tensors: Vec<TakeTensors> = ctx
        .takes
        .iter()
        .zip(ctx.features)
        .map(|(take, f)| {
            data::take_tensors(
                take,
                f.as_ref(),
                &channels,
                &mean,
                &std,
                &data::condition(ctx.character, &take.emotion),
                config.keys.sigma,
                ctx.device,
            )
        })
        .collect();

    // Every part's weights start from the run's seed, so that a part's initial weights do not
    // depend on how much the parts trained before it drew.
    tch::manual_seed(config.seed as i64);
    let mut nets = PartNets::new(config, c, n_cond, ctx.bands, ctx.device);
    if let Some((p, i)) = parent {
        nets.load(p.part_blobs(i), ctx.part)?;
    }
    let scale = |s: &Schedule| -> usize {
        if parent.is_some() {
            (s.epochs as f64 * config.incremental_fraction).ceil() as usize
        } else {
            s.epochs
        }
    };
    let mut rng = Rng(config.seed ^ 0x5EED_0000 ^ hash_name(ctx.part));
    let val_index = ctx.val_index;

    // --- C-VAE ---
    let train_values: Vec<&Tensor> = tensors
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != val_index)
        .map(|(_, t)| &t.values)
        .collect();
    let train_cond: Vec<&Tensor> = tensors
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != val_index)
        .map(|(_, t)| &t.cond)
        .collect();
    let x_all = Tensor::cat(&train_values, 0);
    let c_all = Tensor::cat(&train_cond, 0);
    let n_train = x_all.size()[0];
    let cv = &config.cvae;
    let steps = ((n_train as f64 / cv.batch as f64 * cv.epoch_fraction).ceil() as usize).max(1);
    let (xv, cvv) = (&tensors[val_index].values, &tensors[val_index].cond);
    seed_network(config, ctx.part, Net::Cvae);
    let cvae_report = {
        let cvae = &nets.cvae;
        let mut step = |_: &mut Rng| {
            let idx = Tensor::randint(n_train, [cv.batch as i64], (Kind::Int64, ctx.device));
            let (loss, _, _) = cvae.loss(
                &x_all.index_select(0, &idx),
                &c_all.index_select(0, &idx),
                cv.kl_weight,
            );
            loss
        };
        let mut val = || {
            tch::no_grad(|| {
                let (mu, logvar) = cvae.encode(xv, cvv);
                let recon = cvae.decode(&mu, cvv).mse_loss(xv, tch::Reduction::Mean);
                let kl = ((mu.square() + logvar.exp() - &logvar - 1.0) * 0.5)
                    .sum_dim_intlist(-1, false, Kind::Float)
                    .mean(Kind::Float);
                f64::try_from(recon + kl * cv.kl_weight).unwrap_or(f64::NAN)
            })
        };
        fit(
            &nets.cvae_vs,
            &cv.schedule,
            scale(&cv.schedule),
            steps,
            &mut rng,
            &mut step,
            &mut val,
            progress,
            ctx.part,
            Net::Cvae,
        )?
    };
    nets.cvae_vs.freeze();
    tch::no_grad(|| {
        for t in &mut tensors {
            let (mu, _) = nets.cvae.encode(&t.values, &t.cond);
            t.latent = Some(mu);
        }
    });
    let recon_skill = tch::no_grad(|| {
        let t = &tensors[val_index];
        let (mu, _) = nets.cvae.encode(&t.values, &t.cond);
        normalised_skill(&nets.cvae.decode(&mu, &t.cond), &t.values, &std)
    });

    // --- AudioNet and KeyNet (on the takes with audio) ---
    let has_audio = tensors
        .iter()
        .enumerate()
        .any(|(i, t)| i != val_index && t.features.is_some())
        && tensors[val_index].features.is_some();
    let mut audio_report = None;
    let mut keys_report = None;
    let mut key_threshold = 0.5;
    let mut keys_from = KeySource::Keynet;
    let mut slopes = SlopeSource::Keynet;
    let mut metrics_out = PartMetrics {
        validation_take: tensors[val_index].name.clone(),
        cvae_recon_skill: recon_skill,
        ..PartMetrics::default()
    };
    if has_audio {
        let audio_takes: Vec<&TakeTensors> = tensors
            .iter()
            .enumerate()
            .filter(|(i, t)| *i != val_index && t.features.is_some())
            .map(|(_, t)| t)
            .collect();
        let shortest = audio_takes.iter().map(|t| t.frames).min().unwrap_or(0);
        let train_frames: usize = audio_takes.iter().map(|t| t.frames).sum();
        let val = &tensors[val_index];
        let val_features = val.features.as_ref().expect("checked above");
        let weights = channel_weights(&std, config.audio.channel_weight_power, ctx.device);

        // AudioNet
        let ac = &config.audio;
        let len = ac.chunk.min(shortest);
        let steps = ((train_frames as f64 / (len * ac.batch) as f64 * ac.epoch_fraction).ceil()
            as usize)
            .max(1);
        let gain_band = band_gain(ctx);
        seed_network(config, ctx.part, Net::AudioNet);
        audio_report = Some({
            let (audio, cvae) = (&nets.audio, &nets.cvae);
            let mut step = |rng: &mut Rng| {
                let b = data::sample_batch(&audio_takes, rng, ac.batch, len, ctx.rate);
                let x = augment(&b.features, &ac.augment, &gain_band, rng);
                let z = audio.forward(&x, true);
                let mut loss = Tensor::zeros([], (Kind::Float, ctx.device));
                if ac.latent_weight > 0.0
                    && let Some(lat) = &b.latent
                {
                    loss = loss + (&z - lat).square().mean(Kind::Float) * ac.latent_weight;
                }
                if ac.value_weight > 0.0 || ac.velocity_weight > 0.0 {
                    let dec = cvae.decode(&z, &b.cond);
                    let err = (&dec - &b.values).square() * &weights;
                    loss = loss + err.mean(Kind::Float) * ac.value_weight;
                    if ac.corr_weight > 0.0 {
                        loss = loss + correlation_loss(&dec, &b.values) * ac.corr_weight;
                    }
                    if ac.velocity_weight > 0.0 && len > 1 {
                        let l = len as i64;
                        let dv = dec.narrow(1, 1, l - 1) - dec.narrow(1, 0, l - 1);
                        let tv = b.values.narrow(1, 1, l - 1) - b.values.narrow(1, 0, l - 1);
                        loss = loss
                            + ((dv - tv).square() * &weights).mean(Kind::Float)
                                * ac.velocity_weight;
                    }
                }
                loss
            };
            let mut valf = || {
                tch::no_grad(|| {
                    let z = audio.forward_take(val_features, val.frames, ctx.rate);
                    -normalised_skill(&cvae.decode(&z, &val.cond), &val.values, &std)
                })
            };
            fit(
                &nets.audio_vs,
                &ac.schedule,
                scale(&ac.schedule),
                steps,
                &mut rng,
                &mut step,
                &mut valf,
                progress,
                ctx.part,
                Net::AudioNet,
            )?
        });

        // KeyNet
        let kc = &config.keys;
        let len = kc.chunk.min(shortest);
        let steps = ((train_frames as f64 / (len * kc.batch) as f64 * kc.epoch_fraction).ceil()
            as usize)
            .max(1);
        let pos_weight = Tensor::from_slice(&[kc.pos_weight as f32]).to_device(ctx.device);
        seed_network(config, ctx.part, Net::KeyNet);
        keys_report = Some({
            let keynet = &nets.keys;
            let key_loss = |y: &Tensor, soft: &Tensor, mask: &Tensor, slopes: &Tensor| {
                let logit = y.select(-1, 0);
                let bce = match kc.loss {
                    KeyLoss::Bce => logit.binary_cross_entropy_with_logits(
                        soft,
                        None::<&Tensor>,
                        Some(&pos_weight),
                        tch::Reduction::Mean,
                    ),
                    KeyLoss::Focal => {
                        // CenterNet: -(1-p)^2 log p at keys, -(1-y)^4 p^2 log(1-p) elsewhere,
                        // normalised by the number of keys.
                        let p = logit.sigmoid();
                        let pos = (-&p + 1.0).square() * logit.log_sigmoid() * mask;
                        let neg = (-soft + 1.0).pow_tensor_scalar(4.0)
                            * p.square()
                            * (-&logit).log_sigmoid()
                            * (-mask + 1.0);
                        -(pos + neg).sum(Kind::Float) / (mask.sum(Kind::Float) + 1.0)
                    }
                };
                // Every frame counts (KeyNet's slopes are read wherever a key lands), key frames
                // four times as much.
                let weight = mask * 3.0 + 1.0;
                let se =
                    (y.narrow(-1, 1, 2) - slopes)
                        .square()
                        .sum_dim_intlist(-1, false, Kind::Float)
                        * &weight;
                let slope = se.sum(Kind::Float) / (weight.sum(Kind::Float) * 2.0);
                (bce, slope * kc.slope_weight)
            };
            let mut step = |rng: &mut Rng| {
                let b = data::sample_batch(&audio_takes, rng, kc.batch, len, ctx.rate);
                let x = augment(&b.features, &kc.augment, &gain_band, rng);
                let curve = degrade_curve(&b.values, &kc.curve_augment, rng);
                let y = keynet.forward(&x, &curve, true);
                let (key, slope) = key_loss(&y, &b.key_soft, &b.key_mask, &b.slopes);
                key + slope
            };
            // Validation reads the curve inference will give KeyNet: the decoded one.
            let val_curve = tch::no_grad(|| {
                let z = nets.audio.forward_take(val_features, val.frames, ctx.rate);
                keynet_curve(&nets, &z, &val.cond)
            });
            let val_rule_frames = crate::infer::rule_key_frames(&crate::infer::value_units(
                data::columns(&val_curve),
                Some(&mean),
                &std,
            ));
            let mut valf = || {
                tch::no_grad(|| {
                    let y = data::chunked_inputs(
                        &[(val_features, ctx.rate), (&val_curve, 1)],
                        val.frames,
                        INFER_CHUNK,
                        INFER_OVERLAP,
                        &|x| keynet.forward(&x[0], &x[1], false),
                    );
                    // What the keys are for: 1 - key_f1 of the keys inference would pick (the
                    // focal loss mostly measures calibration), plus the slope error.
                    let (_, slope) = key_loss(&y, &val.key_soft, &val.key_mask, &val.slopes);
                    let prob = crate::infer::key_probabilities(&y);
                    1.0 - picked_key_f1(&prob, &val_rule_frames, val, kc.min_spacing)
                        + f64::try_from(slope).unwrap_or(f64::NAN)
                })
            };
            fit(
                &nets.keys_vs,
                &kc.schedule,
                scale(&kc.schedule),
                steps,
                &mut rng,
                &mut step,
                &mut valf,
                progress,
                ctx.part,
                Net::KeyNet,
            )?
        });

        // Calibration and validation metrics.
        let mut header = PartHeader {
            name: ctx.part.to_string(),
            channels: channels.clone(),
            mean: mean.clone(),
            std: std.clone(),
            constants: constants.clone(),
            has_audio_net: true,
            has_key_net: true,
            key_threshold,
            slopes,
            keys_from,
            metrics: PartMetrics::default(),
        };
        let dense = part_dense(
            &nets,
            &header,
            val_features,
            val.frames,
            &val.cond,
            ctx.rate,
        );
        let truth_keys: usize = val.key_frames.iter().map(Vec::len).sum();
        key_threshold = crate::controls::threshold_for_count(
            &dense.key_prob,
            truth_keys as f64,
            kc.min_spacing,
        );
        header.key_threshold = key_threshold;
        let (summary_dense, summary_keys, rebuild_k, rebuild_d, chosen) =
            validation_metrics(&dense, &header, val, ctx, kc.min_spacing);
        slopes = chosen;
        // The key file should be the better of the two on held-out audio: KeyNet's keys, or the
        // reduction rule on the decoded curve (docs/networks.md has the FACEGOOD comparison).
        keys_from = if summary_dense.skill > summary_keys.skill {
            KeySource::Reduction
        } else {
            KeySource::Keynet
        };
        metrics_out.dense = Some(summary_dense);
        metrics_out.keys = Some(summary_keys);
        metrics_out.rebuild_skill_keynet = Some(rebuild_k);
        metrics_out.rebuild_skill_decoded = Some(rebuild_d);
        progress.message(&format!(
            "part {}: validation on {}: C-VAE rebuild skill {:.3}; dense skill {:.3} corr {:.3} \
             jitter {:.2}; keys skill {:.3} corr {:.3} key_f1 {:.3} (reduction rule on the dense \
             curve {:.3}) key_ratio {:.2}; slopes from {}",
            ctx.part,
            val.name,
            recon_skill,
            summary_dense.skill,
            summary_dense.corr,
            summary_dense.jitter_ratio,
            summary_keys.skill,
            summary_keys.corr,
            summary_keys.key_f1,
            summary_dense.key_f1,
            summary_keys.key_count_ratio,
            match slopes {
                SlopeSource::Keynet => "KeyNet",
                SlopeSource::Decoded => "the decoded curve",
            }
        ));
    } else {
        progress.message(&format!(
            "part {}: no audio in the data: only the C-VAE is trained (validation rebuild skill \
             {recon_skill:.3})",
            ctx.part
        ));
    }
    // The probe draws from its own seed: its classifier and samples must not move when a
    // network's training changes how many numbers it drew.
    seed_draws(config, ctx.part, 0x0E40_7000);
    metrics_out.emotion = emotion_probe(&nets, &tensors, val_index, ctx)?;
    if let Some(e) = &metrics_out.emotion {
        progress.message(&format!(
            "part {}: emotion probe over {}: classifier on real validation frames {:.1} %, on \
             decoded prior samples {:.1} %, on swapped-emotion decodes {:.1} %",
            ctx.part,
            e.emotions.join("/"),
            100.0 * e.real_accuracy,
            100.0 * e.prior_accuracy,
            100.0 * e.swapped_accuracy
        ));
    }
    let header = PartHeader {
        name: ctx.part.to_string(),
        channels,
        mean,
        std,
        constants,
        has_audio_net: has_audio,
        has_key_net: has_audio,
        key_threshold,
        slopes,
        keys_from,
        metrics: metrics_out,
    };
    let blobs = nets.save(has_audio, has_audio)?;
    Ok((
        header,
        blobs,
        PartTraining {
            name: ctx.part.to_string(),
            seconds: 0.0,
            cvae: Some(cvae_report),
            audio: audio_report,
            keys: keys_report,
            from_parent: parent.is_some(),
        },
    ))
}

fn hash_name(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

/// A log-mel gain of 1 (natural-log units) in normalised units, per band (`1 / std`).
fn band_gain(ctx: &PartContext) -> Tensor {
    Tensor::from_slice(&ctx.norm.gain_per_band()).to_device(ctx.device)
}

/// Skill (R^2 against the training mean) in raw units from normalised prediction and truth.
fn normalised_skill(pred: &Tensor, truth: &Tensor, std: &[f64]) -> f64 {
    let var = Tensor::from_slice(&std.iter().map(|s| (s * s) as f32).collect::<Vec<_>>())
        .to_device(pred.device());
    let sse = f64::try_from(((pred - truth).square() * &var).sum(Kind::Double)).unwrap_or(f64::NAN);
    let sst = f64::try_from((truth.square() * &var).sum(Kind::Double)).unwrap_or(f64::NAN);
    1.0 - sse / sst.max(1e-12)
}

/// `1 - Pearson correlation` per channel over all frames of the batch, averaged over channels
/// (channels that stay flat in the batch count as uncorrelated but carry no gradient).
fn correlation_loss(pred: &Tensor, truth: &Tensor) -> Tensor {
    let c = *pred.size().last().unwrap_or(&1);
    let p = pred.reshape([-1, c]);
    let t = truth.reshape([-1, c]);
    let pc = &p - p.mean_dim(0, true, Kind::Float);
    let tc = &t - t.mean_dim(0, true, Kind::Float);
    let cov = (&pc * &tc).mean_dim(0, false, Kind::Float);
    let sp = (pc.square().mean_dim(0, false, Kind::Float) + 1e-6).sqrt();
    let st = (tc.square().mean_dim(0, false, Kind::Float) + 1e-6).sqrt();
    (-(cov / (sp * st)) + 1.0).mean(Kind::Float)
}

/// (variance / mean variance)^power per channel, normalised to mean 1.
fn channel_weights(std: &[f64], power: f64, device: Device) -> Tensor {
    let var: Vec<f64> = std.iter().map(|s| s * s).collect();
    let mean = var.iter().sum::<f64>() / var.len().max(1) as f64;
    let w: Vec<f64> = var
        .iter()
        .map(|v| (v / mean.max(1e-12)).powf(power))
        .collect();
    let wm = w.iter().sum::<f64>() / w.len().max(1) as f64;
    Tensor::from_slice(
        &w.iter()
            .map(|x| (x / wm.max(1e-12)) as f32)
            .collect::<Vec<_>>(),
    )
    .to_device(device)
}

/// Training-time augmentation of normalised features `[batch, len * rate, bands]`: a random gain
/// (a log-mel offset, `gain_band` per unit of gain), Gaussian noise and SpecAugment masks (masked
/// cells read 0, the training mean).
fn augment(x: &Tensor, aug: &Augment, gain_band: &Tensor, rng: &mut Rng) -> Tensor {
    let size = x.size();
    let (b, t, f) = (size[0] as usize, size[1] as usize, size[2] as usize);
    let mut x = x.shallow_clone();
    if aug.gain > 0.0 {
        let g: Vec<f32> = (0..b)
            .map(|_| ((rng.unit() * 2.0 - 1.0) * aug.gain) as f32)
            .collect();
        let dev = x.device();
        x = x + Tensor::from_slice(&g).to_device(dev).view([b as i64, 1, 1]) * gain_band;
    }
    if aug.noise > 0.0 {
        x = &x + x.randn_like() * aug.noise;
    }
    if (aug.time_masks > 0 && aug.time_mask > 0) || (aug.freq_masks > 0 && aug.freq_mask > 0) {
        let mut tm = vec![1f32; b * t];
        let mut fm = vec![1f32; b * f];
        for i in 0..b {
            for _ in 0..aug.time_masks {
                let w = rng.below(aug.time_mask + 1).min(t);
                let s = rng.below(t - w + 1);
                tm[i * t + s..i * t + s + w].fill(0.0);
            }
            for _ in 0..aug.freq_masks {
                let w = rng.below(aug.freq_mask + 1).min(f);
                let s = rng.below(f - w + 1);
                fm[i * f + s..i * f + s + w].fill(0.0);
            }
        }
        let dev = x.device();
        x = x
            * Tensor::from_slice(&tm)
                .to_device(dev)
                .view([b as i64, t as i64, 1])
            * Tensor::from_slice(&fm)
                .to_device(dev)
                .view([b as i64, 1, f as i64]);
    }
    x
}

/// F1 of KeyNet's keys as inference picks them (per channel as many of the strongest peaks of
/// `prob`, `[channel][frame]`, as the rule's frames, filled from them) against the take's truth
/// keys, within the metrics' +-2 frames.
fn picked_key_f1(
    prob: &[Vec<f32>],
    rule_frames: &[Vec<usize>],
    take: &TakeTensors,
    min_spacing: usize,
) -> f64 {
    let truth: usize = take.key_frames.iter().map(Vec::len).sum();
    let (mut matched, mut picked) = (0, 0);
    for ((p, keys), rule) in prob.iter().zip(&take.key_frames).zip(rule_frames) {
        let frames: Vec<f64> = crate::controls::pick_top_keys(p, rule.len(), min_spacing, rule)
            .into_iter()
            .map(|f| (f as i64 + take.start_frame) as f64)
            .collect();
        matched += metrics::matched_keys(keys, &frames, metrics::KEY_MATCH_FRAMES);
        picked += frames.len();
    }
    metrics::key_f1(matched, picked, truth)
}

/// KeyNet's training curve: the truth `[batch, len, channels]` (normalised) made to look decoded:
/// noise, then Gaussian smoothing, the motion shrunk towards the mean, a small shift in time.
fn degrade_curve(v: &Tensor, aug: &CurveAugment, rng: &mut Rng) -> Tensor {
    let size = v.size();
    let (b, n, c) = (size[0], size[1], size[2]);
    let mut x = if aug.noise > 0.0 {
        v + v.randn_like() * aug.noise
    } else {
        v.shallow_clone()
    };
    let sigma = aug.smooth * rng.unit();
    if sigma > 0.25 {
        let kernel: Vec<f32> = crate::controls::gaussian_kernel(sigma)
            .into_iter()
            .map(|w| w as f32)
            .collect();
        let radius = (kernel.len() / 2) as i64;
        let total: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
        let weight = Tensor::from_slice(&kernel)
            .view([1, 1, 2 * radius + 1])
            .to_device(v.device());
        // Zero padding is the training mean: the chunk's ends ease towards rest.
        x = x
            .permute([0, 2, 1])
            .reshape([b * c, 1, n])
            .conv1d(&weight, None::<Tensor>, [1], [radius], [1], 1)
            .reshape([b, c, n])
            .permute([0, 2, 1]);
    }
    if aug.shrink < 1.0 {
        x = x * (aug.shrink + (1.0 - aug.shrink) * rng.unit());
    }
    if aug.shift > 0 {
        let s = rng.below(2 * aug.shift + 1) as i64 - aug.shift as i64;
        if s != 0 {
            x = x.roll([s], [1]);
        }
    }
    x
}

/// One network's training loop: AdamW with a cosine learning rate, gradient clipping, early
/// stopping on `val` (lower is better) with the best weights restored.
#[allow(clippy::too_many_arguments)]
fn fit(
    vs: &nn::VarStore,
    schedule: &Schedule,
    epochs: usize,
    steps: usize,
    rng: &mut Rng,
    step: &mut dyn FnMut(&mut Rng) -> Tensor,
    val: &mut dyn FnMut() -> f64,
    progress: &mut dyn Progress,
    part: &str,
    net: Net,
) -> Result<FitReport> {
    let started = Instant::now();
    let initial = val();
    let mut report = FitReport {
        initial_val_loss: initial,
        best_val_loss: initial,
        ..FitReport::default()
    };
    progress.start(part, net, epochs);
    if epochs == 0 {
        report.seconds = started.elapsed().as_secs_f64();
        progress.finish(part, net, &report);
        return Ok(report);
    }
    let mut opt = nn::AdamW {
        wd: schedule.weight_decay,
        ..Default::default()
    }
    .build(vs, schedule.lr)?;
    let snapshot = |vs: &nn::VarStore| -> Vec<(String, Tensor)> {
        vs.variables()
            .into_iter()
            .map(|(k, v)| (k, v.detach().copy()))
            .collect()
    };
    let mut best = snapshot(vs);
    let mut since_best = 0;
    // The moving average of the weights, and a swap of it with the live weights.
    let mut ema = (schedule.ema > 0.0).then(|| snapshot(vs));
    let vars = vs.variables();
    let swap = |avg: &mut Vec<(String, Tensor)>| {
        tch::no_grad(|| {
            for (k, a) in avg.iter_mut() {
                if let Some(live) = vars.get(k) {
                    let tmp = live.detach().copy();
                    live.shallow_clone().copy_(a);
                    a.copy_(&tmp);
                }
            }
        })
    };
    let mut t = 0usize;
    for epoch in 0..epochs {
        if progress.stop() {
            return Err(Error::Stopped(format!(
                "part {part}, {net}, epoch {}",
                epoch + 1
            )));
        }
        let progress_frac = epoch as f64 / epochs.max(1) as f64;
        let f = schedule.final_lr_fraction;
        opt.set_lr(
            schedule.lr
                * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * progress_frac).cos())),
        );
        let mut total = 0.0;
        for _ in 0..steps {
            let loss = step(rng);
            opt.backward_step_clip_norm(&loss, 1.0);
            total += f64::try_from(&loss).unwrap_or(f64::NAN);
            if let Some(avg) = &mut ema {
                let d = schedule.ema.min((1.0 + t as f64) / (10.0 + t as f64));
                tch::no_grad(|| {
                    for (k, a) in avg.iter_mut() {
                        if let Some(live) = vars.get(k) {
                            let _ = a.g_mul_scalar_(d).g_add_(&(live * (1.0 - d)));
                        }
                    }
                });
            }
            t += 1;
        }
        let train_loss = total / steps as f64;
        if !train_loss.is_finite() {
            return Err(Error::Invalid(format!(
                "part {part}: {net} training diverged (loss {train_loss}) at epoch {}",
                epoch + 1
            )));
        }
        // Validate (and snapshot) the averaged weights.
        if let Some(avg) = &mut ema {
            swap(avg);
        }
        let v = val();
        let snap_now = v < report.best_val_loss || epoch == 0 && !report.best_val_loss.is_finite();
        if snap_now {
            best = snapshot(vs);
        }
        if let Some(avg) = &mut ema {
            swap(avg);
        }
        if epoch == 0 {
            report.first_train_loss = train_loss;
        }
        report.last_train_loss = train_loss;
        report.epochs = epoch + 1;
        if snap_now {
            report.best_val_loss = v;
            report.best_epoch = epoch + 1;
            since_best = 0;
        } else {
            since_best += 1;
        }
        progress.epoch(part, net, epoch + 1, train_loss, v, report.best_val_loss);
        if since_best >= schedule.patience.max(1) {
            break;
        }
    }
    tch::no_grad(|| {
        for (k, v) in &best {
            if let Some(dst) = vars.get(k) {
                dst.shallow_clone().copy_(v);
            }
        }
    });
    report.seconds = started.elapsed().as_secs_f64();
    progress.finish(part, net, &report);
    Ok(report)
}

/// Scores on the validation take: the dense decoded curve keyed by the reduction rule, and the
/// key file's curves (KeyNet keys) with each slope source; picks the slope source that rebuilds
/// the dense curve better.
fn validation_metrics(
    dense: &PartDense,
    header: &PartHeader,
    val: &TakeTensors,
    ctx: &PartContext,
    min_spacing: usize,
) -> (Scores, Scores, f64, f64, SlopeSource) {
    let n = val.frames;
    let start = val.start_frame as f64;
    let truth: Vec<Series> = val
        .raw
        .iter()
        .zip(&val.key_frames)
        .map(|(v, k)| Series {
            values: v.clone(),
            key_frames: k.clone(),
        })
        .collect();
    let reduction = Reduction::default();
    let dense_series: Vec<Series> = dense
        .values
        .iter()
        .map(|v| {
            let keys = reduction.reduce(v, start);
            Series {
                values: curve::sample(&keys, start, n),
                key_frames: keys.iter().map(|k| k.frame).collect(),
            }
        })
        .collect();
    let part = ctx.character.parts.iter().find(|p| p.name == header.name);
    let keyed = |tangent: TangentFilter| -> Vec<Series> {
        let settings = Settings {
            filters: Some(crate::formats::settings::Filters {
                tangent: Some(tangent),
                ..Default::default()
            }),
            ..Settings::default()
        };
        part_keys(
            dense,
            header,
            part,
            &settings,
            val.start_frame,
            min_spacing,
            Keying::KeyNet,
        )
        .into_iter()
        .map(|ch| Series {
            values: curve::sample(&ch.keys, start, n),
            key_frames: ch.keys.iter().map(|k| k.frame).collect(),
        })
        .collect()
    };
    let by_keynet = keyed(TangentFilter::Model);
    let by_decoded = keyed(TangentFilter::Clamped);
    let decoded_truth: Vec<Series> = dense
        .values
        .iter()
        .map(|v| Series {
            values: v.clone(),
            key_frames: Vec::new(),
        })
        .collect();
    let rebuild = |s: &[Series]| metrics::score(&decoded_truth, s, &header.mean).skill;
    let (rk, rd) = (rebuild(&by_keynet), rebuild(&by_decoded));
    let (chosen, series) = if rk >= rd {
        (SlopeSource::Keynet, &by_keynet)
    } else {
        (SlopeSource::Decoded, &by_decoded)
    };
    let s_dense = metrics::score(&truth, &dense_series, &header.mean);
    let s_keys = metrics::score(&truth, series, &header.mean);
    (s_dense, s_keys, rk, rd, chosen)
}

/// The emotion probe, where the takes carry at least two different dominant emotions.
fn emotion_probe(
    nets: &PartNets,
    tensors: &[TakeTensors],
    val_index: usize,
    ctx: &PartContext,
) -> Result<Option<EmotionProbe>> {
    // Dominant emotion per take (None: neutral / unlabelled).
    let label = |t: &TakeTensors| -> Option<usize> {
        let c = Vec::<f32>::try_from(t.cond.get(0).to_device(Device::Cpu)).ok()?;
        let (i, &w) = c.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
        (w > 0.0).then_some(i)
    };
    let labels: Vec<Option<usize>> = tensors.iter().map(label).collect();
    let mut classes: Vec<usize> = labels.iter().flatten().copied().collect();
    classes.sort_unstable();
    classes.dedup();
    if classes.len() < 2 {
        return Ok(None);
    }
    let k = classes.len() as i64;
    let class_of = |e: usize| classes.iter().position(|&c| c == e).unwrap_or(0) as i64;
    let gather = |train: bool| -> Option<(Tensor, Tensor)> {
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for (i, (t, l)) in tensors.iter().zip(&labels).enumerate() {
            if (i == val_index) == train {
                continue;
            }
            if let Some(e) = l {
                xs.push(t.values.shallow_clone());
                ys.push(Tensor::full(
                    [t.frames as i64],
                    class_of(*e),
                    (Kind::Int64, ctx.device),
                ));
            }
        }
        (!xs.is_empty()).then(|| (Tensor::cat(&xs, 0), Tensor::cat(&ys, 0)))
    };
    let Some((x_train, y_train)) = gather(true) else {
        return Ok(None);
    };
    let c = x_train.size()[1];
    // A softmax classifier on the real (normalised) frames.
    let vs = nn::VarStore::new(ctx.device);
    let lin = nn::linear(vs.root() / "probe", c, k, Default::default());
    let mut opt = nn::Adam::default().build(&vs, 0.05)?;
    for _ in 0..300 {
        let loss = x_train.apply(&lin).cross_entropy_for_logits(&y_train);
        opt.backward_step(&loss);
    }
    let accuracy = |x: &Tensor, y: &Tensor| -> f64 {
        tch::no_grad(|| {
            f64::try_from(
                x.apply(&lin)
                    .argmax(-1, false)
                    .eq_tensor(y)
                    .to_kind(Kind::Float)
                    .mean(Kind::Float),
            )
            .unwrap_or(f64::NAN)
        })
    };
    let real_accuracy = match gather(false) {
        Some((x, y)) => accuracy(&x, &y),
        None => accuracy(&x_train, &y_train),
    };
    let n_cond = ctx.character.emotions.len() as i64;
    let onehot = |e: usize, rows: i64| {
        let mut v = vec![0f32; n_cond as usize];
        v[e] = 1.0;
        Tensor::from_slice(&v)
            .to_device(ctx.device)
            .view([1, n_cond])
            .expand([rows, n_cond], false)
    };
    let samples = 1000i64;
    let (mut prior_ok, mut prior_n) = (0.0, 0.0);
    let (mut swap_ok, mut swap_n) = (0.0, 0.0);
    tch::no_grad(|| {
        for (ci, &e) in classes.iter().enumerate() {
            let z = Tensor::randn([samples, nets.cvae.latent], (Kind::Float, ctx.device));
            let x = nets.cvae.decode(&z, &onehot(e, samples));
            let y = Tensor::full([samples], ci as i64, (Kind::Int64, ctx.device));
            prior_ok += accuracy(&x, &y) * samples as f64;
            prior_n += samples as f64;
        }
        // Swapped: every labelled take's frames (subsampled), decoded with each other emotion.
        for (t, l) in tensors.iter().zip(&labels) {
            let Some(own) = l else { continue };
            let idx = Tensor::arange_start_step(0, t.frames as i64, 4, (Kind::Int64, ctx.device));
            let x = t.values.index_select(0, &idx);
            let cond = t.cond.index_select(0, &idx);
            let (mu, _) = nets.cvae.encode(&x, &cond);
            let rows = mu.size()[0];
            for (ci, &e) in classes.iter().enumerate() {
                if e == *own {
                    continue;
                }
                let dec = nets.cvae.decode(&mu, &onehot(e, rows));
                let y = Tensor::full([rows], ci as i64, (Kind::Int64, ctx.device));
                swap_ok += accuracy(&dec, &y) * rows as f64;
                swap_n += rows as f64;
            }
        }
    });
    Ok(Some(EmotionProbe {
        emotions: classes
            .iter()
            .map(|&e| ctx.character.emotions[e].clone())
            .collect(),
        real_accuracy,
        prior_accuracy: prior_ok / prior_n.max(1.0),
        swapped_accuracy: swap_ok / swap_n.max(1.0),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(frames: i64) -> Tensor {
        (Tensor::arange(frames, (Kind::Float, Device::Cpu)) * 0.7)
            .sin()
            .view([1, frames, 1])
    }

    #[test]
    fn a_degraded_curve_is_smaller_and_smoother_and_no_augmentation_keeps_it() {
        let v = sine(64);
        let none = CurveAugment {
            smooth: 0.0,
            shrink: 1.0,
            noise: 0.0,
            shift: 0,
        };
        let same = degrade_curve(&v, &none, &mut Rng(1));
        assert!(same.allclose(&v, 1e-6, 1e-6, false));
        let strong = CurveAugment {
            smooth: 3.0,
            shrink: 0.5,
            noise: 0.0,
            shift: 0,
        };
        // Draws until the smoothing applies (sigma above a quarter frame).
        let mut rng = Rng(7);
        let d = degrade_curve(&v, &strong, &mut rng);
        let amplitude = |t: &Tensor| f64::try_from(t.abs().max()).unwrap();
        let roughness = |t: &Tensor| {
            let n = t.size()[1];
            let dd = t.narrow(1, 2, n - 2) - t.narrow(1, 1, n - 2) * 2.0 + t.narrow(1, 0, n - 2);
            f64::try_from(dd.abs().mean(Kind::Float)).unwrap()
        };
        assert!(amplitude(&d) < amplitude(&v));
        assert!(
            roughness(&d) < 0.9 * roughness(&v),
            "{} vs {}",
            roughness(&d),
            roughness(&v)
        );
        assert_eq!(d.size(), v.size());
    }
}
