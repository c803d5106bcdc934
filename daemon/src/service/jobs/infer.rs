//! Inference jobs: a drop's payload, and its handler (the key file and `.anim` written as one
//! unit, or an error file).

use std::path::PathBuf;
use std::time::Instant;

use audio2rig_core::audio::decode_wav_bytes_within;
use audio2rig_core::formats::keys::ModelRef;
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::formats::{keys, maya_anim, sha256_bytes};
use audio2rig_jobs::{JobContext, JobError, JobKind, Task};
use serde::{Deserialize, Serialize};
use tracing::{Instrument, info, info_span, warn};

use crate::service::config::LimitsConfig;
use crate::service::confine::{self, Dir};
use crate::service::drops::{
    ErrorReport, HELP_INSIDE, Retry, Sig, file_name, file_names, write_error,
};
use crate::service::engine::{self, InferRequest};
use crate::service::prometheus::inc;
use crate::service::state::{Handle, ModelError};
use crate::show::layout::{self, PUBLISH_FILE, keys_path};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::drops";

/// An inference job's payload. `root` is the enqueuing host's root; `wav` and `result_dir` are
/// relative to it (payloads of builds before several hosts have them absolute: both are read,
/// see [`InferPayload::localized`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InferPayload {
    pub wav: PathBuf,
    pub root: PathBuf,
    pub seq: String,
    pub shot: String,
    /// The WAV's file stem: results are `<name>.keys.json`, `<name>.anim`, `<name>.error.json`.
    pub name: String,
    pub result_dir: PathBuf,
    /// The configured character whose model keys the drop (a cast, for its members).
    pub character: String,
    /// The cast's member who speaks (the model's condition); none for a character alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub member: Option<String>,
    pub model_version: u32,
    pub wav_sha256: String,
    pub settings_sha256: String,
    pub settings: Settings,
    pub sig: Sig,
}

impl InferPayload {
    /// Who speaks: the cast's member, else the character.
    pub fn speaker(&self) -> &str {
        self.member.as_deref().unwrap_or(&self.character)
    }

    /// The payload with its paths as this host sees them: relative ones joined to the root,
    /// absolute ones (older payloads) as they are, both through the config's `[paths]`.
    pub fn localized(mut self, paths: &crate::show::paths::PathMap) -> Result<Self, String> {
        let (Some(wav), Some(result_dir)) = (
            paths.resolve(&self.root, &self.wav),
            paths.resolve(&self.root, &self.result_dir),
        ) else {
            return Err(format!(
                "the job names a path outside its root ({} under {})",
                self.wav.display(),
                self.root.display()
            ));
        };
        self.root = paths.to_local(&self.root);
        self.wav = wav;
        self.result_dir = result_dir;
        Ok(self)
    }
}

/// Runs inference jobs: the key file and `.anim` written as one unit, or an error file.
pub struct InferJob(pub Handle);

impl Task for InferJob {
    const KIND: JobKind = JobKind::INFER;
    type Payload = InferPayload;

    fn run(
        &self,
        ctx: JobContext,
        p: InferPayload,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let handle = self.0.clone();
        async move {
            let p = p
                .localized(&handle.config.paths)
                .map_err(JobError::permanent)?;
            let span = info_span!(
                "job",
                id = %ctx.job.id,
                kind = "infer",
                shot = %format!("{}/{}", p.seq, p.shot),
                character = %p.character,
                member = p.member.as_deref().unwrap_or(""),
                wav = %p.name,
            );
            run_infer(handle, ctx, p).instrument(span).await
        }
    }
}

