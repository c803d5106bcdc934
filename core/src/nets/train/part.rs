//! One face part's training (docs/networks.md): the C-VAE on every take; then the AudioNet
//! ensemble, member k on every take but its held-out one (cross-fitted); then KeyNet where the
//! takes carry the animator's keys. The members' held-out takes score the part, decide which
//! channels follow the audio and which hold the emotion pose, and give the gate its skill. Every
//! schedule runs whole: its length was chosen by cross-validation.

// `x = x + y` on tensors on purpose: tch's `+=` adds in place, which would write into tensors
// that autograd or the cached training data still hold.
#![allow(clippy::assign_op_pattern)]

use std::collections::BTreeMap;

use tch::{Kind, Tensor};

use super::calibration::calibrate;
use super::fit::{FitPlan, fit};
use super::key_rate::{fit_key_rate, member_of, rate_message};
use super::losses::normalised_skill;
use super::probe::emotion_probe;
use super::ridge_blend::fit_ridge_blend;
use super::validate::{HeldOut, held_out_metrics};
use super::{Net, PartContext, Progress, hash_name, members, seed_draws};
use crate::Result;
use crate::dataset::Take;
use crate::infer::{PartDense, dense_from_outputs};
use crate::metrics;
use crate::nets::bundle::{
    Bundle, EmotionPoses, EmotionProbe, FitReport, KeySource, PartHeader, PartMetrics, PartNets,
    PartTraining, RidgeBlend, SlopeSource,
};
use crate::nets::config::{KeyTraining, Schedule};
use crate::nets::data::{self, Rng, TakeTensors};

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
    let mut tensors = part_tensors(ctx, &channels, &mean, &std);

    // Every part's weights start from the run's seed, so that a part's initial weights do not
    // depend on how much the parts trained before it drew.
    tch::manual_seed(config.seed as i64);
    let n_cond = ctx.character.condition_len();
    let mut nets = PartNets::new(config, channels.len(), ctx.character, ctx.bands, ctx.device);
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

    let (cvae_report, recon_skill) = cvae_stage(
        ctx,
        &mut nets,
        &mut tensors,
        &std,
        epochs(&config.cvae.schedule),
        &mut rng,
        progress,
    )?;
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
        member_calibration: Vec::new(),
        key_rate: None,
        ridge: None,
        metrics: PartMetrics {
            cvae_recon_skill: recon_skill,
            ..PartMetrics::default()
        },
    };
    let holdouts = ctx.holdouts;
    let (mut audio_reports, mut keys_report) = (Vec::new(), None);
    if !holdouts.is_empty() {
        let keynet = trains_keynet(config.keys.train, ctx.takes);
        (audio_reports, keys_report) = members::train_audio_nets(
            ctx,
            &nets,
            &tensors,
            &header.std,
            epochs(&config.audio.schedule),
            keynet.then(|| (epochs(&config.keys.schedule), &rng)),
            progress,
        )?;
        header.has_audio_net = true;
        header.has_key_net = keynet;
        score_held_out(ctx, &nets, &mut header, &tensors, holdouts, progress)?;
    } else {
        progress.message(&format!(
            "part {}: fewer than two takes with audio: only the C-VAE is trained (rebuild skill \
             on the training takes {recon_skill:.3})",
            ctx.part
        ));
    }
    header.metrics.emotion = probe_stage(ctx, &nets, &tensors, progress)?;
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

