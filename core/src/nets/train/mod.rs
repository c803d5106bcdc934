//! Training every face part of a character: the C-VAE first, then the cross-fitted AudioNet
//! ensemble (each member holds one take out), and KeyNet on its own, each on a fixed schedule;
//! the members' held-out takes give the part's metrics and its fallback channels, and an emotion
//! probe runs where the data has several emotions. The result is a [`Bundle`].

// `x = x + y` on tensors on purpose: tch's `+=` adds in place, which would write into tensors
// that autograd or the cached training data still hold.
#![allow(clippy::assign_op_pattern)]

mod augment;
mod calibration;
mod concurrent;
mod fit;
mod key_rate;
mod losses;
mod members;
mod part;
mod probe;
mod ridge_blend;
mod validate;

use std::collections::BTreeMap;
use std::time::Instant;

use tch::{Device, Tensor};

use super::bundle::{
    Bundle, BundleHeader, FORMAT, FORMAT_VERSION, FitReport, ManifestEntry, ParentRef, PartHeader,
    SkippedPart, TrainingSummary,
};
use super::config::TrainConfig;
use super::features::{self, FeatureNorm};
use crate::character::Character;
use crate::dataset::{Take, moving_channels};
use crate::metrics;
use crate::{Error, Result};
use part::train_part;

pub(crate) use augment::{Bands, augment};
pub(crate) use fit::{FitPlan, fit};
pub(crate) use losses::{channel_weights, masked_mean};

/// Which network a progress event is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Net {
    Cvae,
    AudioNet,
    KeyNet,
    /// A baseline trained with the same loop (the direct-regression GRU).
    Baseline,
}

impl std::fmt::Display for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Net::Cvae => "C-VAE",
            Net::AudioNet => "AudioNet",
            Net::KeyNet => "KeyNet",
            Net::Baseline => "baseline",
        })
    }
}

/// Receives training progress (the command line draws bars from it; tests ignore it).
pub trait Progress {
    fn start(&mut self, _part: &str, _net: Net, _epochs: usize) {}
    fn epoch(&mut self, _part: &str, _net: Net, _epoch: usize, _train_loss: f64) {}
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
    /// A take the first AudioNet member holds out (its held-out scores come first); default:
    /// the members hold out takes from the last backwards.
    pub validation: Option<usize>,
    pub config: TrainConfig,
    /// Incremental training: start from this bundle's weights, with a shorter schedule.
    pub parent: Option<&'a Bundle>,
    pub device: Device,
}

/// Trains every part of the character and returns the bundle; trainings in one process take
/// turns ([`super::turn`]).
pub fn train(input: &TrainInput, progress: &mut dyn Progress) -> Result<Bundle> {
    let _turn = super::turn::take_turn();
    input
        .config
        .validate()
        .map_err(|e| Error::Invalid(format!("training config: {e}")))?;
    if let Some((take, problem)) = (input.takes.iter())
        .find_map(|t| Some((t, input.character.manner_problem(t.manner.as_deref())?)))
    {
        return Err(Error::Invalid(format!("{}: {problem}", take.name)));
    }
    let cuts = lone_shots(input);
    if cuts.is_empty() {
        return train_takes(input, progress);
    }
    // `origin[j]`: the input take that training take j comes from.
    let (mut takes, mut origin) = (Vec::new(), Vec::new());
    for (i, take) in input.takes.iter().enumerate() {
        match cuts.iter().find(|&&(c, _)| c == i) {
            Some(&(_, pieces)) => {
                progress.message(&format!(
                    "{} is {}'s only take with audio: cut into {pieces} pieces, each AudioNet \
                     holds one out",
                    take.name,
                    match input.character.member(take) {
                        "" => "the character",
                        member => member,
                    },
                ));
                takes.extend(take.cut(pieces));
                origin.extend(std::iter::repeat_n(i, pieces));
            }
            None => {
                takes.push(take.clone());
                origin.push(i);
            }
        }
    }
    let cut = TrainInput {
        character: input.character,
        takes: &takes,
        publish_sha256: (origin.iter())
            .map(|&i| input.publish_sha256.get(i).cloned().unwrap_or_default())
            .collect(),
        validation: input
            .validation
            .and_then(|v| origin.iter().rposition(|&i| i == v)),
        config: input.config.clone(),
        parent: input.parent,
        device: input.device,
    };
    let mut bundle = train_takes(&cut, progress)?;
    // The manifest names the publishes, not the pieces: a take is held out where a piece was.
    let held: Vec<usize> = (bundle.header.manifest.iter().zip(&origin))
        .filter(|(e, _)| e.validation)
        .map(|(_, &i)| i)
        .collect();
    bundle.header.manifest = manifest(input, &held);
    bundle.header.id = bundle.compute_id()?;
    Ok(bundle)
}

