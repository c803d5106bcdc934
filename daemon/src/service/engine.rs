//! The daemon's calls into learning: train a character's model from its takes (optionally
//! fine-tuning a parent bundle), load a bundle, and key a WAV with it. Everything the daemon knows
//! about models goes through the three functions here.
//!
//! They run the learning core's networks (C-VAE, AudioNet and KeyNet per face part; docs/design.md,
//! "The learning core"): [`train`] is `audio2rig_core::nets::train` with a config chosen by the
//! effort, [`load`] reads a model bundle, and [`infer`] is the same inference as `audio2rig infer`
//! (emotion, key density, the rate, value and tangent filters, smoothing and stepped keys all
//! applied by the core).

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use audio2rig_core::audio::Audio;
use audio2rig_core::character::Character;
use audio2rig_core::dataset::Take;
use audio2rig_core::device::DeviceChoice;
use audio2rig_core::formats::keys::{AudioRef, KeyFile, ModelRef};
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::infer::{InferOptions, Model as Nets};
use audio2rig_core::nets::config::Schedule;
use audio2rig_core::nets::{self, Bundle, Progress, TrainConfig, TrainInput};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::engine";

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
    /// The training effort (config `training.effort`), and an optional cap on the epochs of
    /// every network.
    pub effort: Effort,
    pub steps: Option<u32>,
    /// Where the networks run.
    pub device: DeviceChoice,
    /// Set when the daemon shuts down: training stops before its next epoch.
    pub cancel: &'a AtomicBool,
}

/// A trained candidate.
pub struct Trained {
    pub bundle: Vec<u8>,
    /// Held-out skill (docs/design.md, "Metrics") of the key file's curves; the gate reads it.
    pub skill: f64,
    /// A cast's skill per member ([`member_skills`]); the gate compares each one.
    pub member_skills: BTreeMap<String, f64>,
    /// Other metrics and notes, kept with the model.
    pub metrics: BTreeMap<String, serde_json::Value>,
}

/// The model kind this engine writes, recorded in every manifest.
pub const ENGINE: &str = "nets-1";

/// A size of training effort (config `training.effort`): `quick` is the core's tiny config
/// (tests, smoke runs), `full` the measured defaults, `normal` (the default) the default networks
/// on schedules half as long.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Effort {
    Quick,
    #[default]
    Normal,
    Full,
}

impl Effort {
    /// As written in the config (and recorded in a model's metrics).
    pub fn as_str(self) -> &'static str {
        match self {
            Effort::Quick => "quick",
            Effort::Normal => "normal",
            Effort::Full => "full",
        }
    }
}

impl std::str::FromStr for Effort {
    type Err = String;

    /// `quick`, `normal` or `full`; anything else is an error that names it.
    fn from_str(text: &str) -> std::result::Result<Effort, String> {
        match text {
            "quick" => Ok(Effort::Quick),
            "normal" => Ok(Effort::Normal),
            "full" => Ok(Effort::Full),
            other => Err(format!(
                "{other:?}: expected \"quick\", \"normal\" or \"full\""
            )),
        }
    }
}

/// The training config of an effort (see [`Effort`]); `steps` caps every network's epochs.
pub fn train_config(effort: Effort, steps: Option<u32>) -> TrainConfig {
    let mut config = match effort {
        Effort::Quick => TrainConfig::tiny(),
        Effort::Full => TrainConfig::default(),
        Effort::Normal => {
            let mut c = TrainConfig::default();
            for s in schedules(&mut c) {
                s.epochs = s.epochs.div_ceil(2);
            }
            c
        }
    };
    if let Some(steps) = steps {
        for s in schedules(&mut config) {
            s.epochs = s.epochs.min(steps.max(1) as usize);
        }
    }
    config
}

fn schedules(c: &mut TrainConfig) -> [&mut Schedule; 3] {
    [
        &mut c.cvae.schedule,
        &mut c.audio.schedule,
        &mut c.keys.schedule,
    ]
}

/// Stops the core's training when the daemon's cancel flag is set (asked before every epoch).
struct Cancel<'a>(&'a AtomicBool);

