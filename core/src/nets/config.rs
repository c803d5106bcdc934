//! Hyper-parameters of the three networks and their training schedules. Every field has a default
//! (the values measured best on FACEGOOD, see docs/networks.md); a JSON or TOML config given to
//! `audio2rig train --config` overrides any of them. The whole config is stored in the model
//! bundle, so a bundle rebuilds its networks from its own header.

use serde::{Deserialize, Serialize};

/// Everything training needs besides the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seeds libtorch (weights, dropout) and the chunk sampler: the same data and config give the
    /// same model.
    pub seed: u64,
    /// libtorch intra-op threads; 0 = all available cores.
    pub threads: usize,
    pub features: FeatureConfig,
    pub cvae: CvaeConfig,
    pub audio: AudioNetConfig,
    pub keys: KeyNetConfig,
    /// Unused (it refit after early stopping, which training no longer does); kept so that
    /// bundles and configs that carry it still read.
    pub refit_fraction: f64,
    /// Incremental training (from a parent bundle): epochs as a fraction of the full schedule.
    pub incremental_fraction: f64,
    /// A part whose most moving channel has a training standard deviation below this is not
    /// trained (its channels are held at their mean): FACEGOOD's nose wrinkle blips by 0.001.
    pub min_part_std: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 1,
            threads: 0,
            features: FeatureConfig::default(),
            cvae: CvaeConfig::default(),
            audio: AudioNetConfig::default(),
            keys: KeyNetConfig::default(),
            refit_fraction: 0.0,
            incremental_fraction: 0.3,
            min_part_std: 0.005,
        }
    }
}

