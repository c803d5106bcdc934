//! `audio2rig infer`: a model bundle and a WAV -> an `audio2rig-keys` v1 file (and with `--anim`
//! a Maya `.anim`), with the artist's controls from a settings sidecar and flags.

use std::path::{Path, PathBuf};
use std::time::Instant;

use audio2rig_core::audio::load_wav;
use audio2rig_core::formats::keys::{self, KeyFile, ModelRef};
use audio2rig_core::formats::settings::{
    self, EmotionKey, EmotionSpec, Filters, Settings, TangentFilter, ValueFilter,
};
use audio2rig_core::formats::{maya_anim, sha256_file};
use audio2rig_core::infer::{InferOptions, Keying, Model};
use audio2rig_core::nets::Bundle;
use audio2rig_core::{Error, Result};

use crate::service::engine;

#[derive(Debug, clap::Args)]
pub struct InferArgs {
    /// The model bundle (from `audio2rig train`).
    #[arg(long)]
    pub model: PathBuf,
    /// The dialogue (any WAV; resampled to 16 kHz mono).
    #[arg(long)]
    pub wav: PathBuf,
    /// The key file to write (`<name>.keys.json`).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Also write a Maya .anim (beside the key file, or at the path given) and the .mel beside it
    /// that selects its nodes in row order.
    // `--anim` alone is `Some(None)` (an empty default path would be refused by clap's path
    // parser as a missing value).
    #[arg(long, num_args = 0..=1)]
    pub anim: Option<Option<PathBuf>>,
    /// A settings sidecar (audio2rig-settings); default: `<wav stem>.json` beside the WAV if
    /// present. Flags override its fields.
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// The shot frame at which the audio starts [default: the settings' start_frame, else 0].
    #[arg(long)]
    pub start_frame: Option<i64>,
    /// A publish version folder of the character: the key file takes the units and curve types
    /// of its anim.json (what the .anim export writes in its header and curves), and a cast by
    /// manner keys in its manner unless --manner or the settings name one.
    #[arg(long, value_name = "PUBLISH_DIR")]
    pub reference: Option<PathBuf>,
    /// Who speaks, for a cast's model (one of its members; docs/character.md, "Casts").
    #[arg(long)]
    pub character: Option<String>,
    /// The manner to key in, for the model of a cast by manner [default: the settings', else
    /// the --reference publish's, else the cast's default] (docs/character.md, "Manners").
    #[arg(long)]
    pub manner: Option<String>,
    /// Frames to animate (default: the audio's length at the model's frame rate).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Emotion weights for the whole take, 0..1 each, mixable: `sad=0.7,happy=0.3` (grammar:
    /// docs/character.md, "Emotions").
    #[arg(long)]
    pub emotion: Option<String>,
    /// An emotion key (repeatable): `FRAME:name=w,name=w` (a mood change inside the shot,
    /// interpolated between keys; weights as for --emotion).
    #[arg(long = "emotion-key", value_name = "FRAME:WEIGHTS")]
    pub emotion_keys: Vec<String>,
    /// Multiplies the number of keys (0.5 half as many, 2 twice).
    #[arg(long)]
    pub key_density: Option<f64>,
    /// Animate on Ns: keys only on every Nth frame from the start (2 = on 2s).
    #[arg(long)]
    pub rate: Option<u32>,
    /// Tangents: model (KeyNet), clamped (no overshoot), flat, linear.
    #[arg(long, value_enum)]
    pub tangents: Option<TangentFilter>,
    /// Value filter: v' = clamp(gain * v + offset, min, max), |v'| < threshold -> 0.
    #[arg(long)]
    pub value_gain: Option<f64>,
    #[arg(long)]
    pub value_offset: Option<f64>,
    #[arg(long)]
    pub value_min: Option<f64>,
    #[arg(long)]
    pub value_max: Option<f64>,
    #[arg(long)]
    pub value_threshold: Option<f64>,
    /// Gaussian smoothing per part, sigma in frames (repeatable): `upper=2`.
    #[arg(long, value_name = "PART=SIGMA")]
    pub smooth: Vec<String>,
    /// Stepped keys (2D) held at least this many frames.
    #[arg(long)]
    pub stepped: Option<u32>,
    /// Also write the channels that never move in training, at their constant.
    #[arg(long)]
    pub constants: bool,
    /// Where keys come from: auto (per face part, whichever rebuilt the held-out takes better:
    /// recorded in the model), keynet (KeyNet's keys), reduction (the reduction rule on the
    /// decoded curve) or every-frame (the decoded curve baked).
    #[arg(long, value_enum, default_value = "auto")]
    pub keying: Keying,
    /// Also write the dense decoded curves, key probabilities and slopes as JSON (analysis).
    #[arg(long)]
    pub dump_dense: Option<PathBuf>,
}