/// The takes to cut and into how many pieces: a character's (a cast member's) only take with
/// audio, where it is long enough for two pieces of a training chunk each.
fn lone_shots(input: &TrainInput) -> Vec<(usize, usize)> {
    let config = &input.config;
    let chunk = config.audio.chunk.max(config.keys.chunk);
    let takes = input.takes;
    let member = |i: usize| input.character.member(&takes[i]);
    let heard = |c: &str| {
        (0..takes.len())
            .filter(|&j| member(j) == c && !takes[j].audio.is_empty())
            .count()
    };
    (0..takes.len())
        .filter(|&i| !takes[i].audio.is_empty() && heard(member(i)) == 1)
        .map(|i| {
            (
                i,
                (takes[i].frame_count() / chunk).min(config.audio.members.max(2)),
            )
        })
        .filter(|&(_, pieces)| pieces >= 2)
        .collect()
}

fn train_takes(input: &TrainInput, progress: &mut dyn Progress) -> Result<Bundle> {
    let started = Instant::now();
    let config = &input.config;
    let takes = input.takes;
    if takes.len() < 2 {
        let chunk = config.audio.chunk.max(config.keys.chunk);
        return Err(Error::Invalid(format!(
            "training needs at least two takes, or one with audio of at least {} frames (it is \
             cut in two: each AudioNet holds a piece out); got {} take(s), {} frames",
            2 * chunk,
            takes.len(),
            takes.iter().map(Take::frame_count).sum::<usize>()
        )));
    }
    let fps = takes[0].fps;
    if let Some(t) = takes.iter().find(|t| t.fps != fps) {
        return Err(Error::Invalid(format!(
            "takes at different frame rates: {} is at {} fps, {} at {fps} fps",
            t.name, t.fps, takes[0].name
        )));
    }
    if input.validation.is_some_and(|v| v >= takes.len()) {
        return Err(Error::Invalid("validation take index out of range".into()));
    }
    seed_everything(config);

    let (norm, feature_tensors) = take_features(input)?;
    let (rate, bands) = (norm.rate, norm.bands);
    let with_audio: Vec<usize> = (0..takes.len())
        .filter(|&i| feature_tensors[i].is_some())
        .collect();
    let holdouts = if with_audio.len() >= 2 {
        let members: Vec<&str> = takes.iter().map(|t| input.character.member(t)).collect();
        held_out_takes(
            &with_audio,
            &members,
            input.validation,
            config.audio.members,
        )
    } else {
        Vec::new()
    };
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
        let (channels, constants) = match part_channels(input, &part.name, &all_channels, &moving) {
            Ok(split) => split,
            Err(skip) => {
                progress.message(&format!("part {}: skipped ({})", part.name, skip.reason));
                skipped.push(skip);
                continue;
            }
        };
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
            holdouts: &holdouts,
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

    let trained = Trained {
        parts,
        blobs,
        skipped,
        training: TrainingSummary {
            seconds: started.elapsed().as_secs_f64(),
            parts: part_training,
            incremental: input.parent.is_some(),
        },
    };
    assemble(input, norm, &holdouts, trained)
}

/// A part's moving channels and the constants of its still ones, or why it is skipped (none
/// moves, or they barely move: held at their mean).
fn part_channels(
    input: &TrainInput,
    part: &str,
    all_channels: &[String],
    moving: &[String],
) -> std::result::Result<(Vec<String>, BTreeMap<String, f64>), SkippedPart> {
    let (config, takes) = (&input.config, input.takes);
    let members: Vec<&String> = all_channels
        .iter()
        .filter(|c| input.character.part_of(c).is_some_and(|p| p.name == part))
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
        return Err(SkippedPart {
            name: part.to_string(),
            reason,
            constants,
        });
    }
    Ok((channels, constants))
}

/// What the parts' training made.
struct Trained {
    parts: Vec<PartHeader>,
    blobs: Vec<Vec<u8>>,
    skipped: Vec<SkippedPart>,
    training: TrainingSummary,
}

/// The bundle: its header (the manifest of the takes, the config, the parts) and the weights.
fn assemble(
    input: &TrainInput,
    norm: FeatureNorm,
    holdouts: &[usize],
    trained: Trained,
) -> Result<Bundle> {
    let (config, takes) = (&input.config, input.takes);
    let manifest = manifest(input, holdouts);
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
            fps: takes[0].fps,
            features: norm,
            parts: trained.parts,
            skipped_parts: trained.skipped,
            manifest,
            training: trained.training,
        },
        blobs: trained.blobs,
    };
    bundle.header.id = bundle.compute_id()?;
    Ok(bundle)
}

