//! Inference: a model bundle and 16 kHz audio -> dense decoded curves, key probabilities and
//! slopes per part -> sparse keys through the artist's controls ([`crate::controls`]).
//!
//! Keys land where KeyNet puts them (its strongest peaks; per channel as many as the reduction
//! rule puts on the decoded curve at the animators' key rate times the key density), take
//! their values from the decoded curve and their slopes from KeyNet or from the decoded curve
//! (whichever rebuilt the decoded curve better on the validation take, recorded in the bundle),
//! so that the Hermite curve through them follows the decoded animation.

use tch::{Device, Kind, Tensor};

use crate::controls::{self, Slopes};
use crate::formats::keys::KeyChannel;
use crate::formats::settings::{Settings, TangentFilter};
use crate::nets::audio_net::{AudioOut, mean_values};
use crate::nets::bundle::{
    Bundle, BundleHeader, KeySource, PartHeader, PartNets, RidgeBlend, SlopeSource,
};
use crate::nets::condition;
use crate::nets::data;
use crate::nets::features::{self, FeatureNorm};
use crate::{Error, Result};

mod take_rate;
pub(crate) use take_rate::density_matching;
pub use take_rate::ensemble_rate;

/// A loaded model, ready to infer.
pub struct Model {
    pub header: BundleHeader,
    parts: Vec<PartNets>,
    device: Device,
}

/// One part's dense outputs on a take, in raw value units.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PartDense {
    pub part: String,
    pub channels: Vec<String>,
    /// `[channel][frame]` decoded values.
    pub values: Vec<Vec<f64>>,
    /// `[channel][frame]` KeyNet's key probability.
    pub key_prob: Vec<Vec<f32>>,
    /// `[channel][frame]` KeyNet's in and out slopes (value units per frame).
    pub in_slope: Vec<Vec<f64>>,
    pub out_slope: Vec<Vec<f64>>,
    /// `[channel][frame]` the curve KeyNet read (decoded with the neutral condition), where it
    /// differs from `values` (an emotion mix); `None`: it is `values`.
    #[serde(skip)]
    pub neutral_values: Option<Vec<Vec<f64>>>,
    /// The reduction rule's density for who speaks ([`PartHeader::key_rate`]; 1: none), on an
    /// ensemble's mean raised to key it as densely as each member's curve ([`ensemble_rate`]).
    pub key_rate: f64,
}

impl PartDense {
    /// `[channel]` the reduction rule's key frames, at `density`
    /// ([`crate::curve::Reduction::with_density`]), on the curve KeyNet read. KeyNet places as
    /// many keys as there are, so that the count follows each channel's motion in this take, and
    /// KeyNet decides where they go.
    pub fn rule_frames(&self, density: f64) -> Vec<Vec<usize>> {
        rule_key_frames(self.rule_curves(), density)
    }

    /// `[channel][frame]` the curve KeyNet read, in value units.
    pub fn rule_curves(&self) -> &[Vec<f64>] {
        self.neutral_values.as_ref().unwrap_or(&self.values)
    }
}

/// What to infer.
#[derive(Debug, Clone, Default)]
pub struct InferOptions {
    /// The shot frame the audio starts at (the first key frame).
    pub start_frame: i64,
    /// Frames to animate; default: the audio's duration at the model's frame rate.
    pub frames: Option<usize>,
    pub settings: Settings,
    /// Also write the channels that never move in training, as one key at their constant.
    pub constants: bool,
    /// Where the key frames come from (the bundle's choice per part unless asked otherwise).
    pub keying: Keying,
    /// Who speaks: required by a cast's model trained with the character condition (one of its
    /// members); otherwise, where given, it must be a character the model was trained for.
    pub character: Option<String>,
}

/// Where key frames come from (`audio2rig infer --keying auto|keynet|reduction|every-frame`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Keying {
    /// Per part, whichever of KeyNet and the reduction rule rebuilt the held-out takes better
    /// (recorded in the bundle).
    #[default]
    Auto,
    /// KeyNet's peaks (the model's own keys).
    #[cfg_attr(feature = "clap", value(name = "keynet"))]
    KeyNet,
    /// The reduction rule on the decoded dense curve (what a dense tool would give: the
    /// comparison KeyNet is measured against).
    Reduction,
    /// A key on every frame: the decoded curve itself (baking).
    EveryFrame,
}

