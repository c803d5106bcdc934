//! One face part's training (docs/networks.md): the C-VAE on every take; then the AudioNet
//! ensemble, member k on every take but its held-out one (cross-fitted); then KeyNet where the
//! takes carry the animator's keys. The members' held-out takes score the part, decide which
//! channels follow the audio and which hold the emotion pose, and give the gate its skill. Every
//! schedule runs whole: its length was chosen by cross-validation.

// `x = x + y` on tensors on purpose: tch's `+=` adds in place, which would write into tensors
// that autograd or the cached training data still hold.
#![allow(clippy::assign_op_pattern)]

use std::collections::BTreeMap;

use tch::{Device, Kind, Tensor, nn};

use super::augment::{augment, band_gain, degrade_curve};
use super::fit::{FitPlan, fit};
use super::losses::{channel_weights, correlation_loss, normalised_skill};
use super::probe::emotion_probe;
use super::validate::{HeldOut, held_out_metrics};
use super::{Net, PartContext, Progress, concurrent, hash_name, seed_draws};
use crate::Result;
use crate::dataset::Take;
use crate::infer::{PartDense, dense_from_outputs};
use crate::metrics;
use crate::nets::audio_net::AudioNet;
use crate::nets::bundle::{
    Bundle, EmotionPoses, FitReport, KeySource, PartHeader, PartMetrics, PartNets, PartTraining,
    SlopeSource,
};
use crate::nets::config::{KeyLoss, KeyTraining, Schedule, TrainConfig};
use crate::nets::cvae::Cvae;
use crate::nets::data::{self, Rng, TakeTensors};
use crate::nets::dropout::{self, Dropout};
use crate::nets::key_net::KeyNet;

