//! The model bundle: one self-describing file holding, for every trained face part of a character,
//! the three networks' weights with everything needed to use them (channel lists, normalisation,
//! hyper-parameters, the key rate and slope source), plus the training manifest, validation metrics and
//! lineage (parent model).
//!
//! Layout (little-endian):
//! ```text
//! magic  "A2RMODEL"              8 bytes
//! format version                 u32 (1)
//! header length                  u64, then the header as JSON (BundleHeader)
//! blob count                     u32, then per blob: u64 length + bytes (libtorch VarStore streams,
//!                                three per trained part: C-VAE, the AudioNet ensemble, KeyNet;
//!                                empty = absent)
//! sha256 of everything above     32 bytes
//! ```
//! The model store keeps the same bytes as an opaque blob (SQLite `BLOB`, PostgreSQL `BYTEA`) or
//! as a file in a bundle folder ([`Bundle::to_bytes`]).

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Device, Tensor, nn};

use super::audio_net::AudioEnsemble;
use super::config::{MAX_CALIBRATION_GAIN, TrainConfig};
use super::cvae::Cvae;
use super::features::FeatureNorm;
use super::key_net::KeyNet;
use super::ridge_head::RidgeHead;
use crate::character::Character;
use crate::metrics::Scores;
use crate::{Error, Result};

pub const MAGIC: &[u8; 8] = b"A2RMODEL";
pub const FORMAT: &str = "audio2rig-model";
/// Version of the bundle layout and header.
pub const FORMAT_VERSION: u32 = 1;

/// A trained model: the header and the weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Bundle {
    pub header: BundleHeader,
    /// Three VarStore streams per entry of `header.parts`, in that order (C-VAE, AudioNet,
    /// KeyNet); an empty blob is a network that was not trained (no audio in the data).
    pub blobs: Vec<Vec<u8>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BundleHeader {
    pub format: String,
    pub format_version: u32,
    /// Content id: the character and a hash of the weights and header.
    pub id: String,
    /// 1 for a model trained from scratch, the parent's + 1 for incremental training.
    pub version: u32,
    pub parent: Option<ParentRef>,
    pub created_at: String,
    pub character: Character,
    pub config: TrainConfig,
    /// Frame rate the model was trained at (the character's).
    pub fps: f64,
    pub features: FeatureNorm,
    pub parts: Vec<PartHeader>,
    /// Parts of the character that were not trained, and why (no moving channel in the data).
    pub skipped_parts: Vec<SkippedPart>,
    /// The shot versions it learned from.
    pub manifest: Vec<ManifestEntry>,
    pub training: TrainingSummary,
}

impl BundleHeader {
    /// The trained part of that name.
    pub fn part(&self, name: &str) -> Option<&PartHeader> {
        self.parts.iter().find(|p| p.name == name)
    }