impl Model {
    pub fn new(bundle: &Bundle, device: Device) -> Result<Self> {
        let parts = (0..bundle.header.parts.len())
            .map(|i| bundle.part_nets(i, device))
            .collect::<Result<Vec<_>>>()?;
        for p in &bundle.header.parts {
            if !p.has_audio_net {
                return Err(Error::Invalid(format!(
                    "model {}: part {:?} has no audio networks (it was trained on data without \
                     audio), so it cannot animate from a WAV",
                    bundle.header.id, p.name
                )));
            }
        }
        Ok(Model {
            header: bundle.header.clone(),
            parts,
            device,
        })
    }

    /// The frame count of `samples` of 16 kHz audio at the model's frame rate.
    pub fn frames_for(&self, samples: usize) -> usize {
        (samples as f64 / f64::from(crate::audio::TARGET_RATE) * self.header.fps).floor() as usize
    }

    /// [`Self::frames_for`], or why `samples` of 16 kHz audio are too short to key (callers that
    /// know the file put its name on the reason).
    pub fn frames_or_reason(&self, samples: usize) -> Result<usize, String> {
        match self.frames_for(samples) {
            0 => Err(format!(
                "the audio lasts {:.1} ms, shorter than one animation frame ({:.1} ms at {} fps)",
                samples as f64 * 1e3 / f64::from(crate::audio::TARGET_RATE),
                1e3 / self.header.fps,
                self.header.fps
            )),
            frames => Ok(frames),
        }
    }

    /// Normalised sub-frame features `[frames * rate, bands]` of 16 kHz mono audio.
    pub fn features(&self, audio: &[f32], frames: usize) -> Result<Tensor> {
        features_tensor(
            &self.header.features,
            audio,
            self.header.fps,
            frames,
            self.device,
        )
    }

    /// The networks' condition at every frame `start_frame + i`: the emotion weights
    /// ([`controls::emotion_conditions`]), then, for a conditioned cast, the one-hot of
    /// `character` (of `manner`, or the cast's default, for a cast by manner). A cast's model
    /// without a member to condition on, or a character or manner the model was not trained
    /// for, is an error that names the ones it was.
    pub fn conditions(
        &self,
        emotion: Option<&crate::formats::settings::EmotionSpec>,
        character: Option<&str>,
        manner: Option<&str>,
        start_frame: i64,
        frames: usize,
    ) -> Result<Vec<Vec<f32>>> {
        let c = &self.header.character;
        let members = c.conditioned_members();
        let trained_for = || match &c.cast {
            Some(cast) => format!("the cast {:?} of {}", c.name, cast.members.join(", ")),
            None => format!("character {:?}", c.name),
        };
        let member = match c.manners() {
            Some(cast) => {
                if let Some(name) = character.filter(|&n| n != c.name) {
                    return Err(Error::Invalid(format!(
                        "the model is for {:?}, not for {name:?}",
                        c.name
                    )));
                }
                let m = c.member_of(&c.name, manner);
                if !cast.members.iter().any(|x| x == m) {
                    return Err(Error::Invalid(format!(
                        "the model of {:?} keys in the manners {}, not in {m:?}",
                        c.name,
                        cast.members.join(", ")
                    )));
                }
                Some(m)
            }
            None => match (character, manner) {
                (_, Some(m)) => {
                    return Err(Error::Invalid(format!(
                        "the model is for {}, which has no manners: drop the manner {m:?}",
                        trained_for()
                    )));
                }
                (Some(name), None) if !c.accepts(name) => {
                    return Err(Error::Invalid(format!(
                        "the model is for {}, not for {name:?}",
                        trained_for()
                    )));
                }
                (None, None) if !members.is_empty() => {
                    return Err(Error::Invalid(format!(
                        "the model is for {}: name the character who speaks",
                        trained_for()
                    )));
                }
                (other, None) => other,
            },
        };
        if let Some(name) = member
            && members.iter().any(|m| m == name)
            && !(self.header.manifest.iter())
                .any(|t| c.member_of(&t.character, t.manner.as_deref()) == name)
        {
            // Its condition column never saw a frame: what it would give is untrained.
            return Err(Error::Invalid(format!(
                "the model of the cast {:?} was trained without a take of {name:?}: publish a \
                 shot of {name:?} and retrain the cast",
                c.name
            )));
        }
        let mut cond = controls::emotion_conditions(emotion, &c.emotions, start_frame, frames)?;
        for row in &mut cond {
            row.extend(
                members
                    .iter()
                    .map(|m| f32::from(u8::from(Some(m.as_str()) == member))),
            );
        }
        Ok(cond)
    }