pub(super) fn train_part(
    ctx: &PartContext,
    channels: Vec<String>,
    constants: BTreeMap<String, f64>,
    parent: Option<(&Bundle, usize)>,
    progress: &mut dyn Progress,
) -> Result<(PartHeader, [Vec<u8>; 3], PartTraining)> {
    let config = ctx.config;
    let (mean, std) = match parent {
        Some((p, i)) => (
            p.header.parts[i].mean.clone(),
            p.header.parts[i].std.clone(),
        ),
        None => normalisation(ctx.takes, &channels),
    };
    let mut tensors: Vec<TakeTensors> = ctx
        .takes
        .iter()
        .zip(ctx.features)
        .map(|(take, f)| {
            data::take_tensors(
                take,
                f.as_ref(),
                &data::condition(ctx.character, &take.emotion),
                &data::PartTargets {
                    channels: &channels,
                    mean: &mean,
                    std: &std,
                    key_sigma: config.keys.sigma,
                },
                ctx.device,
            )
        })
        .collect();

    // Every part's weights start from the run's seed, so that a part's initial weights do not
    // depend on how much the parts trained before it drew.
    tch::manual_seed(config.seed as i64);
    let n_cond = ctx.character.emotions.len();
    let mut nets = PartNets::new(config, channels.len(), n_cond, ctx.bands, ctx.device);
    if let Some((p, i)) = parent {
        nets.load(p.part_blobs(i), ctx.part)?;
    }
    let epochs = |s: &Schedule| -> usize {
        if parent.is_some() {
            (s.epochs as f64 * config.incremental_fraction).ceil() as usize
        } else {
            s.epochs
        }
    };
    let mut rng = Rng(config.seed ^ 0x5EED_0000 ^ hash_name(ctx.part));

    let cvae_report = train_cvae(
        ctx,
        &nets,
        &tensors,
        epochs(&config.cvae.schedule),
        &mut rng,
        progress,
    )?;
    nets.cvae_vs.freeze();
    tch::no_grad(|| {
        for t in &mut tensors {
            let (mu, _) = nets.cvae.encode(&t.values, &t.cond);
            t.latent = Some(mu);
        }
    });
    let recon_skill = tch::no_grad(|| {
        let x = Tensor::cat(&tensors.iter().map(|t| &t.values).collect::<Vec<_>>(), 0);
        let c = Tensor::cat(&tensors.iter().map(|t| &t.cond).collect::<Vec<_>>(), 0);
        let (mu, _) = nets.cvae.encode(&x, &c);
        normalised_skill(&nets.cvae.decode(&mu, &c), &x, &std)
    });
    let poses = emotion_poses(&tensors, n_cond, &mean, &std)?;

    let mut header = PartHeader {
        name: ctx.part.to_string(),
        channels,
        mean,
        std,
        constants,
        has_audio_net: false,
        has_key_net: false,
        key_threshold: 0.5,
        slopes: SlopeSource::Decoded,
        keys_from: KeySource::Reduction,
        fallback: Vec::new(),
        poses: Some(poses),
        calibration: Vec::new(),
        metrics: PartMetrics {
            cvae_recon_skill: recon_skill,
            ..PartMetrics::default()
        },
    };
    let holdouts = ctx.holdouts;
    let mut audio_reports = Vec::new();
    let mut keys_report = None;
    if !holdouts.is_empty() {
        let data = MemberData::new(ctx, &tensors, &header.std);
        let keynet = trains_keynet(config.keys.train, ctx.takes);
        let (audio_epochs, key_epochs) = (
            epochs(&config.audio.schedule),
            epochs(&config.keys.schedule),
        );
        // Each job gets its own copy of the networks it trains (and of the frozen C-VAE).
        let mut jobs: Vec<concurrent::Job<Trained>> = Vec::new();
        for (k, &held) in holdouts.iter().enumerate() {
            let (data, own) = (data.shallow_clone(), MemberNets::copy(ctx, &nets, k)?);
            jobs.push(Box::new(move |p: &mut dyn Progress| {
                let report = data.member(&own, k, held, audio_epochs, p)?;
                Ok(Trained::Member(report, own.vs))
            }));
        }
        if keynet {
            let (data, mut rng) = (data.shallow_clone(), rng.clone());
            let (vs, keys) = own_keynet(ctx, &nets)?;
            jobs.push(Box::new(move |p: &mut dyn Progress| {
                let report = data.keynet(&keys, &vs, key_epochs, &mut rng, p)?;
                Ok(Trained::KeyNet(report, vs))
            }));
        }
        for trained in concurrent::run(jobs, super::threads(config), progress)? {
            match trained {
                Trained::Member(report, vs) => {
                    copy_into(&nets.audio_vs, &vs);
                    audio_reports.push(report);
                }
                Trained::KeyNet(report, vs) => {
                    copy_into(&nets.keys_vs, &vs);
                    keys_report = Some(report);
                }
            }
        }
        header.has_audio_net = true;
        header.has_key_net = keynet;
        score_held_out(ctx, &nets, &mut header, &tensors, holdouts, progress);
    } else {
        progress.message(&format!(
            "part {}: fewer than two takes with audio: only the C-VAE is trained (rebuild skill \
             on the training takes {recon_skill:.3})",
            ctx.part
        ));
    }
    // The probe draws from its own seed: its classifier and samples must not move when a
    // network's training changes how many numbers it drew.
    seed_draws(config, ctx.part, 0x0E40_7000);
    let probe_take = holdouts.first().copied().unwrap_or(tensors.len() - 1);
    header.metrics.emotion = emotion_probe(&nets, &tensors, probe_take, ctx)?;
    if let Some(e) = &header.metrics.emotion {
        progress.message(&format!(
            "part {}: emotion probe over {}: classifier on real held-out frames {:.1} %, on \
             decoded prior samples {:.1} %, on swapped-emotion decodes {:.1} %",
            ctx.part,
            e.emotions.join("/"),
            100.0 * e.real_accuracy,
            100.0 * e.prior_accuracy,
            100.0 * e.swapped_accuracy
        ));
    }
    let blobs = nets.save(header.has_audio_net, header.has_key_net)?;
    Ok((
        header,
        blobs,
        PartTraining {
            name: ctx.part.to_string(),
            seconds: 0.0,
            cvae: Some(cvae_report),
            audio: audio_reports.first().cloned(),
            members: audio_reports,
            keys: keys_report,
            from_parent: parent.is_some(),
        },
    ))
}