impl Progress for Cancel<'_> {
    fn message(&mut self, text: &str) {
        tracing::info!(target: LOG, "{text}");
    }

    fn stop(&mut self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

pub fn train(req: &TrainRequest<'_>) -> Result<Trained> {
    let Some(validation) = req.takes.iter().rposition(|t| !t.audio.is_empty()) else {
        return Err(EngineError::Invalid(
            "no take with audio to learn from".into(),
        ));
    };
    let config = train_config(req.effort, req.steps);
    let device = req.device.resolve()?;
    let mut metrics = BTreeMap::new();
    // A parent this build cannot read (a damaged bundle, another format) must not block
    // retraining for ever: the character is trained from scratch, and the metrics say why.
    let parent = match req.parent.map(read_bundle) {
        Some(Ok(b)) => Some(b),
        Some(Err(e)) => {
            tracing::warn!(target: LOG, "the active model cannot be fine-tuned, training from scratch: {e}");
            metrics.insert("parent_unreadable".into(), e.to_string().into());
            None
        }
        None => None,
    };
    if let Some(p) = &parent
        && p.header.character.name != req.character.name
    {
        return Err(EngineError::Invalid(format!(
            "the parent model is for character {:?}, the takes for {:?}",
            p.header.character.name, req.character.name
        )));
    }
    let bundle = nets::train(
        &TrainInput {
            character: req.character,
            takes: req.takes,
            publish_sha256: req.publish_sha256.to_vec(),
            validation: Some(validation),
            config,
            parent: parent.as_ref(),
            device,
        },
        &mut Cancel(req.cancel),
    )
    .map_err(|e| match e {
        audio2rig_core::Error::Stopped(_) => EngineError::Cancelled,
        audio2rig_core::Error::Invalid(m) => EngineError::Invalid(m),
        other => EngineError::Core(other),
    })?;
    let h = &bundle.header;
    let skill = validation_skill(h);
    metrics.insert("engine".into(), ENGINE.into());
    metrics.insert("effort".into(), req.effort.as_str().into());
    metrics.insert("bundle_id".into(), h.id.clone().into());
    metrics.insert("takes".into(), h.manifest.len().into());
    metrics.insert(
        "validation_take".into(),
        req.takes[validation].name.clone().into(),
    );
    metrics.insert("fine_tuned".into(), h.training.incremental.into());
    metrics.insert("training_seconds".into(), h.training.seconds.into());
    metrics.insert(
        "channels".into(),
        h.parts
            .iter()
            .map(|p| p.channels.len())
            .sum::<usize>()
            .into(),
    );
    metrics.insert(
        "parts".into(),
        h.parts
            .iter()
            .map(|p| (p.name.clone(), json(&p.metrics)))
            .collect::<serde_json::Map<_, _>>()
            .into(),
    );
    metrics.insert("training".into(), json(&h.training));
    if !h.skipped_parts.is_empty() {
        metrics.insert(
            "skipped_parts".into(),
            h.skipped_parts
                .iter()
                .map(|s| (s.name.clone(), s.reason.clone().into()))
                .collect::<serde_json::Map<_, _>>()
                .into(),
        );
    }
    Ok(Trained {
        bundle: bundle.to_bytes()?,
        skill,
        member_skills: member_skills(h),
        metrics,
    })
}

/// A serialisable value as JSON (null if it cannot be).
fn json<T: serde::Serialize>(value: &T) -> serde_json::Value {
    serde_json::to_value(value).unwrap_or_default()
}

/// The gate's skill: the validation skill of the key file's curves (keyed as the part's `keys_from`
/// says: KeyNet's keys or the reduction rule's; the dense decoded curve for a part without key
/// scores) of every trained part, as a mean weighted by the parts' channel counts
/// (channel-weighted). Every part is scored on the same held-out takes, so weighting by frames
/// would weight them all alike; by channels, each animated channel counts once. A part whose skill
/// is not a number (a validation take on which it never moves) is left out; NaN when no part has a
/// skill (the gate refuses it).
pub fn validation_skill(h: &nets::bundle::BundleHeader) -> f64 {
    weighted_skill(h, |p| {
        let summary = p.metrics.keys.as_ref().or(p.metrics.dense.as_ref())?;
        Some((summary.skill, p.channels.len()))
    })
}

/// A cast's skill per member, as [`validation_skill`] over each member's own held-out takes
/// (`PartMetrics::members`), each part weighted by the channels scored for that member (a
/// member lacks some of the cast's channels). The gate compares each member on its own. Empty
/// for a character alone; a member no part scored is absent.
pub fn member_skills(h: &nets::bundle::BundleHeader) -> BTreeMap<String, f64> {
    let members = h.parts.iter().flat_map(|p| p.metrics.members.keys());
    let members: std::collections::BTreeSet<&String> = members.collect();
    members
        .into_iter()
        .map(|m| {
            let skill = weighted_skill(h, |p| {
                let s = p.metrics.members.get(m)?;
                Some((
                    s.skill,
                    if s.channels > 0 {
                        s.channels
                    } else {
                        p.channels.len()
                    },
                ))
            });
            (m.clone(), skill)
        })
        .collect()
}

/// The mean of the parts' `(skill, channels)`, weighted by the channels; parts without a
/// finite skill are left out; NaN when none has one.
fn weighted_skill(
    h: &nets::bundle::BundleHeader,
    part: impl Fn(&nets::bundle::PartHeader) -> Option<(f64, usize)>,
) -> f64 {
    let (mut sum, mut weight) = (0.0, 0.0);
    for (skill, channels) in h.parts.iter().filter_map(&part) {
        if skill.is_finite() {
            let w = channels as f64;
            sum += w * skill;
            weight += w;
        }
    }
    if weight > 0.0 { sum / weight } else { f64::NAN }
}

/// A bundle from bytes.
fn read_bundle(bytes: &[u8]) -> Result<Bundle> {
    Bundle::from_bytes(bytes).map_err(|e| EngineError::Bundle(e.to_string()))
}

/// A loaded model, ready to key WAVs. Shared between threads: libtorch's tensors are not `Sync`,
/// so the networks sit behind a mutex (one inference at a time per model; a 49 s line takes
/// ~0.15 s on a CPU).
pub struct Model {
    nets: Mutex<Nets>,
    id: String,
    character: String,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("id", &self.id)
            .field("character", &self.character)
            .finish_non_exhaustive()
    }
}