    pub fn part_mut(&mut self, name: &str) -> Option<&mut PartHeader> {
        self.parts.iter_mut().find(|p| p.name == name)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParentRef {
    pub id: String,
    pub version: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestEntry {
    /// `seq/shot/character/vNNN`.
    pub name: String,
    /// sha256 of the version's publish.json (which itself hashes every file of the version).
    pub publish_sha256: String,
    pub frames: usize,
    pub emotion: BTreeMap<String, f64>,
    /// Whether an AudioNet held this take out (and scored the model on it).
    pub validation: bool,
    /// The take's character (a cast's member; empty in bundles from before casts).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub character: String,
    /// The manner the take's publish names (`publish.json`'s `manner`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manner: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedPart {
    pub name: String,
    pub reason: String,
    /// The part's channels that are in the data, each with its constant value.
    pub constants: BTreeMap<String, f64>,
}

/// Where the keys' slopes come from by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SlopeSource {
    /// KeyNet's predicted in/out slopes.
    Keynet,
    /// The decoded curve's central difference, limited like Fritsch-Carlson by the key secants.
    Decoded,
}

/// Where a part's key frames come from by default.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeySource {
    /// KeyNet's peaks.
    #[default]
    Keynet,
    /// The reduction rule on the decoded curve.
    Reduction,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartHeader {
    pub name: String,
    /// The channels the part animates (moving in training), in network order.
    pub channels: Vec<String>,
    /// Per-channel training mean and standard deviation (values are normalised by them).
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// The part's channels that never move in training, with their constant value.
    pub constants: BTreeMap<String, f64>,
    pub has_audio_net: bool,
    pub has_key_net: bool,
    /// Unused (training writes 0.5): kept so that bundles still read. KeyNet's key count comes
    /// from the decoded curve of each take at inference.
    pub key_threshold: f64,
    pub slopes: SlopeSource,
    /// Where the key file's frames come from: KeyNet where it trained (the takes carried the
    /// animator's keys) and its keys rebuilt the held-out takes at least as well as the reduction
    /// rule on the decoded curve; the rule otherwise (bundles written before this field key by
    /// KeyNet).
    #[serde(default)]
    pub keys_from: KeySource,
    /// Channels the audio does not predict (mean held-out correlation per take at most
    /// `audio.fallback_corr`, or than what chance reaches under `audio.fallback_z`): they hold `poses` instead of following the AudioNets.
    #[serde(default)]
    pub fallback: Vec<String>,
    /// The emotion-conditioned mean pose, in value units (bundles from before have none).
    #[serde(default)]
    pub poses: Option<EmotionPoses>,
    /// Per channel `[offset, gain]` applied to the audio's normalised values (`offset + gain *
    /// v`), fit on the members' held-out takes (`audio.calibrate`); empty: none.
    #[serde(default)]
    pub calibration: Vec<[f64; 2]>,
    /// In a conditioned cast, per member (the cast's order) its own lines, fit on its held-out
    /// takes; they replace `calibration` where that member speaks. Empty: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub member_calibration: Vec<Vec<[f64; 2]>>,
    /// The animators' key rate (`keys.fit_rate`): the reduction rule's density at which its key
    /// count on the decoded curves matched the truth's on the held-out takes. The key file keys
    /// with the rule at this density (times the artist's), or KeyNet as many. `None` (bundles
    /// from before, or no truth key held out): 1.
    #[serde(default)]
    pub key_rate: Option<KeyRate>,
    /// The ridge head's share of the curve (`audio.ridge_share`); `None` (bundles from before, or
    /// the option off): the AudioNets' curve alone.
    #[serde(default)]
    pub ridge: Option<RidgeBlend>,
    pub metrics: PartMetrics,
}

/// The largest `RidgeBlend::smooth` (frames) a bundle may ask for.
pub const MAX_RIDGE_SMOOTH: f64 = 100.0;

/// [`PartHeader::ridge`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RidgeBlend {
    /// `s` in `values + s (ridge - neutral values)`, within 0-1.
    pub share: f64,
    /// The ridge penalty (a multiple of the mean eigenvalue of the feature covariance), chosen on
    /// the AudioNets' held-out takes.
    pub alpha: f64,
    /// Gaussian sigma (frames) of the move towards ridge (`audio.ridge_smooth`; bundles from
    /// before read 0).
    #[serde(default)]
    pub smooth: f64,
    /// In a conditioned cast (`audio.ridge_cast`), the weight of the other members' takes in
    /// each member's ridge fit (its own weigh 1), chosen on the held-out takes; `None` outside
    /// casts.
    #[serde(default)]
    pub borrow: Option<f64>,
}

/// [`PartHeader::key_rate`]: over every held-out take, and per member of a conditioned cast
/// (in the cast's order; a member no held-out take had gets `all`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyRate {
    pub all: f64,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<f64>,
}

impl KeyRate {
    /// The rate for member `member` of a conditioned cast (`None`: outside a cast, or a
    /// condition naming no member).
    pub fn of(&self, member: Option<usize>) -> f64 {
        member
            .and_then(|m| self.members.get(m))
            .copied()
            .unwrap_or(self.all)
    }
}

/// The decoder's mean pose over the training frames, per channel in value units: with no
/// emotion, and with each emotion of the character alone (in a conditioned cast, then with
/// each member alone). A condition blends them linearly by its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmotionPoses {
    pub neutral: Vec<f64>,
    /// `[condition column][channel]`: the character's emotions in order, then a conditioned
    /// cast's members.
    pub emotions: Vec<Vec<f64>>,
}