    /// Dense outputs of every part for the given features and per-frame condition
    /// ([`Self::conditions`]).
    pub fn dense(&self, features: &Tensor, frames: usize, cond: &[Vec<f32>]) -> Vec<PartDense> {
        let cond = cond_tensor(cond, self.header.character.condition_len(), self.device);
        self.parts
            .iter()
            .zip(&self.header.parts)
            .map(|(nets, header)| {
                part_dense(
                    nets,
                    header,
                    features,
                    frames,
                    &cond,
                    self.header.features.rate,
                )
            })
            .collect()
    }

    /// Keys for every animated channel of 16 kHz mono `audio` with the settings' controls.
    pub fn infer(&self, audio: &[f32], opts: &InferOptions) -> Result<Vec<KeyChannel>> {
        opts.settings.validate()?;
        // An explicit count of 0 is refused by `check_frames` below.
        let frames = match opts.frames {
            Some(frames) => frames,
            None => self.frames_or_reason(audio.len()).map_err(Error::Invalid)?,
        };
        let fps = self.header.fps;
        crate::limits::check_frames(frames, fps, "frames")
            .and_then(|()| {
                let end = opts.start_frame.saturating_add(frames as i64 - 1);
                crate::limits::check_frame_range(opts.start_frame, end, fps)
            })
            .map_err(Error::Invalid)?;
        let _guard = tch::no_grad_guard();
        let features = self.features(audio, frames)?;
        let cond = self.conditions(
            opts.settings.emotion.as_ref(),
            opts.character.as_deref(),
            opts.settings.manner.as_deref(),
            opts.start_frame,
            frames,
        )?;
        let dense = self.dense(&features, frames, &cond);
        let mut out = Vec::new();
        for (d, header) in dense.iter().zip(&self.header.parts) {
            let part = self
                .header
                .character
                .parts
                .iter()
                .find(|p| p.name == d.part);
            out.extend(part_keys(
                d,
                header,
                part,
                &opts.settings,
                opts.start_frame,
                self.header.config.keys.min_spacing,
                match (opts.keying, header.keys_from) {
                    // A part without KeyNet (trained on dense takes) is keyed by the rule.
                    (Keying::Auto | Keying::KeyNet, _) if !header.has_key_net => Keying::Reduction,
                    (Keying::Auto, KeySource::Keynet) => Keying::KeyNet,
                    (Keying::Auto, KeySource::Reduction) => Keying::Reduction,
                    (keying, _) => keying,
                },
            ));
        }
        if opts.constants {
            let constants = self
                .header
                .parts
                .iter()
                .map(|p| (&p.name, &p.constants))
                .chain(
                    self.header
                        .skipped_parts
                        .iter()
                        .map(|p| (&p.name, &p.constants)),
                );
            for (part, values) in constants {
                for (name, &v) in values {
                    out.push(KeyChannel {
                        name: name.clone(),
                        part: part.clone(),
                        keys: vec![crate::curve::Key::smooth(opts.start_frame as f64, v, 0.0)],
                    });
                }
            }
        }
        Ok(out)
    }
}

/// Features of audio as the networks read them.
pub fn features_tensor(
    norm: &FeatureNorm,
    audio: &[f32],
    fps: f64,
    frames: usize,
    device: Device,
) -> Result<Tensor> {
    let mel = features::log_mel(audio)?;
    let mut f = features::subframe_mel(&mel, fps, frames, 0.0, norm.rate, norm.floor);
    norm.apply(&mut f);
    Ok(Tensor::from_slice(&f)
        .view([(frames * norm.rate) as i64, norm.bands as i64])
        .to_device(device))
}