impl Model {
    /// The model's content id (the bundle's id; key files name it).
    pub fn id(&self) -> &str {
        &self.id
    }
}

pub fn load(bytes: &[u8], device: DeviceChoice) -> Result<Model> {
    let bundle = read_bundle(bytes)?;
    let nets =
        Nets::new(&bundle, device.resolve()?).map_err(|e| EngineError::Bundle(e.to_string()))?;
    Ok(Model {
        id: bundle.header.id.clone(),
        character: bundle.header.character.name.clone(),
        nets: Mutex::new(nets),
    })
}

/// What to key.
pub struct InferRequest<'a> {
    /// The configured character whose model keys the drop (the model must be its model): the
    /// speaker, or the speaker's cast.
    pub character: &'a Character,
    /// The cast's member who speaks (the model's condition; the key file names it); `None` for
    /// a character alone.
    pub member: Option<&'a str>,
    /// The decoded WAV (16 kHz mono).
    pub audio: &'a Audio,
    pub settings: &'a Settings,
    pub audio_sha256: &'a str,
    /// The model as the key file names it (the model store's id and version).
    pub model: ModelRef,
    /// The shot frame at which the audio starts: the key file's first frame.
    pub start_frame: i64,
}

pub fn infer(model: &Model, req: &InferRequest<'_>) -> Result<KeyFile> {
    if model.character != req.character.name {
        return Err(EngineError::Invalid(format!(
            "model {} is for character {:?}, not {:?}",
            model.id, model.character, req.character.name
        )));
    }
    let opts = InferOptions {
        start_frame: req.start_frame,
        frames: None,
        settings: req.settings.clone(),
        constants: false,
        keying: Default::default(),
        character: Some(req.member.unwrap_or(&req.character.name).to_string()),
    };
    // A panic in another inference leaves the networks as they were: the poison is ignored.
    let nets = model.nets.lock().unwrap_or_else(|e| e.into_inner());
    Ok(key_file(
        &nets,
        &req.audio.samples,
        req.audio_sha256.to_string(),
        req.model.clone(),
        &opts,
    )?)
}