/// Held-out metrics of one part: each AudioNet member's curves on the take it held out, averaged
/// over the members.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PartMetrics {
    /// The held-out takes (comma-separated).
    pub validation_take: String,
    /// Skill of the C-VAE rebuilding the training poses (decoder of the encoder's mean).
    pub cvae_recon_skill: f64,
    /// Per channel (in the part's order), the held-out skill of the audio's dense curve, pooled
    /// over the held-out takes.
    #[serde(default)]
    pub channel_skill: Vec<f64>,
    /// ... and its Pearson correlation with the truth, the mean over the held-out takes where the
    /// truth moves (none: still on all of them): what decides `fallback`.
    #[serde(default)]
    pub channel_corr: Vec<Option<f64>>,
    /// ... and the correlation chance alone reaches, `audio.fallback_z` standard errors of that
    /// mean (empty: bundles from before; none where `channel_corr` is none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub channel_corr_chance: Vec<Option<f64>>,
    /// AudioNet through the decoder, dense, keyed by the reduction rule.
    pub dense: Option<Scores>,
    /// The key file's curves: KeyNet's keys, decoded values, the chosen slopes.
    pub keys: Option<Scores>,
    /// Skill of the key curves against the dense decoded curve, per slope source.
    pub rebuild_skill_keynet: Option<f64>,
    pub rebuild_skill_decoded: Option<f64>,
    pub emotion: Option<EmotionProbe>,
    /// A cast's key-file scores per member, over that member's held-out takes (a member no
    /// AudioNet held a take of has none): the gate compares each member on its own.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub members: BTreeMap<String, Scores>,
}

/// How well the decoder's poses carry the emotion condition: a softmax classifier trained on the
/// real frames' (normalised) values tells apart decoded samples of each emotion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmotionProbe {
    pub emotions: Vec<String>,
    /// The classifier on the real validation frames.
    pub real_accuracy: f64,
    /// The classifier on poses decoded from prior samples z ~ N(0, I) with each one-hot condition.
    pub prior_accuracy: f64,
    /// The classifier on real frames of every emotion, encoded, then decoded with another
    /// emotion's condition (the mood swapped, the motion kept).
    pub swapped_accuracy: f64,
}

/// Timings and schedule of the training run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    pub seconds: f64,
    pub parts: Vec<PartTraining>,
    pub incremental: bool,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PartTraining {
    pub name: String,
    pub seconds: f64,
    pub cvae: Option<FitReport>,
    /// The first AudioNet member (`members` has them all).
    pub audio: Option<FitReport>,
    #[serde(default)]
    pub members: Vec<FitReport>,
    pub keys: Option<FitReport>,
    /// Whether the weights started from the parent's.
    pub from_parent: bool,
}

/// How one network's training went.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub epochs: usize,
    pub best_epoch: usize,
    /// Mean training loss of the first and of the last epoch.
    pub first_train_loss: f64,
    pub last_train_loss: f64,
    /// Validation loss before any training step and at the best epoch (none: trained without
    /// early stopping, on the whole schedule).
    #[serde(default)]
    pub initial_val_loss: Option<f64>,
    #[serde(default)]
    pub best_val_loss: Option<f64>,
    pub seconds: f64,
}

/// The three networks of one part, with their variable stores.
pub struct PartNets {
    pub cvae_vs: nn::VarStore,
    pub cvae: Cvae,
    pub audio_vs: nn::VarStore,
    pub audio: AudioEnsemble,
    pub keys_vs: nn::VarStore,
    pub keys: KeyNet,
    /// In the AudioNet store, where the config asks for the ridge blend: one head, or in a
    /// conditioned cast one per member (with `audio.ridge_cast`; none without).
    pub ridge: Vec<RidgeHead>,
}