/// What the bundle was trained on: each take, marked where an AudioNet held it out.
fn manifest(input: &TrainInput, holdouts: &[usize]) -> Vec<ManifestEntry> {
    (input.takes.iter().enumerate())
        .map(|(i, t)| ManifestEntry {
            name: t.name.clone(),
            publish_sha256: input.publish_sha256.get(i).cloned().unwrap_or_default(),
            frames: t.frame_count(),
            emotion: t.emotion.clone(),
            validation: holdouts.contains(&i),
            character: t.character.clone(),
            manner: t.manner.clone(),
        })
        .collect()
}

/// Audio features once per take (`None` for a take without audio), normalised with the
/// statistics of every take (or the parent's).
fn take_features(input: &TrainInput) -> Result<(FeatureNorm, Vec<Option<Tensor>>)> {
    let (config, takes) = (&input.config, input.takes);
    let rate = config.features.rate;
    let raw_features = takes
        .iter()
        .map(|t| features::take_features(t, rate, config.features.floor))
        .collect::<Result<Vec<_>>>()?;
    let bands = crate::audio::MelConfig::default().n_mels;
    let norm = match input.parent {
        Some(p) => p.header.features.clone(),
        None => {
            let train_feats: Vec<&[f32]> =
                raw_features.iter().filter_map(|f| f.as_deref()).collect();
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
    Ok((norm, feature_tensors))
}

fn seed_everything(config: &TrainConfig) {
    tch::manual_seed(config.seed as i64);
    tch::set_num_threads(threads(config) as i32);
}

/// The config's `threads`, or every core.
fn threads(config: &TrainConfig) -> usize {
    if config.threads > 0 {
        config.threads
    } else {
        crate::parallel::cores()
    }
}

/// libtorch's generator, seeded for one stage of a part's training (the C-VAE, the probe), so
/// that changing one stage leaves the others' draws as they were. The networks that train on
/// threads draw from their own generators instead ([`crate::nets::dropout`]).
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

/// What every stage of a part's training reads.
struct PartContext<'a> {
    character: &'a Character,
    takes: &'a [Take],
    features: &'a [Option<Tensor>],
    /// The take each AudioNet member holds out (empty: fewer than two takes with audio).
    holdouts: &'a [usize],
    config: &'a TrainConfig,
    device: Device,
    rate: usize,
    bands: usize,
    part: &'a str,
    norm: &'a FeatureNorm,
}

/// The take each AudioNet holds out: the validation take first (when one is named), then the
/// others from the last backwards, round again when there are more members than takes. Where
/// the takes are of several characters (a cast), the order takes one of each character in
/// turn, so that every member of the cast gets a held-out take as soon as there are AudioNets
/// enough.
fn held_out_takes(
    with_audio: &[usize],
    characters: &[&str],
    validation: Option<usize>,
    members: usize,
) -> Vec<usize> {
    let mut order: Vec<usize> = with_audio.iter().rev().copied().collect();
    if let Some(v) = validation
        && let Some(at) = order.iter().position(|&i| i == v)
    {
        let v = order.remove(at);
        order.insert(0, v);
    }
    // Per character (in order of first appearance), its takes in `order`; then round robin.
    let mut queues: Vec<(&str, std::collections::VecDeque<usize>)> = Vec::new();
    for &i in &order {
        match queues.iter_mut().find(|(c, _)| *c == characters[i]) {
            Some((_, q)) => q.push_back(i),
            None => queues.push((characters[i], [i].into())),
        }
    }
    let mut turns = Vec::with_capacity(order.len());
    while turns.len() < order.len() {
        for (_, q) in &mut queues {
            turns.extend(q.pop_front());
        }
    }
    (0..members.max(1))
        .map(|k| turns[k % turns.len()])
        .collect()
}

fn hash_name(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::held_out_takes;

    #[test]
    fn held_out_takes_go_from_the_last_and_give_each_cast_member_one() {
        let one = ["a"; 4];
        assert_eq!(held_out_takes(&[0, 1, 2, 3], &one, None, 3), [3, 2, 1]);
        assert_eq!(held_out_takes(&[0, 1, 2, 3], &one, Some(1), 3), [1, 3, 2]);
        // More members than takes: round again.
        assert_eq!(held_out_takes(&[0, 2], &one, None, 3), [2, 0, 2]);
        // A cast: b's only take is held out by the second AudioNet, not never.
        let cast = ["a", "b", "a", "a"];
        assert_eq!(held_out_takes(&[0, 1, 2, 3], &cast, None, 3), [3, 1, 2]);
        assert_eq!(held_out_takes(&[0, 1, 2, 3], &cast, Some(1), 2), [1, 3]);
    }
}