/// `[frames][condition]` -> a `[frames, condition]` tensor.
pub fn cond_tensor(cond: &[Vec<f32>], emotions: usize, device: Device) -> Tensor {
    let flat: Vec<f32> = cond.iter().flatten().copied().collect();
    Tensor::from_slice(&flat)
        .view([cond.len() as i64, emotions as i64])
        .to_device(device)
}

/// A part's dense outputs (no gradients): the AudioNet ensemble's mean, with the ridge head's
/// share where the part has one, and the key rate raised for the mean's smoothness.
pub fn part_dense(
    nets: &PartNets,
    header: &PartHeader,
    features: &Tensor,
    frames: usize,
    cond: &Tensor,
    rate: usize,
) -> PartDense {
    let _guard = tch::no_grad_guard();
    let outs = nets.audio.outputs_take(features, frames, rate, cond);
    let mut dense = dense_from_outputs(nets, header, &outs, features, frames, cond, rate);
    let speaker = condition::speaker(cond, nets.keys.members);
    let ridge = match (&header.ridge, nets.ridge_for(speaker)) {
        (Some(blend), Some(head)) => {
            Some((blend, data::columns(&head.predict(features, frames, rate))))
        }
        _ => None,
    };
    if let Some((blend, ridge)) = &ridge {
        blend_ridge(&mut dense, ridge, blend, &header.fallback);
    }
    if header.key_rate.is_some() && outs.len() > 1 {
        // The rate was measured on the channels that follow the audio, on one member's curve
        // (blended as the key file's is).
        let kept: Vec<usize> = (0..dense.channels.len())
            .filter(|&c| !header.fallback.contains(&dense.channels[c]))
            .collect();
        let members: Vec<Vec<Vec<f64>>> = member_rule_curves(nets, header, &outs, cond)
            .into_iter()
            .map(|mut curves| {
                kept.iter()
                    .map(|&c| {
                        let mut curve = std::mem::take(&mut curves[c]);
                        if let Some((blend, ridge)) = &ridge {
                            let delta = ridge_move(&ridge[c], &curve, blend);
                            curve.iter_mut().zip(&delta).for_each(|(v, d)| *v += d);
                        }
                        curve
                    })
                    .collect()
            })
            .collect();
        let mean: Vec<Vec<f64>> = kept
            .iter()
            .map(|&c| dense.rule_curves()[c].clone())
            .collect();
        dense.key_rate = ensemble_rate(&mean, &members, dense.key_rate);
    }
    dense
}

/// The ridge blend's move of a curve that follows the audio, from its neutral curve: `share
/// (ridge - neutral)`, smoothed by `blend.smooth` frames.
fn ridge_move(ridge: &[f64], neutral: &[f64], blend: &RidgeBlend) -> Vec<f64> {
    let delta: Vec<f64> = ridge
        .iter()
        .zip(neutral)
        .map(|(r, n)| blend.share * (r - n))
        .collect();
    controls::gaussian_smooth(&delta, blend.smooth)
}

/// Moves the curves that follow the audio by `blend.share` of the way from the neutral curve to
/// `ridge` (`[channel][frame]`, value units): `values + share (ridge - neutral)`, the move
/// smoothed by `blend.smooth` frames, so that an emotion mix moves the blend as it moved the
/// networks' curve. Fallback channels hold their pose.
pub fn blend_ridge(
    dense: &mut PartDense,
    ridge: &[Vec<f64>],
    blend: &RidgeBlend,
    fallback: &[String],
) {
    for (ch, r) in ridge.iter().enumerate() {
        if fallback.contains(&dense.channels[ch]) {
            continue;
        }
        let delta = ridge_move(r, &dense.rule_curves()[ch], blend);
        let mut curves = vec![&mut dense.values[ch]];
        if let Some(n) = dense.neutral_values.as_mut() {
            curves.push(&mut n[ch]);
        }
        for curve in curves {
            for (v, d) in curve.iter_mut().zip(&delta) {
                *v += d;
            }
        }
    }
}