impl PartNets {
    /// Fresh (randomly initialised) networks for a part of `character` with `channels`
    /// channels (the character sizes the condition).
    pub fn new(
        config: &TrainConfig,
        channels: usize,
        character: &Character,
        bands: usize,
        device: Device,
    ) -> Self {
        let cond = character.condition_len() as i64;
        let members = character.conditioned_members().len() as i64;
        let cvae_vs = nn::VarStore::new(device);
        let cvae = Cvae::new(&cvae_vs.root(), channels as i64, cond, &config.cvae);
        let audio_vs = nn::VarStore::new(device);
        let audio = AudioEnsemble::new(
            &audio_vs.root(),
            (bands as i64, config.cvae.latent, channels as i64),
            members,
            &config.audio,
        );
        let keys_vs = nn::VarStore::new(device);
        let keys = KeyNet::new(
            &keys_vs.root(),
            bands as i64,
            channels as i64,
            members,
            &config.keys,
        );
        // A conditioned cast has one per member, or none (`core/src/nets/ridge_head.rs`).
        let heads: Vec<String> = match (config.audio.ridge_share > 0.0, members) {
            (true, 0) => vec!["ridge".to_string()],
            (true, m) if config.audio.ridge_cast => (0..m).map(|i| format!("ridge{i}")).collect(),
            _ => Vec::new(),
        };
        let ridge = heads
            .iter()
            .map(|name| {
                RidgeHead::new(
                    &(audio_vs.root() / name.as_str()),
                    config.features.rate,
                    bands,
                    channels as i64,
                )
            })
            .collect();
        PartNets {
            cvae_vs,
            cvae,
            audio_vs,
            audio,
            keys_vs,
            keys,
            ridge,
        }
    }

    /// The ridge head of whoever speaks (`member`: the cast member, `None` outside casts): the
    /// part's one head, or that member's.
    pub fn ridge_for(&self, member: Option<usize>) -> Option<&RidgeHead> {
        match self.ridge.as_slice() {
            [one] => Some(one),
            heads => member.and_then(|m| heads.get(m)),
        }
    }

    /// Loads the three blobs (an empty blob leaves that network as initialised).
    pub fn load(&mut self, blobs: &[Vec<u8>], part: &str) -> Result<()> {
        for (vs, blob, what) in [
            (&mut self.cvae_vs, &blobs[0], "C-VAE"),
            (&mut self.audio_vs, &blobs[1], "AudioNet"),
            (&mut self.keys_vs, &blobs[2], "KeyNet"),
        ] {
            if blob.is_empty() {
                continue;
            }
            vs.load_from_stream(Cursor::new(blob)).map_err(|e| {
                Error::Invalid(format!(
                    "model bundle: the {what} weights of part {part:?} do not fit its networks: {e}"
                ))
            })?;
        }
        Ok(())
    }

    pub fn save(&self, audio: bool, keys: bool) -> Result<[Vec<u8>; 3]> {
        // By name: `VarStore::save_to_stream` writes in its hash map's order, which differs from
        // one store to the next, so the same weights would make different bytes and sha256s.
        let save = |vs: &nn::VarStore| -> Result<Vec<u8>> {
            let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            named.sort_by(|a, b| a.0.cmp(&b.0));
            let mut out = Vec::new();
            Tensor::save_multi_to_stream(&named, &mut out)?;
            Ok(out)
        };
        Ok([
            save(&self.cvae_vs)?,
            if audio {
                save(&self.audio_vs)?
            } else {
                Vec::new()
            },
            if keys {
                save(&self.keys_vs)?
            } else {
                Vec::new()
            },
        ])
    }
}