impl TrainConfig {
    /// A very small, fast configuration for tests and the demo's smoke run.
    pub fn tiny() -> Self {
        let mut c = TrainConfig::default();
        c.cvae.hidden = 64;
        c.cvae.latent = 8;
        c.cvae.schedule = Schedule::short(8);
        for enc in [&mut c.audio.encoder, &mut c.keys.encoder] {
            enc.channels = vec![16, 24, 32];
            enc.frame_layers = 1;
            enc.gru_hidden = 24;
        }
        c.audio.head_hidden = 32;
        c.keys.head_hidden = 32;
        c.keys.curve_hidden = 16;
        c.keys.epoch_fraction = 1.0;
        c.audio.schedule = Schedule::short(6);
        c.audio.min_steps = 1;
        c.audio.members = 2;
        c.keys.schedule = Schedule::short(6);
        c.audio.chunk = 48;
        c.keys.chunk = 48;
        c.audio.batch = 4;
        c.keys.batch = 4;
        c
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        let share = self.audio.ridge_share;
        if !(0.0..=1.0).contains(&share) {
            return Err(format!("audio.ridge_share must be within 0-1, got {share}"));
        }
        let smooth = self.audio.ridge_smooth;
        if !(0.0..=super::bundle::MAX_RIDGE_SMOOTH).contains(&smooth) {
            return Err(format!(
                "audio.ridge_smooth must be within 0-{} frames, got {smooth}",
                super::bundle::MAX_RIDGE_SMOOTH
            ));
        }
        let head_rate = self.audio.member_head_rate;
        if !(head_rate > 0.0 && head_rate <= MAX_MEMBER_HEAD_RATE) {
            return Err(format!(
                "audio.member_head_rate must be above 0 and at most {MAX_MEMBER_HEAD_RATE}, got \
                 {head_rate}"
            ));
        }
        let gain = self.audio.calibrate_max_gain;
        if !(1.0..=MAX_CALIBRATION_GAIN).contains(&gain) {
            return Err(format!(
                "audio.calibrate_max_gain must be within 1-{MAX_CALIBRATION_GAIN}, got {gain}"
            ));
        }
        let rate = self.features.rate;
        if !(rate.is_power_of_two() && (1..=16).contains(&rate)) {
            return Err(format!(
                "features.rate must be 1, 2, 4, 8 or 16 (sub-steps per frame), got {rate}"
            ));
        }
        let stages = rate.trailing_zeros() as usize;
        for (name, enc) in [("audio", &self.audio.encoder), ("keys", &self.keys.encoder)] {
            if enc.channels.len() != stages + 1 {
                return Err(format!(
                    "{name}.encoder.channels needs {} entries for features.rate {rate} (one for the \
                     first convolution and one per stride-2 stage), got {}",
                    stages + 1,
                    enc.channels.len()
                ));
            }
            if enc.channels.iter().any(|&c| c <= 0) || enc.kernel < 1 || enc.kernel % 2 == 0 {
                return Err(format!(
                    "{name}.encoder: channels must be positive and the kernel odd"
                ));
            }
            if !(0.0..1.0).contains(&enc.dropout) {
                return Err(format!("{name}.encoder.dropout must be in [0, 1)"));
            }
        }
        for (name, aug) in [("audio", &self.audio.augment), ("keys", &self.keys.augment)] {
            if !(aug.eq.is_finite() && aug.eq >= 0.0) {
                return Err(format!("{name}.augment.eq must be >= 0, got {}", aug.eq));
            }
            if !(0.0..MAX_VOICE_WARP).contains(&aug.warp) {
                return Err(format!(
                    "{name}.augment.warp must be 0 to below {MAX_VOICE_WARP}, got {}",
                    aug.warp
                ));
            }
            if !(0.0..=MAX_REVERB_S).contains(&aug.reverb) {
                return Err(format!(
                    "{name}.augment.reverb must be 0 to {MAX_REVERB_S} s, got {}",
                    aug.reverb
                ));
            }
        }
        let ca = &self.keys.curve_augment;
        if !(ca.smooth >= 0.0 && ca.noise >= 0.0 && (0.0..=1.0).contains(&ca.shrink)) {
            return Err(
                "keys.curve_augment: smooth and noise must be >= 0 and shrink in [0, 1]".into(),
            );
        }
        if self.keys.curve_input && self.keys.curve_hidden < 1 {
            return Err("keys.curve_hidden must be positive when keys.curve_input is on".into());
        }
        if self.audio.min_steps > 10_000 {
            return Err(format!(
                "audio.min_steps must be at most 10000, got {}",
                self.audio.min_steps
            ));
        }
        if !(1..=16).contains(&self.audio.members) {
            return Err(format!(
                "audio.members must be 1 to 16, got {}",
                self.audio.members
            ));
        }
        if !self.audio.fallback_corr.is_finite() {
            return Err("audio.fallback_corr must be a number".into());
        }
        if !(0.0..=10.0).contains(&self.audio.fallback_z) {
            return Err(format!(
                "audio.fallback_z must be 0 to 10, got {}",
                self.audio.fallback_z
            ));
        }
        if self.cvae.latent < 1 || self.cvae.hidden < 1 {
            return Err("cvae.latent and cvae.hidden must be positive".into());
        }
        for (name, chunk, batch) in [
            ("audio", self.audio.chunk, self.audio.batch),
            ("keys", self.keys.chunk, self.keys.batch),
        ] {
            if chunk < 8 || batch < 1 {
                return Err(format!("{name}: chunk must be >= 8 frames and batch >= 1"));
            }
        }
        for (name, s) in [
            ("cvae", &self.cvae.schedule),
            ("audio", &self.audio.schedule),
            ("keys", &self.keys.schedule),
        ] {
            if !(s.lr.is_finite() && s.lr > 0.0) {
                return Err(format!("{name}.schedule.lr must be positive"));
            }
        }
        if !(0.0..=1.0).contains(&self.refit_fraction)
            || !(0.0..=1.0).contains(&self.incremental_fraction)
        {
            return Err("refit_fraction and incremental_fraction must be in [0, 1]".into());
        }
        Ok(())
    }
}