/// `[member][channel][frame]` each AudioNet's own curve under `cond` with its emotion weights
/// zeroed (the curve KeyNet and the rule read), in value units.
fn member_rule_curves(
    nets: &PartNets,
    header: &PartHeader,
    outs: &[AudioOut],
    cond: &Tensor,
) -> Vec<Vec<Vec<f64>>> {
    let fallback = FallbackMask::new(header, cond.device());
    let calibration = Calibration::new(header, nets, cond);
    let (neutral_cond, _) = emotion_neutral(cond, nets.keys.members);
    outs.iter()
        .map(|o| {
            let v = calibration.apply(o.values(&nets.cvae, &neutral_cond));
            let v = fallback.apply(v, &neutral_cond).to_kind(Kind::Float);
            value_units(data::columns(&v), Some(&header.mean), &header.std)
        })
        .collect()
}

/// A part's dense outputs from AudioNet outputs (their mean): the values under `cond`, the
/// fallback channels holding the emotion pose, and KeyNet's outputs where the part has KeyNet.
pub fn dense_from_outputs(
    nets: &PartNets,
    header: &PartHeader,
    outs: &[AudioOut],
    features: &Tensor,
    frames: usize,
    cond: &Tensor,
    rate: usize,
) -> PartDense {
    let _guard = tch::no_grad_guard();
    let fallback = FallbackMask::new(header, cond.device());
    let calibration = Calibration::new(header, nets, cond);
    let audio_values = |c: &Tensor| calibration.apply(mean_values(outs, &nets.cvae, c));
    let values = fallback.apply(audio_values(cond), cond);
    let (neutral_cond, neutral) = emotion_neutral(cond, nets.keys.members);
    let curve = if neutral {
        values.shallow_clone()
    } else {
        // KeyNet reads the neutral curve, so that the emotion mix changes the poses and not
        // where keys go (an emotion key at frame 100 must leave the keys before it alone, and
        // KeyNet's GRU looks both ways). A cast's member stays: it is who speaks, not a mood.
        fallback.apply(audio_values(&neutral_cond), &neutral_cond)
    };
    let denorm = |cols: Vec<Vec<f64>>, shift: bool| {
        value_units(cols, shift.then_some(header.mean.as_slice()), &header.std)
    };
    let (key_prob, in_slope, out_slope) = if header.has_key_net {
        let k = nets.keys.forward_take(features, &curve, cond, frames, rate);
        (
            key_probabilities(&k),
            denorm(data::columns(&k.select(2, 1)), false),
            denorm(data::columns(&k.select(2, 2)), false),
        )
    } else {
        (Vec::new(), Vec::new(), Vec::new())
    };
    PartDense {
        part: header.name.clone(),
        channels: header.channels.clone(),
        values: denorm(data::columns(&values.to_kind(Kind::Float)), true),
        key_prob,
        in_slope,
        out_slope,
        neutral_values: (!neutral).then(|| denorm(data::columns(&curve), true)),
        key_rate: header
            .key_rate
            .as_ref()
            .map_or(1.0, |r| r.of(condition::speaker(cond, nets.keys.members))),
    }
}

/// The per-channel affine map of the audio's normalised values fit on the held-out takes
/// (`PartHeader::calibration`), a cast member's own where it speaks.
struct Calibration {
    /// `[1, channels]` offsets and gains; None: the identity.
    map: Option<(Tensor, Tensor)>,
}

impl Calibration {
    fn new(header: &PartHeader, nets: &PartNets, cond: &Tensor) -> Self {
        let lines = condition::speaker(cond, nets.keys.members)
            .and_then(|m| header.member_calibration.get(m))
            .unwrap_or(&header.calibration);
        let c = lines.len() as i64;
        if c == 0 || c != header.channels.len() as i64 {
            return Calibration { map: None };
        }
        let device = cond.device();
        let column = |i: usize| -> Tensor {
            let v: Vec<f32> = lines.iter().map(|p| p[i] as f32).collect();
            Tensor::from_slice(&v).view([1, c]).to_device(device)
        };
        Calibration {
            map: Some((column(0), column(1))),
        }
    }