async fn run_infer(
    h: Handle,
    ctx: JobContext,
    p: InferPayload,
) -> Result<serde_json::Value, JobError> {
    let started = Instant::now();
    let last_attempt = ctx.attempt() >= ctx.job.max_attempts;
    let outcome = infer_job(&h, &p).await;
    let (message, help, permanent) = match outcome {
        Ok(Done::Written {
            channels,
            keys,
            version,
        }) => {
            inc(&h.metrics.results_written);
            h.metrics.infer_seconds.observe(started.elapsed());
            if let Some(seen) = h.drop_done(&p.wav) {
                h.metrics.drop_latency.observe(seen.elapsed());
            }
            let out = keys_path(&p.result_dir, &p.name);
            info!(target: LOG, path = %out.display(), version, channels, keys, ms = started.elapsed().as_millis() as u64, "key file written");
            return Ok(serde_json::json!({
                "keys": out,
                "result_version": version,
                "channels": channels,
                "key_count": keys,
                "model_version": p.model_version,
            }));
        }
        Ok(Done::Skipped(why)) => {
            info!(target: LOG, why, "skipped");
            return Ok(serde_json::json!({ "skipped": why }));
        }
        Err(Failure::Permanent(message, help)) => (message, help, true),
        Err(Failure::Retryable(message, help)) => (message, help, false),
    };
    if permanent || last_attempt {
        inc(&h.metrics.drop_errors);
        h.drop_done(&p.wav);
        h.record_error("infer", Some(&p.wav), message.clone());
        write_error(
            &h,
            &p.result_dir,
            &p.name,
            &ErrorReport {
                message: message.clone(),
                help: help.into(),
                retry: Retry::FixAndDropAgain,
                wav: file_name(&p.wav),
                character: Some(p.speaker().to_string()),
            },
        )
        .await;
    }
    Err(if permanent {
        JobError::permanent(message)
    } else {
        JobError::retryable(message)
    })
}

/// The error file of an inference job that died with the daemon (it was running when the daemon
/// was killed or crashed, as many times as it has attempts).
pub async fn died_with_the_daemon(h: &Handle, job: &audio2rig_jobs::Job) {
    let Some(p) = InferJob::payload_of(job).and_then(|p| p.localized(&h.config.paths).ok()) else {
        return;
    };
    let message = format!(
        "the daemon stopped {} time(s) while keying this WAV (killed, or crashed: out of memory, \
         say), so it gave up on it",
        job.attempts
    );
    h.record_error("infer", Some(&p.wav), message.clone());
    write_error(
        h,
        &p.result_dir,
        &p.name,
        &ErrorReport {
            message,
            help: "Drop the WAV again (or touch it) to key it again; if it stops the daemon \
                   every time, report it with this file and the WAV."
                .into(),
            retry: Retry::FixAndDropAgain,
            wav: file_name(&p.wav),
            character: Some(p.speaker().to_string()),
        },
    )
    .await;
}

const HELP_RETRY: &str = "The daemon tried several times; check that the out/ folder is writable \
                          and the disk not full, then drop the WAV again (or touch it).";

async fn infer_job(h: &Handle, p: &InferPayload) -> Result<Done, Failure> {
    let Some(character) = h.character(&p.character).cloned() else {
        return Err(Failure::Permanent(
            format!("the character {} is no longer configured", p.character),
            "Ask for the character to be added back to the daemon's config.",
        ));
    };
    let loaded = match h.model(&p.character, Some(p.model_version)).await {
        Ok(m) => m,
        Err(ModelError::Store(e)) if matches!(e, audio2rig_jobs::Error::Sqlx(_)) => {
            return Err(Failure::Retryable(e.to_string(), HELP_RETRY));
        }
        Err(e) => {
            return Err(Failure::Permanent(
                format!("model {} v{}: {e}", p.character, p.model_version),
                "Drop the WAV again (or touch it) to key it with the active model.",
            ));
        }
    };
    let maya = h.config.results.maya_anim;
    let roots = h.config.roots.clone();
    let limits = h.config.limits.clone();
    let reference = reference_publish(h, p).await;
    let job = p.clone();
    super::blocking("inference task", move || {
        infer_blocking(
            &roots,
            &limits,
            &job,
            &character,
            &loaded,
            maya,
            reference.as_ref(),
        )
    })
    .await
    .map_err(|e| Failure::Retryable(format!("inference task failed: {e}"), HELP_RETRY))?
}