/// How the audio is read: log-mel (80 bands, 10 ms hop), sampled `rate` times per animation frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureConfig {
    /// Sub-steps of log-mel per animation frame (a power of two); the encoder's stride-2 stages
    /// bring it down to one vector per frame.
    pub rate: usize,
    /// Log-mel values are clamped from below to this (digital silence reads -23; background noise
    /// in a booth sits around -12..-8).
    pub floor: f32,
    /// Normalise each take's features by its own per-band mean (and standard deviation) instead
    /// of the training statistics: removes the recording's channel (microphone, room, gain).
    pub per_take: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            rate: 4,
            floor: -16.0,
            per_take: false,
        }
    }
}

/// A fixed epoch budget: training runs it whole and keeps the final weights. Its length is
/// chosen by cross-validation (`audio2rig cv`), not by early stopping on one take, which on
/// FACEGOOD picked noise (docs/networks.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Schedule {
    pub epochs: usize,
    /// Unused (early stopping's patience); kept so that bundles and configs that carry it still
    /// read.
    pub patience: usize,
    pub lr: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// The learning rate falls on a cosine to `lr * final_lr_fraction`.
    pub final_lr_fraction: f64,
    /// Validation and the saved weights use an exponential moving average of the weights with
    /// this decay per step (warming up as `(1 + t) / (10 + t)`); 0 = the raw weights.
    pub ema: f64,
}

impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            epochs: 40,
            patience: 8,
            lr: 2e-3,
            weight_decay: 1e-4,
            final_lr_fraction: 0.05,
            ema: 0.0,
        }
    }
}

impl Schedule {
    pub fn short(epochs: usize) -> Self {
        Schedule {
            epochs,
            patience: epochs,
            lr: 3e-3,
            ..Schedule::default()
        }
    }
}

/// The C-VAE: dense encoder (values, condition) -> (mu, logvar); dense decoder (z, condition) ->
/// values. Values are normalised per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CvaeConfig {
    pub hidden: i64,
    pub latent: i64,
    /// Weight of the KL term (summed over latent dimensions, per frame) against the mean squared
    /// reconstruction error per channel.
    pub kl_weight: f64,
    pub batch: usize,
    /// Gradient steps per epoch = frames / batch x this (at least 1 step).
    pub epoch_fraction: f64,
    pub schedule: Schedule,
}

impl Default for CvaeConfig {
    fn default() -> Self {
        CvaeConfig {
            hidden: 256,
            latent: 32,
            kl_weight: 1e-3,
            batch: 256,
            epoch_fraction: 1.0,
            schedule: Schedule {
                epochs: 60,
                patience: 12,
                ..Schedule::default()
            },
        }
    }
}

/// The audio encoder shared by the designs of AudioNet and KeyNet (each has its own weights):
/// a convolution over the sub-frame log-mel, stride-2 stages down to the frame rate, residual
/// convolutions at the frame rate, then one bidirectional GRU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// Output channels of the first convolution and of each stride-2 stage.
    pub channels: Vec<i64>,
    pub kernel: i64,
    /// Residual convolutions (kernel 3) at the frame rate: each widens the context by a frame
    /// each side.
    pub frame_layers: usize,
    /// Hidden size of the bidirectional GRU per direction; 0 = no GRU (convolutions only).
    pub gru_hidden: i64,
    pub dropout: f64,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        EncoderConfig {
            channels: vec![64, 96, 128],
            kernel: 5,
            frame_layers: 2,
            gru_hidden: 128,
            dropout: 0.1,
        }
    }
}

/// The longest reverberation time `Augment::reverb` may draw (a cathedral's).
pub const MAX_REVERB_S: f64 = 8.0;
/// `Augment::warp` stays below this (every frequency halved or half again is another species,
/// not another voice).
pub const MAX_VOICE_WARP: f64 = 0.5;