/// Per channel, the mean and standard deviation over every take that has it (values are
/// normalised by them).
fn normalisation(takes: &[Take], channels: &[String]) -> (Vec<f64>, Vec<f64>) {
    channels
        .iter()
        .map(|name| {
            let vals: Vec<f64> = takes
                .iter()
                .filter_map(|t| t.channel_index(name).map(|i| &t.values[i]))
                .flatten()
                .copied()
                .collect();
            let m = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
            (m, metrics::std(&vals).max(1e-3))
        })
        .unzip()
}

/// KeyNet learns where the animator puts keys: it trains when asked, or (`auto`) when some take
/// carries the animator's own keys rather than the reduction rule's.
fn trains_keynet(when: KeyTraining, takes: &[Take]) -> bool {
    match when {
        KeyTraining::Always => true,
        KeyTraining::Never => false,
        KeyTraining::Auto => takes.iter().any(|t| t.animator_keys),
    }
}

fn train_cvae(
    ctx: &PartContext,
    nets: &PartNets,
    tensors: &[TakeTensors],
    epochs: usize,
    rng: &mut Rng,
    progress: &mut dyn Progress,
) -> Result<FitReport> {
    let cv = &ctx.config.cvae;
    let x_all = Tensor::cat(&tensors.iter().map(|t| &t.values).collect::<Vec<_>>(), 0);
    let c_all = Tensor::cat(&tensors.iter().map(|t| &t.cond).collect::<Vec<_>>(), 0);
    let n = x_all.size()[0];
    let steps = ((n as f64 / cv.batch as f64 * cv.epoch_fraction).ceil() as usize).max(1);
    seed_draws(ctx.config, ctx.part, 0x0C0A_E000);
    let cvae = &nets.cvae;
    let mut step = |_: &mut Rng| {
        let idx = Tensor::randint(n, [cv.batch as i64], (Kind::Int64, ctx.device));
        let (loss, _, _) = cvae.loss(
            &x_all.index_select(0, &idx),
            &c_all.index_select(0, &idx),
            cv.kl_weight,
        );
        loss
    };
    fit(
        &nets.cvae_vs,
        &FitPlan {
            schedule: &cv.schedule,
            epochs,
            steps,
            part: ctx.part,
            net: Net::Cvae,
        },
        rng,
        &mut step,
        progress,
    )
}

/// The emotion-conditioned mean pose a channel that does not follow the audio holds: per channel
/// a least-squares fit of the values on the emotion weights over every training frame, so that
/// the neutral pose is the mean of the unlabelled frames and each emotion's moves it as the takes
/// labelled with it do (an emotion no take carries leaves the pose neutral).
fn emotion_poses(
    tensors: &[TakeTensors],
    emotions: usize,
    mean: &[f64],
    std: &[f64],
) -> Result<EmotionPoses> {
    let _guard = tch::no_grad_guard();
    {
        let y = Tensor::cat(&tensors.iter().map(|t| &t.values).collect::<Vec<_>>(), 0)
            .to_kind(Kind::Double);
        let c = Tensor::cat(&tensors.iter().map(|t| &t.cond).collect::<Vec<_>>(), 0)
            .to_kind(Kind::Double);
        let n = y.size()[0];
        let x = Tensor::cat(&[Tensor::ones([n, 1], (Kind::Double, y.device())), c], 1);
        // A light ridge keeps the solve defined for emotions no frame carries.
        let gram = x.transpose(0, 1).matmul(&x)
            + Tensor::eye(emotions as i64 + 1, (Kind::Double, y.device())) * 1e-6 * n as f64;
        let coef = Tensor::f_linalg_solve(&gram, &x.transpose(0, 1).matmul(&y), true)?
            .to_device(tch::Device::Cpu);
        let row = |r: i64| -> Vec<f64> { Vec::<f64>::try_from(coef.get(r)).unwrap_or_default() };
        let neutral = row(0);
        let units = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .enumerate()
                .map(|(ch, x)| x * std[ch] + mean[ch])
                .collect()
        };
        Ok(EmotionPoses {
            neutral: units(&neutral),
            emotions: (1..=emotions as i64)
                .map(|e| {
                    let d = row(e);
                    units(
                        &neutral
                            .iter()
                            .zip(&d)
                            .map(|(a, b)| a + b)
                            .collect::<Vec<_>>(),
                    )
                })
                .collect(),
        })
    }
}