impl Bundle {
    /// The bundle as bytes (see the module docs for the layout).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let header = serde_json::to_vec(&self.header)
            .map_err(|e| Error::Invalid(format!("model bundle header: {e}")))?;
        let mut out =
            Vec::with_capacity(header.len() + self.blobs.iter().map(Vec::len).sum::<usize>() + 64);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&(self.blobs.len() as u32).to_le_bytes());
        for blob in &self.blobs {
            out.extend_from_slice(&(blob.len() as u64).to_le_bytes());
            out.extend_from_slice(blob);
        }
        let digest = Sha256::digest(&out);
        out.extend_from_slice(&digest);
        Ok(out)
    }

    /// Reads bundle bytes; a damaged, truncated or foreign blob is refused with the reason.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        Self::parse(bytes).map_err(|reason| Error::Invalid(format!("model bundle: {reason}")))
    }

    fn parse(bytes: &[u8]) -> std::result::Result<Self, String> {
        if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            return Err("not an audio2rig model bundle (bad magic bytes)".into());
        }
        if bytes.len() < MAGIC.len() + 4 + 8 + 4 + 32 {
            return Err(format!("truncated ({} bytes)", bytes.len()));
        }
        let (body, stored) = bytes.split_at(bytes.len() - 32);
        let computed = Sha256::digest(body);
        if computed.as_slice() != stored {
            return Err(format!(
                "corrupt: sha256 check failed (stored {}, computed {}); the file is damaged or \
                 truncated",
                hex::encode(stored),
                hex::encode(computed)
            ));
        }
        let mut r = Reader {
            bytes: body,
            pos: MAGIC.len(),
        };
        let version = r.u32()?;
        if version != FORMAT_VERSION {
            return Err(format!(
                "format version {version} is not supported (this build reads version \
                 {FORMAT_VERSION})"
            ));
        }
        let header_len = r.u64()? as usize;
        let header: BundleHeader =
            serde_json::from_slice(r.take(header_len)?).map_err(|e| format!("bad header: {e}"))?;
        if header.format != FORMAT {
            return Err(format!(
                "header format is {:?}, expected {FORMAT:?}",
                header.format
            ));
        }
        check_header(&header)?;
        let count = r.u32()? as usize;
        if count != 3 * header.parts.len() {
            return Err(format!(
                "{count} weight blobs for {} parts (expected 3 per part)",
                header.parts.len()
            ));
        }
        let mut blobs = Vec::with_capacity(count);
        for _ in 0..count {
            let len = r.u64()? as usize;
            blobs.push(r.take(len)?.to_vec());
        }
        if r.pos != body.len() {
            return Err(format!(
                "{} stray bytes after the weights",
                body.len() - r.pos
            ));
        }
        Ok(Bundle { header, blobs })
    }

    /// Writes the bundle atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::formats::write_atomic(path, &self.to_bytes()?)
    }

    /// Reads a bundle file; errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&bytes).map_err(|reason| Error::format(path, format!("model bundle: {reason}")))
    }

    /// The weights of part `index` (three blobs).
    pub fn part_blobs(&self, index: usize) -> &[Vec<u8>] {
        &self.blobs[3 * index..3 * index + 3]
    }

    /// Builds and loads the networks of part `index`.
    pub fn part_nets(&self, index: usize, device: Device) -> Result<PartNets> {
        let part = &self.header.parts[index];
        let mut nets = PartNets::new(
            &self.header.config,
            part.channels.len(),
            &self.header.character,
            self.header.features.bands,
            device,
        );
        nets.load(self.part_blobs(index), &part.name)?;
        Ok(nets)
    }

    /// The id is a hash of the header (without the id) and the weights.
    pub fn compute_id(&self) -> Result<String> {
        let mut header = self.header.clone();
        header.id = String::new();
        let mut hasher = Sha256::new();
        hasher.update(
            serde_json::to_vec(&header)
                .map_err(|e| Error::Invalid(format!("model bundle header: {e}")))?,
        );
        for blob in &self.blobs {
            hasher.update((blob.len() as u64).to_le_bytes());
            hasher.update(blob);
        }
        let hash = hex::encode(hasher.finalize());
        Ok(format!("{}-{}", self.header.character.name, &hash[..16]))
    }
}