/// Training-time augmentation of the log-mel (never at inference).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augment {
    /// Random gain: a log-mel offset uniform in +-this (natural-log units; 1.15 ~ +-5 dB).
    pub gain: f64,
    /// Gaussian noise on the normalised features, this standard deviation.
    pub noise: f64,
    /// SpecAugment-style masks per chunk: this many time masks of up to `time_mask` sub-steps.
    pub time_masks: usize,
    pub time_mask: usize,
    /// ... and this many frequency masks of up to `freq_mask` bands.
    pub freq_masks: usize,
    pub freq_mask: usize,
    /// Another microphone: a smooth random response over the bands, three cosines across them
    /// with weights uniform in +-this (natural-log units; 0.35 ~ +-1.5 dB each); 0: off.
    pub eq: f64,
    /// Another room: the longest reverberation time drawn per chunk, in seconds (from 0.1; the
    /// tail is cut at 1 s), a diffuse tail on the mel power at -15 to 0 dB against the direct
    /// sound; 0: off.
    pub reverb: f64,
    /// Another voice (vocal tract length perturbation): per chunk, every frequency scaled by a
    /// factor uniform within 1 +- this (0.1: a formant at 1 kHz anywhere within 0.9-1.1 kHz);
    /// 0: off. Below `MAX_VOICE_WARP`.
    pub warp: f64,
}

impl Default for Augment {
    fn default() -> Self {
        Augment {
            gain: 1.15,
            noise: 0.1,
            time_masks: 2,
            time_mask: 12,
            freq_masks: 2,
            freq_mask: 10,
            eq: 0.0,
            reverb: 0.0,
            warp: 0.0,
        }
    }
}