/// What a job trained: its report and the variables it trained.
enum Trained {
    Member(FitReport, nn::VarStore),
    KeyNet(FitReport, nn::VarStore),
}

/// An AudioNet member on a variable store of its own (under the same names as in the part's
/// ensemble, its weights copied from there), with a frozen copy of the part's C-VAE.
struct MemberNets {
    vs: nn::VarStore,
    audio: AudioNet,
    _cvae_vs: nn::VarStore,
    cvae: Cvae,
}

impl MemberNets {
    fn copy(ctx: &PartContext, nets: &PartNets, k: usize) -> Result<Self> {
        let cfg = ctx.config;
        let channels = nets.cvae.channels;
        let mut vs = nn::VarStore::new(ctx.device);
        let root = match nets.audio.members.len() {
            1 => vs.root(),
            _ => vs.root() / format!("m{k}"),
        };
        let audio = AudioNet::new(
            &root,
            ctx.bands as i64,
            cfg.cvae.latent,
            channels,
            &cfg.audio,
        );
        vs.copy(&nets.audio_vs)?;
        let mut cvae_vs = nn::VarStore::new(ctx.device);
        let cvae = Cvae::new(&cvae_vs.root(), channels, nets.cvae.cond, &cfg.cvae);
        cvae_vs.copy(&nets.cvae_vs)?;
        cvae_vs.freeze();
        Ok(MemberNets {
            vs,
            audio,
            _cvae_vs: cvae_vs,
            cvae,
        })
    }
}

/// KeyNet on a variable store of its own, its weights copied from the part's.
fn own_keynet(ctx: &PartContext, nets: &PartNets) -> Result<(nn::VarStore, KeyNet)> {
    let mut vs = nn::VarStore::new(ctx.device);
    let channels = nets.cvae.channels;
    let keys = KeyNet::new(&vs.root(), ctx.bands as i64, channels, &ctx.config.keys);
    vs.copy(&nets.keys_vs)?;
    Ok((vs, keys))
}

/// Copies `src`'s variables into the same names of `dst`.
fn copy_into(dst: &nn::VarStore, src: &nn::VarStore) {
    let targets = dst.variables();
    tch::no_grad(|| {
        for (name, value) in src.variables() {
            if let Some(t) = targets.get(&name) {
                t.shallow_clone().copy_(&value);
            }
        }
    });
}

/// What every AudioNet member and KeyNet train on: the takes with audio, in chunks. Its tensors
/// are shallow copies, one set per job's thread.
struct MemberData<'a> {
    config: &'a TrainConfig,
    part: &'a str,
    rate: usize,
    device: Device,
    tensors: Vec<TakeTensors>,
    weights: Tensor,
    gain_band: Tensor,
}

impl<'a> MemberData<'a> {
    fn new(ctx: &'a PartContext<'a>, tensors: &[TakeTensors], std: &[f64]) -> Self {
        MemberData {
            config: ctx.config,
            part: ctx.part,
            rate: ctx.rate,
            device: ctx.device,
            tensors: tensors.iter().map(TakeTensors::shallow_clone).collect(),
            weights: channel_weights(std, ctx.config.audio.channel_weight_power, ctx.device),
            gain_band: band_gain(ctx),
        }
    }