/// The outcome of one inference.
#[derive(Debug, Clone)]
pub struct Inferred {
    pub keys: KeyFile,
    pub audio_seconds: f64,
    /// Seconds from the loaded model and decoded audio to the keys.
    pub compute_seconds: f64,
}

pub fn run(args: InferArgs, device: tch::Device) -> anyhow::Result<()> {
    let mut settings = settings_from_args(&args)?;
    let bundle = Bundle::load(&args.model)?;
    let model = Model::new(&bundle, device)?;
    let reference = args.reference.as_deref().map(read_reference).transpose()?;
    if settings.manner.is_none() && model.header.character.manners().is_some() {
        settings.manner = reference.as_ref().and_then(|(p, _)| p.manner.clone());
    }
    if let Some(frames) = args.frames {
        audio2rig_core::limits::check_frames(frames, model.header.fps, "--frames")
            .map_err(anyhow::Error::msg)?;
    }
    let keying = args.keying;
    let start_frame = args.start_frame.or(settings.start_frame).unwrap_or(0);
    let mut inferred = infer_file(
        &model,
        &args.wav,
        &InferOptions {
            start_frame,
            frames: args.frames,
            settings: settings.clone(),
            constants: args.constants,
            keying,
            character: args.character.clone(),
        },
    )?;
    if let Some(path) = &args.dump_dense {
        let audio = load_wav(&args.wav)?;
        let n = args
            .frames
            .unwrap_or_else(|| model.frames_for(audio.samples.len()));
        let _guard = tch::no_grad_guard();
        let features = model.features(&audio.samples, n)?;
        let cond = model.conditions(
            settings.emotion.as_ref(),
            args.character.as_deref(),
            settings.manner.as_deref(),
            start_frame,
            n,
        )?;
        let dense = model.dense(&features, n, &cond);
        std::fs::write(path, serde_json::to_vec(&dense)?)?;
    }
    if let Some((_, anim)) = &reference {
        inferred.keys.describe_from(anim);
    }
    keys::write(&args.out, &inferred.keys)?;
    let count: usize = inferred.keys.channels.iter().map(|c| c.keys.len()).sum();
    println!(
        "{} keys on {} channels over frames {}..={} written to {} ({:.1} s of audio in {:.3} s, {:.0}x real time)",
        count,
        inferred.keys.channels.len(),
        inferred.keys.start_frame,
        inferred.keys.end_frame,
        args.out.display(),
        inferred.audio_seconds,
        inferred.compute_seconds,
        inferred.audio_seconds / inferred.compute_seconds.max(1e-9)
    );
    for note in &inferred.keys.notes {
        eprintln!("note: {note}");
    }
    if let Some(anim) = &args.anim {
        let path = anim
            .clone()
            .unwrap_or_else(|| crate::show::layout::maya_anim_path_beside(&args.out));
        let anim = maya_anim::MayaAnim::from_key_file(&inferred.keys, &Default::default())
            .map_err(|e| anyhow::anyhow!("{}: refusing to write: {e}", path.display()))?;
        let mel = maya_anim::write_with_selection_mel(&path, &anim)?;
        println!(
            "Maya .anim written to {} (and {}, which selects its nodes in row order for File > \
             Import)",
            path.display(),
            mel.display()
        );
    }
    Ok(())
}

/// A publish version folder's publish.json and the anim it names.
fn read_reference(
    dir: &Path,
) -> Result<(
    audio2rig_core::formats::publish::Publish,
    audio2rig_core::formats::anim::Anim,
)> {
    let publish = audio2rig_core::formats::publish::read(&dir.join("publish.json"))?;
    let anim = audio2rig_core::formats::anim::read(&dir.join(&publish.anim))?;
    Ok((publish, anim))
}