/// The part's tensors of every take.
fn part_tensors(
    ctx: &PartContext,
    channels: &[String],
    mean: &[f64],
    std: &[f64],
) -> Vec<TakeTensors> {
    let targets = data::PartTargets {
        channels,
        mean,
        std,
        key_sigma: ctx.config.keys.sigma,
    };
    ctx.takes
        .iter()
        .zip(ctx.features)
        .map(|(take, f)| {
            let cond = ctx
                .character
                .condition(&take.emotion, ctx.character.member(take));
            data::take_tensors(take, f.as_ref(), &cond, &targets, ctx.device)
        })
        .collect()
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
    let m_all = tensors.iter().any(|t| t.present.is_some()).then(|| {
        let masks: Vec<Tensor> = tensors
            .iter()
            .map(|t| match &t.present {
                Some(p) => p.shallow_clone(),
                None => t.values.ones_like(),
            })
            .collect();
        Tensor::cat(&masks, 0)
    });
    let n = x_all.size()[0];
    let steps = ((n as f64 / cv.batch as f64 * cv.epoch_fraction).ceil() as usize).max(1);
    seed_draws(ctx.config, ctx.part, 0x0C0A_E000);
    let cvae = &nets.cvae;
    let mut step = |_: &mut Rng| {
        let idx = Tensor::randint(n, [cv.batch as i64], (Kind::Int64, ctx.device));
        let (loss, _, _) = cvae.loss(
            &x_all.index_select(0, &idx),
            &c_all.index_select(0, &idx),
            m_all.as_ref().map(|m| m.index_select(0, &idx)).as_ref(),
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

/// The C-VAE on every take, then frozen; each take's latent mean; the C-VAE's rebuild skill on
/// the training takes.
fn cvae_stage(
    ctx: &PartContext,
    nets: &mut PartNets,
    tensors: &mut [TakeTensors],
    std: &[f64],
    epochs: usize,
    rng: &mut Rng,
    progress: &mut dyn Progress,
) -> Result<(FitReport, f64)> {
    let report = train_cvae(ctx, nets, tensors, epochs, rng, progress)?;
    nets.cvae_vs.freeze();
    tch::no_grad(|| {
        for t in tensors.iter_mut() {
            let (mu, _) = nets.cvae.encode(&t.values, &t.cond);
            t.latent = Some(mu);
        }
    });
    let recon_skill = tch::no_grad(|| {
        let x = Tensor::cat(&tensors.iter().map(|t| &t.values).collect::<Vec<_>>(), 0);
        let c = Tensor::cat(&tensors.iter().map(|t| &t.cond).collect::<Vec<_>>(), 0);
        let (mu, _) = nets.cvae.encode(&x, &c);
        normalised_skill(&nets.cvae.decode(&mu, &c), &x, std)
    });
    Ok((report, recon_skill))
}

/// The emotion probe (where the data has several emotions), on the first held-out take.
fn probe_stage(
    ctx: &PartContext,
    nets: &PartNets,
    tensors: &[TakeTensors],
    progress: &mut dyn Progress,
) -> Result<Option<EmotionProbe>> {
    // The probe draws from its own seed: its classifier and samples must not move when a
    // network's training changes how many numbers it drew.
    seed_draws(ctx.config, ctx.part, 0x0E40_7000);
    let probe_take = ctx.holdouts.first().copied().unwrap_or(tensors.len() - 1);
    let probe = emotion_probe(nets, tensors, probe_take, ctx)?;
    if let Some(e) = &probe {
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
    Ok(probe)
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
) -> Result<()> {
    let rate = ctx.rate;
    let mut dense: Vec<_> = tch::no_grad(|| {
        holdouts
            .iter()
            .enumerate()
            .map(|(k, &h)| {
                let t = &tensors[h];
                let f = t.features.as_ref().expect("held-out takes have audio");
                let out = nets.audio.members[k].forward_take(f, t.frames, rate, &t.cond);
                dense_from_outputs(nets, header, &[out], f, t.frames, &t.cond, rate)
            })
            .collect()
    });
    let scores = channel_scores(
        header,
        &dense,
        tensors,
        holdouts,
        ctx.config.audio.fallback_z,
    );
    // A channel still on every held-out take has no evidence against the audio: it keeps it.
    header.fallback = header
        .channels
        .iter()
        .zip(scores.corr.iter().zip(&scores.chance))
        .filter(|(_, (r, chance))| {
            let bar = ctx
                .config
                .audio
                .fallback_corr
                .max(chance.unwrap_or(f64::MIN));
            r.is_some_and(|r| r <= bar)
        })
        .map(|(n, _)| n.clone())
        .collect();
    header.metrics.channel_skill = scores.skill;
    header.metrics.channel_corr = scores.corr;
    header.metrics.channel_corr_chance = scores.chance;
    calibrate(ctx, header, &mut dense, tensors, holdouts);
    header.ridge = fit_ridge_blend(ctx, nets, header, &mut dense, tensors, holdouts)?;
    if let Some(m) = ridge_message(ctx, header.ridge.as_ref()) {
        progress.message(&m);
    }
    if ctx.config.keys.fit_rate {
        header.key_rate = fit_key_rate(ctx, header, &dense, tensors, holdouts);
        if let Some(rate) = &header.key_rate {
            for (d, &h) in dense.iter_mut().zip(holdouts) {
                d.key_rate = rate.of(member_of(ctx, h));
            }
        }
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
    if ctx.character.cast.is_some() {
        header.metrics.members = member_scores(ctx, header, &held, holdouts);
    }
    let names: Vec<&str> = holdouts.iter().map(|&h| tensors[h].name.as_str()).collect();
    header.metrics.validation_take = names.join(", ");
    let held_refs: Vec<&HeldOut> = held.iter().collect();
    header.metrics.rebuild_skill_keynet = HeldOut::mean_rebuild(&held_refs, true);
    header.metrics.rebuild_skill_decoded = HeldOut::mean_rebuild(&held_refs, false);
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
    if let Some(rate) = &header.key_rate {
        progress.message(&rate_message(ctx, rate));
    }
    if !header.fallback.is_empty() {
        progress.message(&fallback_message(ctx, header));
    }
    header.metrics.dense = Some(dense_scores);
    header.metrics.keys = Some(keys_scores);
    Ok(())
}

/// What the log says of the ridge blend (nothing where the config has none).
fn ridge_message(ctx: &PartContext, blend: Option<&RidgeBlend>) -> Option<String> {
    blend.map(|b| {
        let borrow = b.borrow.map_or(String::new(), |w| {
            format!(
                "; one ridge per member, the others' takes weighing {w} in each (audio.ridge_cast)"
            )
        });
        format!(
            "part {}: ridge takes {:.2} of the curve, its move smoothed by {} frames \
             (audio.ridge_share, audio.ridge_smooth; penalty {} chosen on the held-out takes{borrow})",
            ctx.part, b.share, b.smooth, b.alpha
        )
    })
}

/// A cast's key-file scores per member, over the held-out takes of that member that have some
/// of the part's channels.
fn member_scores(
    ctx: &PartContext,
    header: &PartHeader,
    held: &[HeldOut],
    holdouts: &[usize],
) -> BTreeMap<String, metrics::Scores> {
    let mut by_member: BTreeMap<&str, Vec<&HeldOut>> = BTreeMap::new();
    for (h, &take) in held.iter().zip(holdouts).filter(|(h, _)| h.channels() > 0) {
        by_member
            .entry(ctx.character.member(&ctx.takes[take]))
            .or_default()
            .push(h);
    }
    by_member
        .into_iter()
        .map(|(member, held)| {
            // The part's choices (keys and slopes) hold for every member.
            let scores = match header.keys_from {
                KeySource::Keynet => HeldOut::keynet_scores(&held, header.slopes),
                KeySource::Reduction => HeldOut::dense_scores(&held),
            };
            (member.to_string(), scores)
        })
        .collect()
}

/// Per channel, the skill of the audio's curves pooled over the held-out takes, and their
/// correlation take by take (a pooled correlation mixes the takes' offsets in, and a channel
/// still in one take says nothing there).
fn channel_scores(
    header: &PartHeader,
    dense: &[PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
    z: f64,
) -> ChannelScores {
    let c = header.channels.len();
    let mut scores = ChannelScores::default();
    for ch in 0..c {
        let (mut sse, mut sst) = (0.0, 0.0);
        let (mut corrs, mut variance) = (Vec::new(), 0.0);
        for (d, &h) in dense.iter().zip(holdouts) {
            if !tensors[h].has[ch] {
                continue;
            }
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
                // Under no relation a take's correlation has variance about 1 / N_eff.
                variance += 1.0 / metrics::effective_samples(pred, truth);
            }
        }
        scores.skill.push(1.0 - sse / sst.max(1e-12));
        let moving = !corrs.is_empty();
        scores.corr.push(moving.then(|| metrics::mean(&corrs)));
        scores
            .chance
            .push(moving.then(|| z * variance.sqrt() / corrs.len() as f64));
    }
    scores
}

/// Per channel (in the part's order), what the held-out takes say of the audio's curve
/// (`PartMetrics::channel_skill`, `channel_corr`, `channel_corr_chance`).
#[derive(Default)]
struct ChannelScores {
    skill: Vec<f64>,
    corr: Vec<Option<f64>>,
    chance: Vec<Option<f64>>,
}

/// What the log says of the channels that fall back, and why.
fn fallback_message(ctx: &PartContext, header: &PartHeader) -> String {
    let c = header.channels.len();
    let m = &header.metrics;
    let why: Vec<String> = header
        .channels
        .iter()
        .enumerate()
        .filter(|(_, n)| header.fallback.contains(n))
        .map(|(i, n)| {
            let r = m.channel_corr[i].unwrap_or(f64::NAN);
            match m.channel_corr_chance.get(i).copied().flatten() {
                Some(chance) if r > ctx.config.audio.fallback_corr => {
                    format!("{n} ({r:.3}, chance alone reaches {chance:.3})")
                }
                _ => format!("{n} ({r:.3})"),
            }
        })
        .collect();
    let all = header.fallback.len() == header.channels.len();
    let z = ctx.config.audio.fallback_z;
    format!(
        "part {}: {} the audio does not predict ({} mean held-out correlation <= {}{}): {} the \
         emotion-conditioned mean pose with few keys",
        ctx.part,
        if all {
            "the whole part falls back:".to_string()
        } else {
            format!("{} of {} channels fall back:", header.fallback.len(), c)
        },
        why.join(", "),
        ctx.config.audio.fallback_corr,
        if z > 0.0 {
            format!(", or than {z} standard errors of chance")
        } else {
            String::new()
        },
        if all { "it holds" } else { "they hold" },
    )
}