/// AudioNet: the encoder, then dense layers to the C-VAE's latent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AudioNetConfig {
    pub encoder: EncoderConfig,
    pub head_hidden: i64,
    /// Weight of the MSE to the C-VAE's latent mean.
    pub latent_weight: f64,
    /// Weight of the value MSE through the frozen decoder (0 = latent only).
    pub value_weight: f64,
    /// Weight of the first-difference (velocity) MSE through the decoder: keeps the motion crisp.
    pub velocity_weight: f64,
    /// Weight of `1 - Pearson correlation` per channel (pooled over the batch), averaged over
    /// channels: scale-free, so channels that move little in training still get tracked.
    pub corr_weight: f64,
    /// Weight of the squared gap between the prediction's and the truth's standard deviation
    /// per channel (normalised units, pooled over the batch): against the regression to the mean
    /// that shrinks a held-out take's big shapes (docs/experiments.md, fold 1114_2_03). 0: off.
    #[serde(default)]
    pub amplitude_weight: f64,
    /// Channel weights in the value losses: (variance / mean variance)^power; 1 weights like the
    /// metrics (raw units), 0 weights every normalised channel alike.
    pub channel_weight_power: f64,
    /// Frames per training chunk and chunks per batch.
    pub chunk: usize,
    pub batch: usize,
    /// Gradient steps per epoch = frames / (chunk x batch) x this (at least `min_steps`).
    pub epoch_fraction: f64,
    /// At least this many steps per epoch: a small show (the demo's five 15 s shots make one
    /// step per epoch, 40 in the whole schedule) would otherwise stop long before it has learnt.
    /// FACEGOOD's takes make 6-8 and are not changed by it.
    pub min_steps: usize,
    pub augment: Augment,
    pub schedule: Schedule,
    /// AudioNets per part, averaged before keying. Member k trains on every take but one
    /// (cross-fitted: the takes held out go round from the last), so each member's held-out take
    /// scores the part without a separate validation run. Bundles from before read 1.
    #[serde(default = "one")]
    pub members: usize,
    /// How AudioNet's outputs make the values (bundles from before read `decoded`).
    #[serde(default)]
    pub output: AudioOutput,
    /// A conditioned cast: a gain and an offset per member and channel on the head straight
    /// onto the values (`residual`, `direct`), so that a member's amplitude need not come from
    /// the decoder's difference alone (docs/experiments.md, "Casts": a member with one shot).
    /// Bundles from before read false.
    #[serde(default)]
    pub member_head: bool,
    /// The member head's values are its variables times this: Adam moves a variable by about
    /// the learning rate a step whatever its gradient, so at 1 a member's gain could move by
    /// about 0.2 over a small cast's 160 steps, where the synthetic cast's bob wants 2-3 times
    /// ann's amplitude. Within 0-`MAX_MEMBER_HEAD_RATE` exclusive of 0; bundles from before read 1.
    #[serde(default = "one_f64")]
    pub member_head_rate: f64,
    /// A conditioned cast: the member's one-hot joins the audio features before the GRU, as
    /// KeyNet's does, so that a member's style can shape the whole curve and not only scale it
    /// (a gain per channel cannot drop the part of one member's mouth width that another's
    /// widens with the jaw). Off, an experiment (docs/experiments.md, "Casts"); bundles from
    /// before read false.
    #[serde(default)]
    pub member_input: bool,
    /// A channel whose curve correlates with the truth by at most this, in the mean over the
    /// members' held-out takes where the truth moves, does not follow the audio: it holds the emotion-conditioned mean pose, with few
    /// keys. (Correlation, not skill: a channel the audio drives but whose held-out amplitude is
    /// off scores a negative skill, and still moves with the speech.)
    pub fallback_corr: f64,
    /// ... or by at most this many standard errors of the correlation chance alone gives, where
    /// that is more: the mean correlation's standard error under no relation, from each held-out
    /// take's effective sample size (`metrics::effective_samples`). A slow drift the audio does
    /// not carry correlates by chance far above `fallback_corr` on a short take. 2 by default
    /// (docs/experiments.md, run z2); 0: off, as bundles from before read it.
    #[serde(default)]
    pub fallback_z: f64,
    /// Where to fit, per channel, the least-squares line from the ensemble's curve to the truth
    /// on the members' held-out takes, applied at inference (`PartHeader::calibration`). Configs
    /// from before read `false` (off) and `true` (always).
    pub calibrate: Calibrate,
    /// The largest gain a calibration line may take (its least is 0): 1 only shrinks motion the
    /// audio over-predicts; above, it may also undo the networks' regression towards the mean.
    /// Within 1-`MAX_CALIBRATION_GAIN`; configs from before read 1.
    #[serde(default = "one_f64")]
    pub calibrate_max_gain: f64,
    /// The share of a ridge regression in the curve (`PartHeader::ridge`; docs/networks.md,
    /// "Ridge blend"), within 0-1; 0: no ridge head. Bundles from before read 0.
    #[serde(default)]
    pub ridge_share: f64,
    /// Gaussian sigma (frames) of the ridge blend's move: 0 moves every frequency; above, the
    /// blend corrects the slow motion (amplitude) and keeps the networks' frame-to-frame detail.
    /// Bundles from before read 0.
    #[serde(default)]
    pub ridge_smooth: f64,
    /// In a conditioned cast, a ridge head per member (`audio.ridge_share` of its curve): each
    /// member's fit on its own takes plus the other members' weighed by a borrow chosen on the
    /// held-out takes (`ridge_blend::BORROWS`), so that it keeps the member's amplitude. Off, a
    /// cast has no ridge head (one map for every member pulls each towards the others'). On by
    /// default; bundles from before read off.
    #[serde(default)]
    pub ridge_cast: bool,
}

/// [`AudioNetConfig::calibrate`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Calibrate {
    #[default]
    Off,
    /// In a conditioned cast, a line per member from its own held-out takes (a member no
    /// held-out take had gets the pooled line); elsewhere none.
    Cast,
    /// A line over every held-out take, and per member in a conditioned cast.
    Always,
}

impl<'de> Deserialize<'de> for Calibrate {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(rename_all = "lowercase")]
        enum Named {
            Off,
            Cast,
            Always,
        }
        // Configs written before the cast mode hold a bool.
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Wire {
            Bool(bool),
            Named(Named),
        }
        Ok(match Wire::deserialize(d)? {
            Wire::Bool(false) | Wire::Named(Named::Off) => Calibrate::Off,
            Wire::Named(Named::Cast) => Calibrate::Cast,
            Wire::Bool(true) | Wire::Named(Named::Always) => Calibrate::Always,
        })
    }
}