    fn apply(&self, values: Tensor) -> Tensor {
        match &self.map {
            Some((offset, gain)) => values * gain + offset,
            None => values,
        }
    }
}

/// The channels that hold the emotion pose instead of following the audio, as a mask over the
/// part's channels, and their poses (normalised).
struct FallbackMask {
    /// `[1, channels]`, 1 on a fallback channel; None when no channel falls back.
    mask: Option<Tensor>,
    /// `[1, channels]` the neutral pose and `[emotions, channels]` each emotion's minus it.
    neutral: Tensor,
    deltas: Tensor,
}

impl FallbackMask {
    fn new(header: &PartHeader, device: Device) -> Self {
        let c = header.channels.len() as i64;
        let norm = |v: &[f64]| -> Vec<f32> {
            v.iter()
                .zip(header.mean.iter().zip(&header.std))
                .map(|(x, (m, s))| ((x - m) / s) as f32)
                .collect()
        };
        let poses = header
            .poses
            .as_ref()
            .filter(|_| !header.fallback.is_empty());
        let Some(poses) = poses else {
            let zeros = Tensor::zeros([1, c], (Kind::Float, device));
            return FallbackMask {
                mask: None,
                neutral: zeros.shallow_clone(),
                deltas: zeros,
            };
        };
        let mask: Vec<f32> = header
            .channels
            .iter()
            .map(|n| f32::from(u8::from(header.fallback.contains(n))))
            .collect();
        let neutral = norm(&poses.neutral);
        let deltas: Vec<f32> = poses
            .emotions
            .iter()
            .flat_map(|e| norm(e).into_iter().zip(&neutral).map(|(a, b)| a - b))
            .collect();
        let e = poses.emotions.len() as i64;
        FallbackMask {
            mask: Some(Tensor::from_slice(&mask).view([1, c]).to_device(device)),
            neutral: Tensor::from_slice(&neutral).view([1, c]).to_device(device),
            deltas: Tensor::from_slice(&deltas).view([e, c]).to_device(device),
        }
    }

    /// `values [frames, channels]` with the fallback channels replaced by the pose that the
    /// condition `cond [frames, emotions]` blends.
    fn apply(&self, values: Tensor, cond: &Tensor) -> Tensor {
        let Some(mask) = &self.mask else {
            return values;
        };
        let pose = if self.deltas.size()[0] == cond.size()[1] && cond.size()[1] > 0 {
            &self.neutral + cond.matmul(&self.deltas)
        } else {
            self.neutral.expand_as(&values)
        };
        &values * (-mask + 1.0) + pose * mask
    }
}

/// `cond [frames, emotions + members]` with its emotion weights zeroed (the last `members`
/// columns, a cast's member one-hot, kept), and whether that is `cond` itself.
fn emotion_neutral(cond: &Tensor, members: i64) -> (Tensor, bool) {
    let emotions = condition::emotion_columns(cond, members);
    if f64::try_from(emotions.abs().max()).is_ok_and(|m| m == 0.0) {
        return (cond.shallow_clone(), true);
    }
    let zero = emotions.zeros_like();
    let neutral = if members > 0 {
        Tensor::cat(&[zero, condition::member_columns(cond, members)], 1)
    } else {
        zero
    };
    (neutral, false)
}

/// KeyNet's whole-take output `[frames, channels, 3]` -> `[channel][frame]` key probability.
pub fn key_probabilities(k: &Tensor) -> Vec<Vec<f32>> {
    data::columns(&k.select(-1, 0).sigmoid())
        .into_iter()
        .map(|c| c.into_iter().map(|v| v as f32).collect())
        .collect()
}

/// Normalised `[channel][frame]` columns back to value units: times each channel's `std`, plus
/// its `mean` (none for slopes).
pub fn value_units(cols: Vec<Vec<f64>>, mean: Option<&[f64]>, std: &[f64]) -> Vec<Vec<f64>> {
    cols.into_iter()
        .enumerate()
        .map(|(c, col)| {
            let shift = mean.map_or(0.0, |m| m[c]);
            col.into_iter().map(|v| v * std[c] + shift).collect()
        })
        .collect()
}

