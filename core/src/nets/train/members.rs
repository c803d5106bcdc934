//! A part's AudioNet members and KeyNet, trained side by side on threads
//! ([`super::concurrent`]): each on its own copy of the networks (and of the frozen C-VAE), on
//! shallow copies of the training tensors, drawing from its own generators.

// `x = x + y` on tensors on purpose: tch's `+=` adds in place, which would write into tensors
// that autograd or the cached training data still hold.
#![allow(clippy::assign_op_pattern)]

use tch::{Device, Kind, Tensor, nn};

use super::augment::{Bands, augment, bands, degrade_curve};
use super::fit::{FitPlan, fit};
use super::losses::{amplitude_loss, channel_weights, correlation_loss, masked_mean};
use super::{Net, PartContext, Progress, concurrent, hash_name};
use crate::Result;
use crate::nets::audio_net::AudioNet;
use crate::nets::bundle::{FitReport, PartNets};
use crate::nets::config::{KeyLoss, TrainConfig};
use crate::nets::cvae::Cvae;
use crate::nets::data::{self, Rng, TakeTensors};
use crate::nets::dropout::{self, Dropout};
use crate::nets::key_net::KeyNet;

/// Trains the part's AudioNet members (member k holding out `ctx.holdouts[k]`) for
/// `audio_epochs` and, given `keynet` (its epochs, and the generator whose stream it draws its
/// chunks from), KeyNet; copies the trained weights into `nets`.
pub(super) fn train_audio_nets(
    ctx: &PartContext,
    nets: &PartNets,
    tensors: &[TakeTensors],
    std: &[f64],
    audio_epochs: usize,
    keynet: Option<(usize, &Rng)>,
    progress: &mut dyn Progress,
) -> Result<(Vec<FitReport>, Option<FitReport>)> {
    let data = MemberData::new(ctx, tensors, std);
    let mut jobs: Vec<concurrent::Job<Trained>> = Vec::new();
    for (k, &held) in ctx.holdouts.iter().enumerate() {
        let (data, own) = (data.shallow_clone(), MemberNets::copy(ctx, nets, k)?);
        jobs.push(Box::new(move |p: &mut dyn Progress| {
            let report = data.member(&own, k, held, audio_epochs, p)?;
            Ok(Trained::Member(report, own.vs))
        }));
    }
    if let Some((key_epochs, rng)) = keynet {
        let (data, mut rng) = (data.shallow_clone(), rng.clone());
        let (vs, keys) = own_keynet(ctx, nets)?;
        jobs.push(Box::new(move |p: &mut dyn Progress| {
            let report = data.keynet(&keys, &vs, key_epochs, &mut rng, p)?;
            Ok(Trained::KeyNet(report, vs))
        }));
    }
    let (mut audio, mut keys) = (Vec::new(), None);
    for trained in concurrent::run(jobs, super::threads(ctx.config), progress)? {
        match trained {
            Trained::Member(report, vs) => {
                copy_into(&nets.audio_vs, &vs);
                audio.push(report);
            }
            Trained::KeyNet(report, vs) => {
                copy_into(&nets.keys_vs, &vs);
                keys = Some(report);
            }
        }
    }
    Ok((audio, keys))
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
            (ctx.bands as i64, cfg.cvae.latent, channels),
            ctx.character.conditioned_members().len() as i64,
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
    let members = ctx.character.conditioned_members().len() as i64;
    let keys = KeyNet::new(
        &vs.root(),
        ctx.bands as i64,
        channels,
        members,
        &ctx.config.keys,
    );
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
    bands: Bands,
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
            bands: bands(ctx),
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
            bands: self.bands.shallow_clone(),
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
            let x = augment(&b.features, &ac.augment, &self.bands, rng);
            let out = audio.forward(&x, &b.cond, &Dropout::On(&drops));
            let mut loss = Tensor::zeros([], (Kind::Float, self.device));
            if ac.latent_weight > 0.0
                && let Some(lat) = &b.latent
            {
                loss = loss + (&out.latent - lat).square().mean(Kind::Float) * ac.latent_weight;
            }
            if ac.value_weight > 0.0 || ac.velocity_weight > 0.0 {
                let dec = out.values(cvae, &b.cond);
                let present = b.present.as_ref();
                let err = (&dec - &b.values).square() * &self.weights;
                loss = loss + masked_mean(&err, present) * ac.value_weight;
                // The batch-pooled terms: where a channel is absent both sides are zeroed, no
                // target that is not there (those frames still join the channel's pooled
                // statistics as (0, 0)).
                let (d, v) = match present {
                    Some(m) => (&dec * m, &b.values * m),
                    None => (dec.shallow_clone(), b.values.shallow_clone()),
                };
                if ac.corr_weight > 0.0 {
                    loss = loss + correlation_loss(&d, &v) * ac.corr_weight;
                }
                if ac.amplitude_weight > 0.0 {
                    loss = loss + amplitude_loss(&d, &v) * ac.amplitude_weight;
                }
                if ac.velocity_weight > 0.0 && len > 1 {
                    let l = len as i64;
                    let dv = dec.narrow(1, 1, l - 1) - dec.narrow(1, 0, l - 1);
                    let tv = b.values.narrow(1, 1, l - 1) - b.values.narrow(1, 0, l - 1);
                    let pv = present.map(|m| m.narrow(1, 1, l - 1));
                    loss = loss
                        + masked_mean(&((dv - tv).square() * &self.weights), pv.as_ref())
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
            let x = augment(&b.features, &kc.augment, &self.bands, rng);
            let curve = degrade_curve(&b.values, &kc.curve_augment, rng);
            let y = keynet.forward(&x, &curve, &b.cond, &Dropout::On(&drops));
            let logit = y.select(-1, 0);
            let present = b.present.as_ref();
            let key = match kc.loss {
                KeyLoss::Bce => match present {
                    None => logit.binary_cross_entropy_with_logits(
                        &b.key_soft,
                        None::<&Tensor>,
                        Some(&pos_weight),
                        tch::Reduction::Mean,
                    ),
                    Some(m) => masked_mean(
                        &logit.binary_cross_entropy_with_logits(
                            &b.key_soft,
                            None::<&Tensor>,
                            Some(&pos_weight),
                            tch::Reduction::None,
                        ),
                        Some(m),
                    ),
                },
                KeyLoss::Focal => {
                    // CenterNet: -(1-p)^2 log p at keys, -(1-y)^4 p^2 log(1-p) elsewhere,
                    // normalised by the number of keys.
                    let p = logit.sigmoid();
                    let pos = (-&p + 1.0).square() * logit.log_sigmoid() * &b.key_mask;
                    let neg = (-&b.key_soft + 1.0).pow_tensor_scalar(4.0)
                        * p.square()
                        * (-&logit).log_sigmoid()
                        * (-&b.key_mask + 1.0);
                    let terms = match present {
                        Some(m) => (pos + neg) * m,
                        None => pos + neg,
                    };
                    -terms.sum(Kind::Float) / (b.key_mask.sum(Kind::Float) + 1.0)
                }
            };
            // Every frame counts (KeyNet's slopes are read wherever a key lands), key frames
            // four times as much.
            let weight = match present {
                Some(m) => (&b.key_mask * 3.0 + 1.0) * m,
                None => &b.key_mask * 3.0 + 1.0,
            };
            let se =
                (y.narrow(-1, 1, 2) - &b.slopes)
                    .square()
                    .sum_dim_intlist(-1, false, Kind::Float)
                    * &weight;
            // At least 1: a batch of chunks that all lack the part's channels weighs nothing.
            let slope = se.sum(Kind::Float) / (weight.sum(Kind::Float).clamp_min(1.0) * 2.0);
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