/// The key file's note for keys made in the cast's default manner because nothing named one.
fn default_manner_note(default: &str, manners: &[String]) -> String {
    format!(
        "keyed in the cast's default manner {default:?}, as nothing named a manner (the cast's: \
         {}); keys in the wrong manner score far below keys in the right one, so name the shot's \
         manner in its publish, the drop's settings or `infer --manner`",
        manners.join(", ")
    )
}

/// Keys for 16 kHz mono `audio` with a loaded model, as a validated key file that names the
/// audio by `audio_sha256` and the model by `model_ref` (the CLI: the bundle's id and version;
/// the daemon: its model store's). Used by `audio2rig infer` and the daemon alike.
pub fn key_file(
    model: &Nets,
    audio: &[f32],
    audio_sha256: String,
    model_ref: ModelRef,
    opts: &InferOptions,
) -> audio2rig_core::Result<KeyFile> {
    let channels = model.infer(audio, opts)?;
    let n = opts.frames.unwrap_or_else(|| model.frames_for(audio.len()));
    let h = &model.header;
    let mut settings = opts.settings.clone();
    let mut notes = Vec::new();
    if let Some(cast) = h.character.manners() {
        // The manner in effect, the cast's default where the drop names none: said in the key
        // file, as a manner left unnamed scores far below one named (docs/character.md).
        let manner = h
            .character
            .member_of(&h.character.name, settings.manner.as_deref());
        if settings.manner.is_none() {
            notes.push(default_manner_note(manner, &cast.members));
        }
        settings.manner = Some(manner.to_string());
    }
    let keys = KeyFile {
        fps: h.fps,
        start_frame: opts.start_frame,
        end_frame: opts.start_frame + n as i64 - 1,
        // Who speaks: a cast's keys name the member they were keyed for.
        character: opts
            .character
            .clone()
            .unwrap_or_else(|| h.character.name.clone()),
        model: model_ref,
        audio: AudioRef {
            sha256: audio_sha256,
        },
        settings,
        channels,
        units: None,
        curve_types: Default::default(),
        emotions: h.character.emotions.clone(),
        result_version: None,
        notes,
    };
    keys.validate()?;
    Ok(keys)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn efforts_map_to_configs_and_steps_cap_the_epochs() {
        assert_eq!(train_config(Effort::Quick, None), TrainConfig::tiny());
        assert_eq!(train_config(Effort::Full, None), TrainConfig::default());
        let normal = train_config(Effort::Normal, None);
        let full = TrainConfig::default();
        assert!(normal.audio.schedule.epochs < full.audio.schedule.epochs);
        assert_eq!(normal.audio.encoder, full.audio.encoder);
        let capped = train_config(Effort::Full, Some(3));
        assert_eq!(capped.cvae.schedule.epochs, 3);
        assert_eq!(capped.keys.schedule.epochs, 3);
        for effort in [Effort::Quick, Effort::Normal, Effort::Full] {
            assert_eq!(effort.as_str().parse::<Effort>(), Ok(effort));
        }
        let e = "huge".parse::<Effort>().unwrap_err();
        assert_eq!(e, "\"huge\": expected \"quick\", \"normal\" or \"full\"");
    }

    #[test]
    fn a_damaged_bundle_is_refused_clearly() {
        let e = load(b"not a model at all", DeviceChoice::Cpu).unwrap_err();
        assert!(
            matches!(&e, EngineError::Bundle(m) if m.contains("magic")),
            "{e}"
        );
    }

    fn takes() -> Vec<Take> {
        use audio2rig_core::nets::testing::synthetic_take;
        vec![
            synthetic_take(1, 5.0, 24.0, 1001, 0.0).unwrap(),
            synthetic_take(2, 5.0, 24.0, 1001, 0.0).unwrap(),
        ]
    }

    fn request<'a>(
        character: &'a Character,
        takes: &'a [Take],
        shas: &'a [String],
        cancel: &'a AtomicBool,
    ) -> TrainRequest<'a> {
        TrainRequest {
            character,
            takes,
            publish_sha256: shas,
            parent: None,
            effort: Effort::Quick,
            steps: None,
            device: DeviceChoice::Cpu,
            cancel,
        }
    }

    /// The quick effort trains the networks on a SYNTHETIC character: a finite held-out skill
    /// for the gate, a bundle that loads, and a key file with keys on the trained channels.
    #[test]
    fn trains_loads_and_keys_a_wav() {
        let character = Character::new("sam", 24.0);
        let takes = takes();
        let shas = vec!["0".repeat(64); takes.len()];
        let cancel = AtomicBool::new(false);
        let trained = train(&request(&character, &takes, &shas, &cancel)).unwrap();
        assert!(trained.skill.is_finite(), "skill {}", trained.skill);
        assert_eq!(trained.metrics["engine"], ENGINE);
        assert!(trained.metrics["parts"].get("mouth").is_some());
        let model = load(&trained.bundle, DeviceChoice::Cpu).unwrap();

        // An incremental retrain fine-tunes from the bundle's bytes.
        let child = train(&TrainRequest {
            parent: Some(&trained.bundle),
            ..request(&character, &takes, &shas, &cancel)
        })
        .unwrap();
        assert_eq!(child.metrics["fine_tuned"], true);
        let parent = Bundle::from_bytes(&child.bundle).unwrap().header.parent;
        assert_eq!(parent.map(|p| p.id), Some(model.id().to_string()));

        let audio = Audio {
            samples: takes[0].audio.clone(),
            sample_rate: 16_000,
            source_rate: 16_000,
            source_channels: 1,
        };
        let settings = Settings {
            key_density: Some(0.5),
            ..Settings::default()
        };
        let model_ref = ModelRef {
            id: model.id().to_string(),
            version: 1,
        };
        let key = |character: &Character| {
            infer(
                &model,
                &InferRequest {
                    character,
                    member: None,
                    audio: &audio,
                    settings: &settings,
                    audio_sha256: &"1".repeat(64),
                    model: model_ref.clone(),
                    start_frame: 1001,
                },
            )
        };
        let keys = key(&character).unwrap();
        assert_eq!(keys.model, model_ref);
        assert_eq!(keys.character, "sam");
        assert_eq!(keys.settings, settings);
        // The key file starts at the sound's offset.
        assert_eq!(keys.start_frame, 1001);
        assert_eq!(keys.end_frame - 1001 + 1, (5.0 * 24.0) as i64);
        assert_eq!(keys.emotions, character.emotions);
        assert!(
            keys.channels
                .iter()
                .any(|c| c.part == "mouth" && !c.keys.is_empty())
        );
        // Another character's drop is not keyed with sam's model.
        let e = key(&Character::new("bob", 24.0)).unwrap_err();
        assert!(matches!(e, EngineError::Invalid(_)), "{e}");
    }

    #[test]
    fn a_set_cancel_flag_stops_training() {
        let character = Character::new("sam", 24.0);
        let takes = takes();
        let shas = vec!["0".repeat(64); takes.len()];
        let cancel = AtomicBool::new(true);
        let e = train(&request(&character, &takes, &shas, &cancel))
            .err()
            .expect("stopped");
        assert!(matches!(e, EngineError::Cancelled), "{e}");
    }

    #[test]
    fn one_short_take_is_not_enough() {
        use audio2rig_core::nets::testing::synthetic_take;
        let character = Character::new("sam", 24.0);
        // 72 frames: too short to cut into two training chunks of 48 (a longer lone take is cut).
        let takes = &[synthetic_take(1, 3.0, 24.0, 1001, 0.0).unwrap()];
        let shas = vec!["0".repeat(64)];
        let cancel = AtomicBool::new(false);
        let e = train(&request(&character, takes, &shas, &cancel))
            .err()
            .expect("refused");
        assert!(matches!(e, EngineError::Invalid(m) if m.contains("two takes")));
    }
}