/// The reduction rule's key count at `density` over every channel of `channels`
/// (`[channel][frame]`, value units).
pub fn rule_key_count(channels: &[Vec<f64>], density: f64) -> usize {
    rule_key_frames(channels, density)
        .iter()
        .map(Vec::len)
        .sum()
}

/// Per channel, the frames the reduction rule at `density` keys on a curve (`[channel][frame]`,
/// value units).
pub fn rule_key_frames(channels: &[Vec<f64>], density: f64) -> Vec<Vec<usize>> {
    let rule = crate::curve::Reduction::default().with_density(density);
    channels
        .iter()
        .map(|values| {
            rule.reduce(values, 0.0)
                .iter()
                .map(|k| k.frame as usize)
                .collect()
        })
        .collect()
}

/// The reduction rule that keys `channel` of a part at the artist's `density`: at the part's
/// key rate times it, but a channel holding the emotion pose (in `fallback`) keeps the density alone,
/// as the rate was measured on the channels that follow the audio.
pub fn channel_rule(
    dense: &PartDense,
    fallback: &[String],
    channel: &str,
    density: f64,
) -> crate::curve::Reduction {
    let rate = match fallback.iter().any(|f| f == channel) {
        true => 1.0,
        false => dense.key_rate,
    };
    crate::curve::Reduction::default().with_density(density * rate)
}