    fn shallow_clone(&self) -> Self {
        MemberData {
            tensors: self
                .tensors
                .iter()
                .map(TakeTensors::shallow_clone)
                .collect(),
            weights: self.weights.shallow_clone(),
            gain_band: self.gain_band.shallow_clone(),
            ..*self
        }
    }

    /// The takes with audio, but `held`.
    fn takes_without(&self, held: Option<usize>) -> Vec<&TakeTensors> {
        self.tensors
            .iter()
            .enumerate()
            .filter(|&(i, t)| Some(i) != held && t.features.is_some())
            .map(|(_, t)| t)
            .collect()
    }

    /// Chunk length and steps per epoch over `takes` (at least `min_steps`, and 1).
    fn steps(
        takes: &[&TakeTensors],
        chunk: usize,
        batch: usize,
        fraction: f64,
        min_steps: usize,
    ) -> (usize, usize) {
        let shortest = takes.iter().map(|t| t.frames).min().unwrap_or(0);
        let frames: usize = takes.iter().map(|t| t.frames).sum();
        let len = chunk.min(shortest);
        let steps = (frames as f64 / (len * batch).max(1) as f64 * fraction).ceil() as usize;
        (len, steps.max(min_steps).max(1))
    }

    /// AudioNet member `k`, on every take with audio but `held`, against the C-VAE's latent and,
    /// through its frozen decoder (and the head straight onto them, per `audio.output`), onto the
    /// values.
    fn member(
        &self,
        nets: &MemberNets,
        k: usize,
        held: usize,
        epochs: usize,
        progress: &mut dyn Progress,
    ) -> Result<FitReport> {
        let ac = &self.config.audio;
        let takes = self.takes_without(Some(held));
        let (len, steps) = Self::steps(&takes, ac.chunk, ac.batch, ac.epoch_fraction, ac.min_steps);
        // Each member draws from its own seeds.
        let salt = hash_name(self.part) ^ (k as u64) << 32;
        let mut rng = Rng(self.config.seed ^ 0x0A0D_1000 ^ salt);
        let drops = dropout::generator(self.config.seed ^ 0x0A0D_D409 ^ salt);
        let (audio, cvae) = (&nets.audio, &nets.cvae);
        let mut step = |rng: &mut Rng| {
            let b = data::sample_batch(&takes, rng, ac.batch, len, self.rate);
            let x = augment(&b.features, &ac.augment, &self.gain_band, rng);
            let out = audio.forward(&x, &Dropout::On(&drops));
            let mut loss = Tensor::zeros([], (Kind::Float, self.device));
            if ac.latent_weight > 0.0
                && let Some(lat) = &b.latent
            {
                loss = loss + (&out.latent - lat).square().mean(Kind::Float) * ac.latent_weight;
            }
            if ac.value_weight > 0.0 || ac.velocity_weight > 0.0 {
                let dec = out.values(cvae, &b.cond);
                let err = (&dec - &b.values).square() * &self.weights;
                loss = loss + err.mean(Kind::Float) * ac.value_weight;
                if ac.corr_weight > 0.0 {
                    loss = loss + correlation_loss(&dec, &b.values) * ac.corr_weight;
                }
                if ac.velocity_weight > 0.0 && len > 1 {
                    let l = len as i64;
                    let dv = dec.narrow(1, 1, l - 1) - dec.narrow(1, 0, l - 1);
                    let tv = b.values.narrow(1, 1, l - 1) - b.values.narrow(1, 0, l - 1);
                    loss = loss
                        + ((dv - tv).square() * &self.weights).mean(Kind::Float)
                            * ac.velocity_weight;
                }
            }
            loss
        };
        fit(
            &nets.vs,
            &FitPlan {
                schedule: &ac.schedule,
                epochs,
                steps,
                part: self.part,
                net: Net::AudioNet,
            },
            &mut rng,
            &mut step,
            progress,
        )
    }