enum Done {
    Written {
        channels: usize,
        keys: usize,
        version: u32,
    },
    Skipped(&'static str),
}

/// The publish a drop's key file takes its units, curve types and (for the same shot) sound
/// offset from: the speaker's newest ingested publish of the drop's shot, else its newest
/// ingested publish of any shot (a cast's member: the member's own publishes).
struct Reference {
    dir: PathBuf,
    same_shot: bool,
}

async fn reference_publish(h: &Handle, p: &InferPayload) -> Option<Reference> {
    let shots = match h
        .shots
        .list(
            Some(p.speaker()),
            Some(audio2rig_jobs::ShotStatus::Ingested),
        )
        .await
    {
        Ok(s) => s,
        Err(e) => {
            warn!(target: LOG, "cannot list the publishes of {}: {e}", p.speaker());
            return None;
        }
    };
    let same = shots
        .iter()
        .filter(|s| s.seq == p.seq && s.shot == p.shot)
        .max_by_key(|s| s.publish_version);
    let newest = || shots.iter().max_by_key(|s| (s.updated_at, s.id));
    let (shot, same_shot) = match same {
        Some(s) => (s, true),
        None => (newest()?, false),
    };
    Some(Reference {
        dir: PathBuf::from(&shot.path),
        same_shot,
    })
}

enum Failure {
    Permanent(String, &'static str),
    Retryable(String, &'static str),
}

/// What a drop takes from its reference publish: the anim's units and curve types, and from
/// the drop's own shot the sound offset and the manner.
struct Published {
    same_shot: bool,
    audio_start_frame: f64,
    manner: Option<String>,
    anim: audio2rig_core::formats::anim::Anim,
}

/// The reference publish, read; one that cannot be read is logged and the key file goes
/// without it.
fn read_reference(reference: &Reference) -> Option<Published> {
    let read = || -> audio2rig_core::Result<_> {
        let publish = audio2rig_core::formats::publish::read(&reference.dir.join(PUBLISH_FILE))?;
        let anim = audio2rig_core::formats::anim::read(&reference.dir.join(&publish.anim))?;
        Ok(Published {
            same_shot: reference.same_shot,
            audio_start_frame: publish.audio_start_frame,
            manner: publish.manner,
            anim,
        })
    };
    read()
        .map_err(|e| {
            warn!(target: LOG, publish = %reference.dir.display(), "cannot read the reference publish: {e}");
        })
        .ok()
}

fn infer_blocking(
    roots: &[PathBuf],
    limits: &LimitsConfig,
    p: &InferPayload,
    character: &audio2rig_core::character::Character,
    loaded: &crate::service::state::LoadedModel,
    maya: bool,
    reference: Option<&Reference>,
) -> Result<Done, Failure> {
    let bytes = match confine::read_file(roots, &p.wav, limits.wav_max_bytes, "a WAV") {
        Ok(b) => b,
        Err(e) if e.is_not_found() => {
            return Ok(Done::Skipped("the WAV was removed before it was keyed"));
        }
        Err(e) if e.is_refusal() => {
            return Err(Failure::Permanent(
                format!("the WAV is refused: {e}"),
                HELP_INSIDE,
            ));
        }
        Err(e) => return Err(Failure::Retryable(e.to_string(), HELP_RETRY)),
    };
    if sha256_bytes(&bytes) != p.wav_sha256 {
        // Its new content is a new drop, which the tracker enqueues.
        return Ok(Done::Skipped("the WAV changed after it was enqueued"));
    }
    let audio = decode_wav_bytes_within(&bytes, &p.wav, limits.wav_max_seconds).map_err(|e| {
        Failure::Permanent(
            format!("the WAV cannot be read: {e}"),
            "Export the WAV again and drop it again.",
        )
    })?;
    // Units and curve types from the character's publishes; the sound offset and the manner
    // from the sidecar, else from the shot's publish, else 0 and the cast's default.
    let published = reference.and_then(read_reference);
    let shot = published.as_ref().filter(|r| r.same_shot);
    let start_frame = (p.settings.start_frame)
        .or(shot.map(|r| r.audio_start_frame.round() as i64))
        .unwrap_or(0);
    let mut settings = p.settings.clone();
    if settings.manner.is_none() {
        settings.manner = shot_manner(character, shot.and_then(|r| r.manner.as_deref()));
    }
    let mut keys = engine::infer(
        &loaded.model,
        &InferRequest {
            character,
            member: p.member.as_deref(),
            audio: &audio,
            settings: &settings,
            audio_sha256: &p.wav_sha256,
            model: ModelRef {
                id: loaded.id.clone(),
                version: loaded.version,
            },
            start_frame,
        },
    )
    .map_err(|e| match e {
        engine::EngineError::Core(audio2rig_core::Error::Io { .. }) => {
            Failure::Retryable(e.to_string(), HELP_RETRY)
        }
        _ => Failure::Permanent(
            format!("inference failed: {e}"),
            "Check the settings sidecar; if it persists, report it with this file.",
        ),
    })?;
    if let Some(r) = &published {
        keys.describe_from(&r.anim);
    }
    write_results(roots, p, keys, maya)
}

/// The manner a drop that names none is keyed in: its shot's published one, where the cast keys
/// in it (a manner the cast has dropped since is logged and left out), else none: the cast's
/// default, which the key file notes and the log warns of.
fn shot_manner(
    character: &audio2rig_core::character::Character,
    published: Option<&str>,
) -> Option<String> {
    let cast = character.manners()?;
    match published {
        Some(m) if character.manner_problem(Some(m)).is_none() => {
            info!(target: LOG, manner = m, "keyed in the manner of the shot's publish");
            return Some(m.to_string());
        }
        Some(m) => {
            warn!(target: LOG, manner = m, "the shot's publish names a manner the cast no longer lists");
        }
        None => {}
    }
    warn!(
        target: LOG,
        default = cast.default.as_deref().unwrap_or_default(),
        "no manner named by the drop's settings or the shot's publish: keyed in the cast's default"
    );
    None
}

/// The key file (a new version of the drop's result), and the `.anim` and its selection `.mel`
/// when asked for, written as one unit that also removes an old error file.
fn write_results(
    roots: &[PathBuf],
    p: &InferPayload,
    mut keys: keys::KeyFile,
    maya: bool,
) -> Result<Done, Failure> {
    let invalid = |e: audio2rig_core::Error| {
        Failure::Permanent(
            format!("the keys cannot be written: {e}"),
            "Report it with this file and the WAV.",
        )
    };
    let write_failed =
        |e: String| Failure::Retryable(format!("cannot write the results: {e}"), HELP_RETRY);
    let dir = Dir::open(roots, &p.result_dir, true).map_err(|e| {
        if e.is_refusal() {
            Failure::Permanent(
                format!("the out/ folder is refused: {e}"),
                "The out/ folder (or a folder above it) leads outside the daemon's roots; make \
                 it a real folder inside the show and drop the WAV again.",
            )
        } else {
            write_failed(e.to_string())
        }
    })?;
    let version = next_version(&dir, &p.name, &mut keys);
    let keys_bytes = keys::to_vec(&keys).map_err(invalid)?;
    let anim = if maya && !keys.channels.is_empty() {
        let anim = maya_anim::MayaAnim::from_key_file(&keys, &maya_anim::WriteOptions::default())
            .map_err(invalid)?;
        Some(anim)
    } else {
        None
    };
    let (keys_name, anim_name, error_name) = file_names(&p.name);
    let anim_text = anim
        .as_ref()
        .map(maya_anim::to_string)
        .transpose()
        .map_err(invalid)?;
    let mel = anim
        .as_ref()
        .map(|a| maya_anim::selection_mel(a, &anim_name));
    let keys_version = layout::keys_version_file(&p.name, version);
    let anim_version = layout::maya_anim_version_file(&p.name, version);
    let mel_name = layout::selection_mel_file(&p.name);
    // The version first, then the .anim and its .mel, the key file (what tools look for) last:
    // whoever sees it sees the whole result, written as one unit.
    let mut files: Vec<(&str, &[u8])> = Vec::new();
    if let Some(text) = &anim_text {
        files.push((&anim_version, text.as_bytes()));
    }
    files.push((&keys_version, &keys_bytes));
    if let (Some(text), Some(mel)) = (&anim_text, &mel) {
        files.push((&anim_name, text.as_bytes()));
        files.push((&mel_name, mel.as_bytes()));
    }
    files.push((&keys_name, &keys_bytes));
    dir.write_unit(&files, &[&error_name])
        .map_err(|e| write_failed(format!("{}: {e}", p.result_dir.display())))?;
    Ok(Done::Written {
        channels: keys.channels.len(),
        keys: keys.channels.iter().map(|c| c.keys.len()).sum(),
        version,
    })
}

/// The version a drop's new result gets (recorded in `keys.result_version`): one past the newest
/// `<name>.vNNN.keys.json` in the folder, or the newest itself when the result is the same (a job
/// run again, at-least-once, adds no version). Earlier versions stay.
fn next_version(dir: &Dir, name: &str, keys: &mut keys::KeyFile) -> u32 {
    let newest = layout::versions_among(dir.names().iter().map(String::as_str), name)
        .last()
        .copied();
    let version = match newest {
        Some(v) => {
            keys.result_version = Some(v);
            let file = layout::keys_version_file(name, v);
            let same = dir
                .read(&file, crate::service::api::MAX_RESULT_BYTES, "a key file")
                .ok()
                .and_then(|b| keys::from_slice(&b, dir.path().join(&file)).ok())
                .is_some_and(|old| old == *keys);
            if same { v } else { v + 1 }
        }
        None => 1,
    };
    keys.result_version = Some(version);
    version
}