/// Infers keys for a WAV file with a loaded model.
pub fn infer_file(model: &Model, wav: &Path, opts: &InferOptions) -> Result<Inferred> {
    let audio = load_wav(wav)?;
    if opts.frames.is_none() {
        model
            .frames_or_reason(audio.samples.len())
            .map_err(|reason| Error::wav(wav, reason))?;
    }
    let sha256 = sha256_file(wav)?;
    let h = &model.header;
    let model_ref = ModelRef {
        id: h.id.clone(),
        version: h.version,
    };
    let started = Instant::now();
    let keys = engine::key_file(model, &audio.samples, sha256, model_ref, opts)?;
    let compute_seconds = started.elapsed().as_secs_f64();
    Ok(Inferred {
        keys,
        audio_seconds: audio.duration_seconds(),
        compute_seconds,
    })
}

/// The sidecar (explicit, or `<wav stem>.json` beside the WAV) with the flags on top.
pub fn settings_from_args(args: &InferArgs) -> Result<Settings> {
    let sidecar = match &args.settings {
        Some(p) => Some(p.clone()),
        None => {
            let p = args.wav.with_extension("json");
            p.is_file().then_some(p)
        }
    };
    let mut s = match sidecar {
        Some(p) => settings::read(&p)?,
        None => Settings::default(),
    };
    if let Some(e) = &args.emotion {
        s.emotion = Some(EmotionSpec::Constant(settings::parse_emotion_weights(
            [e.as_str()],
            "--emotion",
        )?));
    }
    if !args.emotion_keys.is_empty() {
        let mut keys = Vec::new();
        for k in &args.emotion_keys {
            let (frame, weights) = k.split_once(':').ok_or_else(|| {
                Error::Invalid(format!("--emotion-key {k}: expected FRAME:name=w,..."))
            })?;
            let frame: f64 = frame
                .trim()
                .parse()
                .map_err(|_| Error::Invalid(format!("--emotion-key {k}: bad frame {frame:?}")))?;
            keys.push(EmotionKey {
                frame,
                weights: settings::parse_emotion_weights([weights], "--emotion-key")?,
            });
        }
        keys.sort_by(|a, b| a.frame.total_cmp(&b.frame));
        s.emotion = Some(EmotionSpec::Keys(keys));
    }
    if let Some(m) = &args.manner {
        s.manner = Some(m.clone());
    }
    if let Some(d) = args.key_density {
        s.key_density = Some(d);
    }
    if let Some(h) = args.stepped {
        s.stepped = Some(h);
    }
    for sm in &args.smooth {
        let (part, sigma) = sm
            .split_once('=')
            .ok_or_else(|| Error::Invalid(format!("--smooth {sm}: expected PART=SIGMA")))?;
        let sigma: f64 = sigma
            .parse()
            .map_err(|_| Error::Invalid(format!("--smooth {sm}: bad sigma")))?;
        s.smooth.insert(part.to_string(), sigma);
    }
    let value_flags = [
        args.value_gain,
        args.value_offset,
        args.value_min,
        args.value_max,
        args.value_threshold,
    ];
    if args.rate.is_some() || args.tangents.is_some() || value_flags.iter().any(Option::is_some) {
        let mut f: Filters = s.filters.clone().unwrap_or_default();
        if let Some(r) = args.rate {
            f.rate = Some(r);
        }
        if let Some(t) = args.tangents {
            f.tangent = Some(t);
        }
        if value_flags.iter().any(Option::is_some) {
            let mut v: ValueFilter = f.value.clone().unwrap_or_default();
            if let Some(x) = args.value_gain {
                v.gain = x;
            }
            if let Some(x) = args.value_offset {
                v.offset = x;
            }
            if args.value_min.is_some() {
                v.min = args.value_min;
            }
            if args.value_max.is_some() {
                v.max = args.value_max;
            }
            if let Some(x) = args.value_threshold {
                v.threshold = x;
            }
            f.value = Some(v);
        }
        s.filters = Some(f);
    }
    s.validate()?;
    Ok(s)
}