/// How a part's values come from AudioNet: always with the emotion condition acting through the
/// C-VAE's decoder, which reads AudioNet's latent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AudioOutput {
    /// The decoder's poses of the latent: capped by what the decoder can rebuild.
    #[default]
    Decoded,
    /// The decoder's poses plus a head from AudioNet's hidden layer straight onto the values.
    Residual,
    /// The direct head's values, moved by the emotion mix as the decoder moves the latent's
    /// pose: `direct + decode(z, c) - decode(z, neutral)`. Neutral takes train the direct head
    /// like a plain regression; the latent still learns the C-VAE's, for the emotion control.
    Direct,
}

fn one() -> usize {
    1
}

fn one_f64() -> f64 {
    1.0
}

/// The largest `audio.member_head_rate`.
pub const MAX_MEMBER_HEAD_RATE: f64 = 100.0;
/// The largest `audio.calibrate_max_gain` (and gain a bundle's calibration may hold).
pub const MAX_CALIBRATION_GAIN: f64 = 4.0;

impl Default for AudioNetConfig {
    fn default() -> Self {
        AudioNetConfig {
            encoder: EncoderConfig::default(),
            head_hidden: 128,
            latent_weight: 0.1,
            value_weight: 1.0,
            velocity_weight: 1.0,
            // The value MSE (raw units) leaves the channels that move little in training near
            // still; on FACEGOOD 0.3 lifted the two folds' key-file corr from 0.32 to 0.35 and
            // skill from 0.22 to 0.27; 1.0 reached corr 0.39 but skill 0.23 and jitter 0.43
            // (docs/networks.md).
            corr_weight: 0.3,
            amplitude_weight: 0.0,
            channel_weight_power: 1.0,
            chunk: 96,
            batch: 16,
            epoch_fraction: 1.0,
            min_steps: 4,
            augment: Augment::default(),
            schedule: Schedule {
                epochs: 40,
                ..Schedule::default()
            },
            members: 3,
            output: AudioOutput::Direct,
            member_head: true,
            member_head_rate: 10.0,
            member_input: false,
            fallback_corr: 0.1,
            fallback_z: 2.0,
            calibrate: Calibrate::Off,
            calibrate_max_gain: 2.0,
            // FACEGOOD's CV, seeds 1 and 2, every share and smoothing on the same trained
            // networks (docs/experiments.md, "Ridge blend"): 0.5 of the way to ridge, the move
            // smoothed by 3 frames, is where every fold of both seeds beats ridge (the worst by
            // 0.003) with jitter above 0.5 (0.511); the mean is 0.265 against 0.272 at 0.2 / 1,
            // which left 1114_2_03 0.016 below ridge and jitter at 0.492.
            ridge_share: 0.5,
            ridge_smooth: 3.0,
            // On the FACEGOOD cast (seeds 1 / 2) the worst fold rose by 0.019 / 0.039 and the
            // mean by 0.002 / 0.005 (docs/experiments.md, "A ridge per member").
            ridge_cast: true,
        }
    }
}

/// KeyNet's loss on the key probability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeyLoss {
    Focal,
    Bce,
}

/// When KeyNet trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeyTraining {
    /// When the takes carry the animator's keys. Dense takes (solves, mocap) get their truth keys
    /// from the reduction rule, which then keys the decoded curve itself.
    Auto,
    Always,
    Never,
}