    /// KeyNet on every take with audio: the truth curve made to look decoded as its curve input.
    fn keynet(
        &self,
        keynet: &KeyNet,
        vs: &nn::VarStore,
        epochs: usize,
        rng: &mut Rng,
        progress: &mut dyn Progress,
    ) -> Result<FitReport> {
        let kc = &self.config.keys;
        let takes = self.takes_without(None);
        let (len, steps) = Self::steps(&takes, kc.chunk, kc.batch, kc.epoch_fraction, 1);
        let pos_weight = Tensor::from_slice(&[kc.pos_weight as f32]).to_device(self.device);
        let drops = dropout::generator(self.config.seed ^ 0x0CEF_D409 ^ hash_name(self.part));
        let mut step = |rng: &mut Rng| {
            let b = data::sample_batch(&takes, rng, kc.batch, len, self.rate);
            let x = augment(&b.features, &kc.augment, &self.gain_band, rng);
            let curve = degrade_curve(&b.values, &kc.curve_augment, rng);
            let y = keynet.forward(&x, &curve, &Dropout::On(&drops));
            let logit = y.select(-1, 0);
            let key = match kc.loss {
                KeyLoss::Bce => logit.binary_cross_entropy_with_logits(
                    &b.key_soft,
                    None::<&Tensor>,
                    Some(&pos_weight),
                    tch::Reduction::Mean,
                ),
                KeyLoss::Focal => {
                    // CenterNet: -(1-p)^2 log p at keys, -(1-y)^4 p^2 log(1-p) elsewhere,
                    // normalised by the number of keys.
                    let p = logit.sigmoid();
                    let pos = (-&p + 1.0).square() * logit.log_sigmoid() * &b.key_mask;
                    let neg = (-&b.key_soft + 1.0).pow_tensor_scalar(4.0)
                        * p.square()
                        * (-&logit).log_sigmoid()
                        * (-&b.key_mask + 1.0);
                    -(pos + neg).sum(Kind::Float) / (b.key_mask.sum(Kind::Float) + 1.0)
                }
            };
            // Every frame counts (KeyNet's slopes are read wherever a key lands), key frames
            // four times as much.
            let weight = &b.key_mask * 3.0 + 1.0;
            let se =
                (y.narrow(-1, 1, 2) - &b.slopes)
                    .square()
                    .sum_dim_intlist(-1, false, Kind::Float)
                    * &weight;
            let slope = se.sum(Kind::Float) / (weight.sum(Kind::Float) * 2.0);
            key + slope * kc.slope_weight
        };
        fit(
            vs,
            &FitPlan {
                schedule: &kc.schedule,
                epochs,
                steps,
                part: self.part,
                net: Net::KeyNet,
            },
            rng,
            &mut step,
            progress,
        )
    }
}