/// A part's keys through the controls: smoothing, value filter, keys (the reduction rule's at
/// the density, or KeyNet's strongest peaks, as many per channel as [`PartDense::rule_frames`]
/// at the key rate times the density), the animation rate, then tangents (or stepped keys).
pub fn part_keys(
    dense: &PartDense,
    header: &PartHeader,
    part: Option<&crate::character::Part>,
    settings: &Settings,
    start_frame: i64,
    min_spacing: usize,
    keying: Keying,
) -> Vec<KeyChannel> {
    // A part without KeyNet (trained on dense takes) is keyed by the reduction rule.
    let keying = match keying {
        Keying::KeyNet | Keying::Auto if dense.key_prob.is_empty() => Keying::Reduction,
        k => k,
    };
    let sigma = controls::smooth_sigma(part, &dense.part, settings);
    let filters = settings.filters.clone().unwrap_or_default();
    let density = settings.key_density.unwrap_or(1.0);
    // Keys come at the animators' key rate times the artist's density: KeyNet keys as many
    // frames as the rule would there, and the rule keys there itself. The rate exists only where
    // takes carry the animator's keys (1 on dense takes, where it cost detail:
    // docs/experiments.md, "Key rate").
    let rule_frames = match keying {
        Keying::KeyNet | Keying::Auto => dense.rule_frames(density * dense.key_rate),
        Keying::Reduction | Keying::EveryFrame => Vec::new(),
    };
    let tangent = filters.tangent.unwrap_or(match header.slopes {
        SlopeSource::Keynet => TangentFilter::Model,
        SlopeSource::Decoded => TangentFilter::Clamped,
    });
    // The channels are keyed independently: on every core (a long take's keying is a tenth
    // of `infer`'s time on one).
    crate::parallel::map_in_order(&dense.channels, crate::parallel::cores(), |c, name| {
        let mut values = controls::gaussian_smooth(&dense.values[c], sigma);
        controls::filter_values(&mut values, filters.value.as_ref());
        let n = values.len();
        // A channel holding the emotion pose is keyed by the rule on its own curve: a key at
        // each end, and where the emotion mix moves it (KeyNet reads the neutral curve,
        // which holds still there).
        let keying = match keying {
            Keying::KeyNet | Keying::Auto if header.fallback.contains(name) => Keying::Reduction,
            k => k,
        };
        let reduction = channel_rule(dense, &header.fallback, name, density);
        let mut frames = match keying {
            Keying::KeyNet | Keying::Auto => controls::pick_top_keys(
                &dense.key_prob[c],
                rule_frames[c].len(),
                min_spacing,
                &rule_frames[c],
            ),
            Keying::EveryFrame => (0..n).collect(),
            Keying::Reduction => reduction
                .reduce(&values, 0.0)
                .iter()
                .map(|k| k.frame as usize)
                .collect(),
        };
        if let Some(rate) = filters.rate {
            frames = controls::snap_to_rate(&frames, rate, n);
        }
        let keys = match settings.stepped {
            Some(hold) => {
                let frames = controls::stepped(&frames, hold, n);
                controls::stepped_keys(&values, &frames, start_frame)
            }
            // The rule's own keys and slopes, unless a rate or a tangent filter asks otherwise.
            None if keying == Keying::Reduction
                && filters.rate.is_none_or(|r| r <= 1)
                && filters.tangent.is_none() =>
            {
                reduction.reduce(&values, start_frame as f64)
            }
            None => {
                let tangent = match keying {
                    Keying::KeyNet | Keying::Auto => tangent,
                    _ => filters.tangent.unwrap_or(TangentFilter::Clamped),
                };
                let per_frame = dense
                    .in_slope
                    .get(c)
                    .zip(dense.out_slope.get(c))
                    .map(|(i, o)| (i.as_slice(), o.as_slice()));
                let slopes = Slopes::for_filter(tangent, per_frame);
                controls::keys_at(&values, &frames, start_frame, &slopes)
            }
        };
        KeyChannel {
            name: name.clone(),
            part: dense.part.clone(),
            keys,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(values: Vec<Vec<f64>>) -> PartDense {
        PartDense {
            part: "mouth".into(),
            channels: vec!["jaw".into(), "lid".into()],
            values,
            key_prob: Vec::new(),
            in_slope: Vec::new(),
            out_slope: Vec::new(),
            neutral_values: None,
            key_rate: 1.0,
        }
    }

    #[test]
    fn the_blend_moves_towards_ridge_by_its_share_and_smooths_only_the_move() {
        // Ridge sits 1 above the jaw, with a frame-to-frame zigzag on top; the lid falls back.
        let n = 40;
        let jaw: Vec<f64> = (0..n).map(|f| (f as f64 * 0.3).sin()).collect();
        let ridge_jaw: Vec<f64> = (jaw.iter().enumerate())
            .map(|(f, v)| v + 1.0 + if f % 2 == 0 { 0.5 } else { -0.5 })
            .collect();
        let ridge = vec![ridge_jaw, vec![9.0; n]];
        let blend = |smooth: f64| {
            let mut d = dense(vec![jaw.clone(), vec![0.2; n]]);
            let b = RidgeBlend {
                share: 0.5,
                alpha: 1.0,
                smooth,
                borrow: None,
            };
            blend_ridge(&mut d, &ridge, &b, &["lid".to_string()]);
            d.values
        };
        let sharp = blend(0.0);
        assert!((sharp[0][10] - (jaw[10] + 0.5 * 1.5)).abs() < 1e-12);
        assert!((sharp[0][11] - (jaw[11] + 0.5 * 0.5)).abs() < 1e-12);
        assert_eq!(sharp[1], vec![0.2; n], "a fallback channel holds its pose");
        // Smoothed by 2 frames: the offset (half of 1) stays, the zigzag is all but gone.
        let smooth = blend(2.0);
        for f in 8..32 {
            assert!((smooth[0][f] - jaw[f] - 0.5).abs() < 0.01, "frame {f}");
        }
    }

    #[test]
    fn the_rule_keys_at_the_key_rate_but_a_fallback_channel_at_the_density_alone() {
        let n = 200;
        let speech: Vec<f64> = (0..n)
            .map(|f| 0.3 * (f as f64 * 0.4).sin() * (1.0 + 0.5 * (f as f64 * 0.07).sin()))
            .collect();
        let mut d = dense(vec![speech.clone(), speech.clone()]);
        d.key_rate = 2.0;
        let fallback = ["lid".to_string()];
        let count = |name: &str, density: f64| {
            channel_rule(&d, &fallback, name, density)
                .reduce(&speech, 0.0)
                .len()
        };
        let plain = crate::curve::Reduction::default().with_density(2.0);
        assert_eq!(count("jaw", 1.0), plain.reduce(&speech, 0.0).len());
        assert_eq!(count("lid", 2.0), plain.reduce(&speech, 0.0).len());
        assert!(count("jaw", 1.0) > count("lid", 1.0), "the rate adds keys");
    }
}