/// KeyNet: its own encoder, then per channel a key logit and in/out slopes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyNetConfig {
    /// Bundles from before this field always trained KeyNet.
    #[serde(default = "always")]
    pub train: KeyTraining,
    pub encoder: EncoderConfig,
    pub head_hidden: i64,
    /// Soft key labels: a Gaussian of this sigma (frames) around each truth key. At 1, keys 2-3
    /// frames apart (FACEGOOD's mouth_stretch_c has one every 2.5 frames) merged into one broad
    /// peak; 0.5 keeps them apart.
    pub sigma: f64,
    /// The key loss: `focal` (CenterNet's penalty-reduced focal loss on the Gaussian heatmap,
    /// made for peak picking) or `bce` (binary cross-entropy on the soft labels, `pos_weight` on
    /// the key side).
    pub loss: KeyLoss,
    /// BCE weight of the positive (key) side.
    pub pos_weight: f64,
    /// Weight of the slope MSE (normalised units, at key frames).
    pub slope_weight: f64,
    /// Peak picking: keys at least this many frames apart.
    pub min_spacing: usize,
    /// Measure on the held-out takes the reduction rule's density at which its key count on the
    /// decoded curve matches the animators', and key at it (`PartHeader::key_rate`; per member
    /// in a conditioned cast, whose members may key on 1s or on 2s). Bundles from before read
    /// `false`.
    #[serde(default)]
    pub fit_rate: bool,
    /// KeyNet also reads the part's curve (normalised values, velocity, acceleration) beside the
    /// audio, so that it learns where keys go on a curve like the one the decoder gives: the
    /// decoded curve at inference and on the validation take, the truth degraded by
    /// `curve_augment` in training (so KeyNet's weights never depend on the other networks).
    /// Bundles written before this field existed read `false`.
    #[serde(default)]
    pub curve_input: bool,
    /// Channels of the convolution over the curve (kernel 5) whose output joins the audio
    /// features before the GRU.
    pub curve_hidden: i64,
    pub curve_augment: CurveAugment,
    pub chunk: usize,
    pub batch: usize,
    pub epoch_fraction: f64,
    pub augment: Augment,
    pub schedule: Schedule,
}

fn always() -> KeyTraining {
    KeyTraining::Always
}

impl Default for KeyNetConfig {
    fn default() -> Self {
        KeyNetConfig {
            train: KeyTraining::Auto,
            encoder: EncoderConfig {
                channels: vec![48, 64, 96],
                frame_layers: 2,
                gru_hidden: 96,
                ..EncoderConfig::default()
            },
            head_hidden: 128,
            sigma: 0.5,
            loss: KeyLoss::Focal,
            pos_weight: 4.0,
            slope_weight: 0.5,
            min_spacing: 2,
            fit_rate: true,
            curve_input: true,
            curve_hidden: 64,
            curve_augment: CurveAugment::default(),
            chunk: 96,
            batch: 16,
            // One pass over FACEGOOD's three training takes is 3 steps: at 1 KeyNet stopped
            // after 9 steps, its probability barely above the base rate at the truth keys;
            // 3 passes an epoch and patience 10 lifted the held-out key_f1 from 0.40 to 0.46
            // (docs/networks.md).
            epoch_fraction: 3.0,
            augment: Augment::default(),
            schedule: Schedule {
                epochs: 25,
                ..Schedule::default()
            },
        }
    }
}

/// How KeyNet's training curve (the truth) is made to look like a decoded one: smoother, smaller,
/// noisier and a little off in time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurveAugment {
    /// Gaussian smoothing with a sigma uniform in [0, this] frames per batch.
    pub smooth: f64,
    /// The motion about the mean scaled by a factor uniform in [this, 1].
    pub shrink: f64,
    /// Gaussian noise of this standard deviation (normalised units), smoothed like the curve.
    pub noise: f64,
    /// The curve moved by up to this many frames either way against the audio and the keys.
    pub shift: usize,
}