/// Fits `header.calibration` on the held-out curves (value units, pooled over the takes) and
/// applies it to them: per channel that follows the audio, the least-squares line from the curve
/// to the truth with its gain held within 0-1. The held-out scores after it are in-sample for
/// these two numbers per channel.
fn calibrate(
    header: &mut PartHeader,
    dense: &mut [PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
) {
    let mut map = Vec::with_capacity(header.channels.len());
    for (ch, name) in header.channels.iter().enumerate() {
        if header.fallback.contains(name) {
            map.push([0.0, 1.0]);
            continue;
        }
        let pred: Vec<f64> = dense
            .iter()
            .flat_map(|d| d.values[ch].iter().copied())
            .collect();
        let truth: Vec<f64> = holdouts
            .iter()
            .flat_map(|&h| tensors[h].raw[ch].iter().copied())
            .collect();
        let (offset, gain) = shrinking_line(&pred, &truth);
        for d in dense.iter_mut() {
            for v in &mut d.values[ch] {
                *v = offset + gain * *v;
            }
        }
        // In normalised units: (offset + gain * (mean + std * v) - mean) / std.
        let (m, s) = (header.mean[ch], header.std[ch]);
        map.push([(offset + (gain - 1.0) * m) / s, gain]);
    }
    header.calibration = map;
}

/// The least-squares line `truth ~ offset + gain * pred` with the gain held within 0-1 (the
/// offset refit for it); a still `pred` keeps gain 1.
fn shrinking_line(pred: &[f64], truth: &[f64]) -> (f64, f64) {
    let (mp, mt) = (metrics::mean(pred), metrics::mean(truth));
    let (mut cov, mut var) = (0.0, 0.0);
    for (p, t) in pred.iter().zip(truth) {
        cov += (p - mp) * (t - mt);
        var += (p - mp).powi(2);
    }
    // A still prediction (up to rounding) has no line to fit.
    let gain = if var > 1e-12 * pred.len() as f64 {
        (cov / var).clamp(0.0, 1.0)
    } else {
        1.0
    };
    (mt - gain * mp, gain)
}

/// Scores the part on the members' held-out takes (member k's curves on its own held-out take),
/// decides which channels fall back to the emotion pose, which slopes the key file takes, and
/// records the metrics the gate reads.
fn score_held_out(
    ctx: &PartContext,
    nets: &PartNets,
    header: &mut PartHeader,
    tensors: &[TakeTensors],
    holdouts: &[usize],
    progress: &mut dyn Progress,
) {
    let rate = ctx.rate;
    let mut dense: Vec<_> = tch::no_grad(|| {
        holdouts
            .iter()
            .enumerate()
            .map(|(k, &h)| {
                let t = &tensors[h];
                let f = t.features.as_ref().expect("held-out takes have audio");
                let out = nets.audio.members[k].forward_take(f, t.frames, rate);
                dense_from_outputs(nets, header, &[out], f, t.frames, &t.cond, rate)
            })
            .collect()
    });
    // Per channel, the skill of the audio's curves pooled over the held-out takes, and their
    // correlation take by take (a pooled correlation mixes the takes' offsets in, and a channel
    // still in one take says nothing there).
    let c = header.channels.len();
    let mut channel_skill = Vec::with_capacity(c);
    let mut channel_corr = Vec::with_capacity(c);
    for ch in 0..c {
        let (mut sse, mut sst) = (0.0, 0.0);
        let mut corrs = Vec::new();
        for (d, &h) in dense.iter().zip(holdouts) {
            let (pred, truth) = (&d.values[ch], &tensors[h].raw[ch]);
            sse += pred
                .iter()
                .zip(truth)
                .map(|(p, t)| (p - t).powi(2))
                .sum::<f64>();
            sst += truth
                .iter()
                .map(|t| (t - header.mean[ch]).powi(2))
                .sum::<f64>();
            if metrics::std(truth) > metrics::CORR_MIN_STD {
                corrs.push(metrics::pearson(pred, truth));
            }
        }
        channel_skill.push(1.0 - sse / sst.max(1e-12));
        channel_corr.push((!corrs.is_empty()).then(|| metrics::mean(&corrs)));
    }
    // A channel still on every held-out take has no evidence against the audio: it keeps it.
    header.fallback = header
        .channels
        .iter()
        .zip(&channel_corr)
        .filter(|(_, r)| r.is_some_and(|r| r <= ctx.config.audio.fallback_corr))
        .map(|(n, _)| n.clone())
        .collect();
    header.metrics.channel_skill = channel_skill;
    header.metrics.channel_corr = channel_corr;
    if ctx.config.audio.calibrate {
        calibrate(header, &mut dense, tensors, holdouts);
    }
    let held: Vec<HeldOut> = dense
        .iter()
        .zip(holdouts)
        .map(|(d, &h)| held_out_metrics(d, header, &tensors[h], ctx))
        .collect();
    let (dense_scores, keynet_scores, slopes) = HeldOut::combine(&held, header.has_key_net);
    header.slopes = slopes;
    // KeyNet keys the file where its keys rebuilt the held-out takes at least as well as the rule
    // on the decoded curve (KeyNet saw those takes' keys in training, so a tie goes its way only
    // where the rule does not do better).
    header.keys_from = if header.has_key_net && keynet_scores.skill >= dense_scores.skill {
        KeySource::Keynet
    } else {
        KeySource::Reduction
    };
    let keys_scores = match header.keys_from {
        KeySource::Keynet => keynet_scores,
        KeySource::Reduction => dense_scores,
    };
    let names: Vec<&str> = holdouts.iter().map(|&h| tensors[h].name.as_str()).collect();
    header.metrics.validation_take = names.join(", ");
    header.metrics.rebuild_skill_keynet = HeldOut::mean_rebuild(&held, true);
    header.metrics.rebuild_skill_decoded = HeldOut::mean_rebuild(&held, false);
    progress.message(&format!(
        "part {}: held out by the AudioNets: {}; dense skill {:.3} corr {:.3} jitter {:.2}; key \
         file ({}) skill {:.3} corr {:.3} jitter {:.2} key_f1 {:.3} key_ratio {:.2}",
        ctx.part,
        header.metrics.validation_take,
        dense_scores.skill,
        dense_scores.corr,
        dense_scores.jitter_ratio,
        match header.keys_from {
            KeySource::Keynet => "KeyNet",
            KeySource::Reduction => "reduction rule",
        },
        keys_scores.skill,
        keys_scores.corr,
        keys_scores.jitter_ratio,
        keys_scores.key_f1,
        keys_scores.key_count_ratio,
    ));
    if !header.fallback.is_empty() {
        let why: Vec<String> = header
            .channels
            .iter()
            .zip(&header.metrics.channel_corr)
            .filter(|(n, _)| header.fallback.contains(n))
            .map(|(n, r)| format!("{n} ({:.3})", r.unwrap_or(f64::NAN)))
            .collect();
        let all = header.fallback.len() == header.channels.len();
        progress.message(&format!(
            "part {}: {} the audio does not predict ({} mean held-out correlation <= {}): {} the \
             emotion-conditioned mean pose with few keys",
            ctx.part,
            if all {
                "the whole part falls back:".to_string()
            } else {
                format!("{} of {} channels fall back:", header.fallback.len(), c)
            },
            why.join(", "),
            ctx.config.audio.fallback_corr,
            if all { "it holds" } else { "they hold" },
        ));
    }
    header.metrics.dense = Some(dense_scores);
    header.metrics.keys = Some(keys_scores);
}

#[cfg(test)]
mod tests {
    use super::shrinking_line;

    #[test]
    fn the_calibration_line_shrinks_overshoot_and_never_amplifies() {
        // The prediction moves twice as much as the truth, around an offset: gain 1/2.
        let truth: Vec<f64> = (0..50).map(|i| (i as f64 * 0.3).sin()).collect();
        let pred: Vec<f64> = truth.iter().map(|t| 0.4 + 2.0 * t).collect();
        let (offset, gain) = shrinking_line(&pred, &truth);
        assert!(
            (gain - 0.5).abs() < 1e-9 && (offset + 0.2).abs() < 1e-9,
            "{offset} {gain}"
        );
        // Too little motion is left alone (gain 1, the mean moved onto the truth's).
        let small: Vec<f64> = truth.iter().map(|t| 1.0 + 0.5 * t).collect();
        let (offset, gain) = shrinking_line(&small, &truth);
        assert_eq!(gain, 1.0);
        assert!((offset - (metrics_mean(&truth) - metrics_mean(&small))).abs() < 1e-9);
        // Anti-correlated: gain 0, the truth's mean.
        let anti: Vec<f64> = truth.iter().map(|t| -t).collect();
        assert_eq!(shrinking_line(&anti, &truth).1, 0.0);
        // A still prediction: gain 1.
        assert_eq!(shrinking_line(&[0.3; 10], &truth[..10]).1, 1.0);
    }

    fn metrics_mean(v: &[f64]) -> f64 {
        crate::metrics::mean(v)
    }
}