/// The sizes a header declares are bounded before anything is built from them (crate::limits):
/// a header is input like any other, and its frame rate sizes every feature tensor, its
/// config every network.
fn check_header(h: &BundleHeader) -> std::result::Result<(), String> {
    use crate::limits::{MAX_CHANNELS, check_fps};
    let bad = |what: &str, v: i64, max: i64| {
        (!(1..=max).contains(&v)).then(|| format!("header {what} is {v}, expected 1 to {max}"))
    };
    check_fps(h.fps, "header fps")?;
    h.character
        .validate()
        .map_err(|e| format!("header character: {e}"))?;
    h.config
        .validate()
        .map_err(|e| format!("header config: {e}"))?;
    let c = &h.config;
    let mut sizes = vec![
        ("config.cvae.hidden", c.cvae.hidden, 16_384),
        ("config.cvae.latent", c.cvae.latent, 4_096),
        ("config.audio.head_hidden", c.audio.head_hidden, 16_384),
        ("config.keys.head_hidden", c.keys.head_hidden, 16_384),
        ("config.keys.curve_hidden", c.keys.curve_hidden, 4_096),
        ("config.keys.min_spacing", c.keys.min_spacing as i64, 10_000),
        ("features.bands", h.features.bands as i64, 1_024),
        ("features.rate", h.features.rate as i64, 16),
        ("config.audio.members", c.audio.members as i64, 16),
    ];
    for (name, enc) in [("audio", &c.audio.encoder), ("keys", &c.keys.encoder)] {
        sizes.push((
            if name == "audio" {
                "config.audio.encoder.gru_hidden"
            } else {
                "config.keys.encoder.gru_hidden"
            },
            enc.gru_hidden,
            4_096,
        ));
        sizes.push(("encoder kernel", enc.kernel, 63));
        sizes.push(("encoder frame_layers", enc.frame_layers as i64 + 1, 17));
        for &ch in &enc.channels {
            sizes.push(("encoder channels", ch, 4_096));
        }
    }
    if let Some(e) = sizes.iter().find_map(|&(w, v, max)| bad(w, v, max)) {
        return Err(e);
    }
    let f = &h.features;
    if f.mean.len() != f.bands || f.std.len() != f.bands {
        return Err(format!(
            "header features: {} bands but {} means and {} deviations",
            f.bands,
            f.mean.len(),
            f.std.len()
        ));
    }
    for p in &h.parts {
        let n = p.channels.len();
        if n > MAX_CHANNELS || p.mean.len() != n || p.std.len() != n {
            return Err(format!(
                "header part {:?}: {n} channels (at most {MAX_CHANNELS}), {} means, {} deviations",
                p.name,
                p.mean.len(),
                p.std.len()
            ));
        }
        if let Some(poses) = &p.poses {
            let emotions = h.character.condition_len();
            if poses.neutral.len() != n
                || poses.emotions.len() != emotions
                || poses.emotions.iter().any(|e| e.len() != n)
            {
                return Err(format!(
                    "header part {:?}: its poses do not match its {n} channels and {emotions} \
                     emotions",
                    p.name
                ));
            }
        }
        let lines = |m: &Vec<[f64; 2]>| {
            m.len() == p.channels.len()
                && m.iter().all(|[offset, gain]| {
                    offset.is_finite()
                        && offset.abs() <= 1e3
                        && (0.0..=MAX_CALIBRATION_GAIN).contains(gain)
                })
        };
        let members = h.character.conditioned_members().len();
        if (!p.calibration.is_empty() && !lines(&p.calibration))
            || !(p.member_calibration.is_empty() || p.member_calibration.len() == members)
            || !p.member_calibration.iter().all(lines)
        {
            return Err(format!(
                "header part {:?}: its calibration is not {} finite [offset, gain] pairs (gains \
                 within 0-{MAX_CALIBRATION_GAIN}), once and per member of its {members}",
                p.name,
                p.channels.len()
            ));
        }
        if let Some(r) = &p.ridge
            && !((0.0..=1.0).contains(&r.share)
                && r.alpha.is_finite()
                && r.alpha > 0.0
                && (0.0..=MAX_RIDGE_SMOOTH).contains(&r.smooth))
        {
            return Err(format!(
                "header part {:?}: its ridge share {} is not within 0-1, its penalty {} not \
                 positive, or its smoothing {} not within 0-{MAX_RIDGE_SMOOTH} frames",
                p.name, r.share, r.alpha, r.smooth
            ));
        }
        if let Some(b) = p.ridge.and_then(|r| r.borrow)
            && !(0.0..=1.0).contains(&b)
        {
            return Err(format!(
                "header part {:?}: its ridge borrow {b} is not within 0-1",
                p.name
            ));
        }
        if p.ridge.is_some() && h.config.audio.ridge_share <= 0.0 {
            return Err(format!(
                "header part {:?}: it blends ridge, but its config has no ridge head \
                 (audio.ridge_share = 0)",
                p.name
            ));
        }
        if let Some(f) = p.fallback.iter().find(|f| !p.channels.contains(f)) {
            return Err(format!(
                "header part {:?}: fallback channel {f:?} is not one of its channels",
                p.name
            ));
        }
    }
    Ok(())
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| {
                format!(
                    "truncated: a field of {n} bytes at offset {} runs past the end",
                    self.pos
                )
            })?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }
    fn u32(&mut self) -> std::result::Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> std::result::Result<u64, String> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
}