impl Default for CurveAugment {
    fn default() -> Self {
        CurveAugment {
            smooth: 3.0,
            shrink: 0.5,
            noise: 0.1,
            shift: 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default config as a bundle written before `field` existed reads it.
    fn from_before<T: Default + Serialize + serde::de::DeserializeOwned>(field: &str) -> T {
        let mut old = serde_json::to_value(T::default()).unwrap();
        old.as_object_mut().unwrap().remove(field);
        serde_json::from_value(old).unwrap()
    }

    #[test]
    fn keynet_reads_the_curve_by_default_but_not_in_bundles_from_before() {
        assert!(KeyNetConfig::default().curve_input);
        assert!(!from_before::<KeyNetConfig>("curve_input").curve_input);
    }

    #[test]
    fn configs_from_before_read_their_calibration_as_it_was() {
        let read = |calibrate: serde_json::Value, gain: bool| -> AudioNetConfig {
            let mut v = serde_json::to_value(AudioNetConfig::default()).unwrap();
            let o = v.as_object_mut().unwrap();
            o.insert("calibrate".into(), calibrate);
            if !gain {
                o.remove("calibrate_max_gain");
            }
            serde_json::from_value(v).unwrap()
        };
        let old = read(false.into(), false);
        assert_eq!(
            (old.calibrate, old.calibrate_max_gain),
            (Calibrate::Off, 1.0)
        );
        assert_eq!(read(true.into(), false).calibrate, Calibrate::Always);
        let new = read("cast".into(), true);
        assert_eq!(new.calibrate, Calibrate::Cast);
        assert_eq!(
            new.calibrate_max_gain,
            AudioNetConfig::default().calibrate_max_gain
        );
        let v = serde_json::to_value(Calibrate::Always).unwrap();
        assert_eq!(v, "always");
        assert!(serde_json::from_value::<Calibrate>("sometimes".into()).is_err());
        for bad in [0.5, f64::NAN, MAX_CALIBRATION_GAIN + 1.0] {
            let mut c = TrainConfig::default();
            c.audio.calibrate_max_gain = bad;
            assert!(
                c.validate()
                    .is_err_and(|e| e.contains("calibrate_max_gain")),
                "{bad}"
            );
        }
    }

    #[test]
    fn casts_get_a_ridge_per_member_by_default_but_not_in_bundles_from_before() {
        assert!(AudioNetConfig::default().ridge_cast);
        assert!(!from_before::<AudioNetConfig>("ridge_cast").ridge_cast);
    }

    #[test]
    fn casts_get_the_member_head_by_default_but_not_in_bundles_from_before() {
        assert!(AudioNetConfig::default().member_head);
        assert!(!from_before::<AudioNetConfig>("member_head").member_head);
        assert!(!from_before::<AudioNetConfig>("member_input").member_input);
        // A member head from before its rate moved at the rate of every other variable.
        assert_eq!(
            from_before::<AudioNetConfig>("member_head_rate").member_head_rate,
            1.0
        );
        for bad in [0.0, -1.0, f64::NAN, 1e3] {
            let mut c = TrainConfig::default();
            c.audio.member_head_rate = bad;
            assert!(
                c.validate().is_err_and(|e| e.contains("member_head_rate")),
                "{bad}"
            );
        }
    }

    #[test]
    fn a_curve_augmentation_that_would_grow_the_motion_is_refused() {
        let mut c = TrainConfig::default();
        assert!(c.validate().is_ok());
        c.keys.curve_augment.shrink = 1.5;
        let e = c.validate().unwrap_err();
        assert!(e.contains("keys.curve_augment"), "{e}");
        let mut c = TrainConfig::default();
        c.audio.augment.eq = f64::NAN;
        let e = c.validate().unwrap_err();
        assert!(e.contains("audio.augment.eq"), "{e}");
        let mut c = TrainConfig::default();
        c.keys.augment.reverb = 30.0;
        let e = c.validate().unwrap_err();
        assert!(e.contains("keys.augment.reverb"), "{e}");
        for bad in [f64::NAN, -0.1, MAX_VOICE_WARP] {
            let mut c = TrainConfig::default();
            c.audio.augment.warp = bad;
            let e = c.validate().unwrap_err();
            assert!(e.contains("audio.augment.warp"), "{bad}: {e}");
        }
    }
}
