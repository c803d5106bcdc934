//! Drops: a WAV in a shot's `audio2rig/in/` (with an optional `<name>.json` settings sidecar)
//! becomes an inference job, and the job's result a key file in `audio2rig/out/`.
//!
//! - A drop counts once its size and mtime (and its sidecar's) have held still for the settle time
//!   and the WAV parses; a WAV that still does not parse after twice the settle time is corrupt
//!   and gets an error file. A file that changes while it is read waits another settle time.
//! - The character: the sidecar's `character`, else the shot's only published (configured)
//!   character, else `default_character`; two candidates are an error file, never a guess.
//! - The job's idempotency key is `infer:<wav sha256>:<settings sha256>:<model version>:<drop
//!   path>`: the same WAV and settings at the same place are keyed once per model version; a
//!   changed WAV or sidecar is keyed again. (`audio2rig_jobs::infer_key` plus the drop's path,
//!   relative to its root: two drops of the same audio in two shots are two results. See
//!   docs/design.md, "The job queue and the model store".)
//! - A drop whose character has no active model yet waits (and says so in its error file); it is
//!   enqueued when a model becomes active.
//! - The animator's gesture always works: the same WAV dropped again (copied over, touched), or
//!   its result deleted, runs its job again when that job died or its result files are missing.
//! - A WAV still held open by its writer (inotify saw it written and not closed) does not count
//!   until it is closed, or has held still for [`WRITER_PATIENCE`]: a slow writer that pauses
//!   longer than the settle time gets one result, not one per pause.
//! - Every file is read and written inside the roots ([`crate::service::confine`]); the key file, the
//!   `.anim` and the removal of an old error file are written as one unit.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, UNIX_EPOCH};

use audio2rig_core::audio::decode_wav_bytes_within;
use audio2rig_core::formats::keys::ModelRef;
use audio2rig_core::formats::settings::{self, Settings};
use audio2rig_core::formats::{keys, maya_anim, sha256_bytes};
use audio2rig_jobs::{
    Handler, JobContext, JobError, JobFilter, JobKind, JobState, NewJob, infer_key,
};
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, mpsc};
use tracing::{Instrument, debug, info, info_span, warn};

use crate::service::config::LimitsConfig;
use crate::service::confine::{self, ConfineError, Dir};
use crate::service::engine::{self, InferRequest};
use crate::service::prometheus::inc;
use crate::service::state::{Event, Handle, ModelError};
pub use crate::service::watch::Activity;
use crate::show::character;
use crate::show::layout::{self, PUBLISH_FILE, error_path, keys_path, maya_anim_path};

/// A settings sidecar is small: anything larger is refused unread.
pub const MAX_SIDECAR_BYTES: u64 = 1 << 20;

/// How long a WAV its writer still holds open must hold still before it counts anyway (the
/// close event was lost, or the writer hung).
pub const WRITER_PATIENCE: Duration = Duration::from_secs(30);

/// What the router tells the tracker.
#[derive(Debug)]
pub enum DropMsg {
    /// This WAV (or its sidecar) changed.
    Touch(usize, PathBuf, Activity),
    /// A full scan's WAVs, and those of them whose result files are missing.
    Scan(Vec<(usize, PathBuf)>, HashSet<PathBuf>),
    /// A result file of this WAV was removed: look at the drop again.
    ResultGone(usize, PathBuf),
}

/// A file's size and modification time, and its sidecar's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sig {
    pub len: u64,
    pub mtime_ns: i128,
    pub sidecar: Option<(u64, i128)>,
}

fn stat(path: &Path) -> Option<(u64, i128)> {
    let meta = std::fs::metadata(path).ok()?;
    if !meta.is_file() {
        return None;
    }
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos() as i128);
    Some((meta.len(), mtime))
}

fn signature(wav: &Path) -> Option<Sig> {
    let (len, mtime_ns) = stat(wav)?;
    Some(Sig {
        len,
        mtime_ns,
        sidecar: stat(&layout::settings_path(wav)),
    })
}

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
    pub character: String,
    pub model_version: u32,
    pub wav_sha256: String,
    pub settings_sha256: String,
    pub settings: Settings,
    pub sig: Sig,
}

impl InferPayload {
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

struct Pending {
    root: usize,
    sig: Sig,
    stable_since: Instant,
    /// The WAV did not parse once already (a second failure after twice the settle time: corrupt).
    failed_once: bool,
    /// Written and not closed yet (native events only).
    writer_open: bool,
}

impl Pending {
    fn new(root: usize, sig: Sig, stable_since: Instant) -> Self {
        Pending {
            root,
            sig,
            stable_since,
            failed_once: false,
            writer_open: false,
        }
    }

    /// How long it must hold still before it is read.
    fn needed(&self, settle: Duration) -> Duration {
        if self.writer_open {
            WRITER_PATIENCE.max(settle * 2)
        } else if self.failed_once {
            settle * 2
        } else {
            settle
        }
    }
}

/// What the tracker remembers of a drop it has dealt with.
#[derive(Debug, Clone)]
struct Known {
    sig: Sig,
}

/// The drop tracker: settles, validates and submits drops. One task owns it.
pub struct Tracker {
    handle: Handle,
    pending: HashMap<PathBuf, Pending>,
    known: HashMap<PathBuf, Known>,
}

impl Tracker {
    /// A tracker that remembers every drop already in the queue (a restart repeats nothing).
    pub async fn new(handle: Handle) -> anyhow::Result<Tracker> {
        let jobs = handle
            .queue
            .list(&JobFilter {
                kind: Some(JobKind::INFER),
                state: None,
                limit: 10_000_000,
            })
            .await?;
        let mut known: HashMap<PathBuf, (i64, Known)> = HashMap::new();
        for job in jobs {
            let Some(p) = serde_json::from_value::<InferPayload>(job.payload)
                .ok()
                .and_then(|p| p.localized(&handle.config.paths).ok())
            else {
                continue;
            };
            let entry = known
                .entry(p.wav)
                .or_insert((job.id.0, Known { sig: p.sig }));
            if job.id.0 >= entry.0 {
                *entry = (job.id.0, Known { sig: p.sig });
            }
        }
        info!(drops = known.len(), "drops already in the queue");
        Ok(Tracker {
            handle,
            pending: HashMap::new(),
            known: known.into_iter().map(|(k, (_, v))| (k, v)).collect(),
        })
    }

    pub async fn run(
        mut self,
        mut rx: mpsc::UnboundedReceiver<DropMsg>,
        mut events: broadcast::Receiver<Event>,
    ) {
        let h = self.handle.clone();
        let settle = h.config.settle;
        // Besides the deadlines, a slow look at the pending files in case their events are lost.
        let every = (settle / 2).clamp(Duration::from_millis(25), Duration::from_secs(1));
        loop {
            // The earliest moment a pending drop can count: it is checked then, not a tick later.
            let next = self
                .pending
                .values()
                .map(|p| p.stable_since + p.needed(settle))
                .min()
                .map(|t| t.min(Instant::now() + every));
            tokio::select! {
                _ = h.shutdown.wait() => return,
                msg = rx.recv() => match msg {
                    None => return,
                    Some(DropMsg::Touch(root, wav, activity)) => self.touch(root, wav, activity),
                    Some(DropMsg::Scan(wavs, missing)) => {
                        for (root, wav) in wavs {
                            if missing.contains(&wav) {
                                self.known.remove(&wav);
                            }
                            self.touch(root, wav, Activity::Other);
                        }
                    }
                    Some(DropMsg::ResultGone(root, wav)) => {
                        self.known.remove(&wav);
                        self.touch(root, wav, Activity::Other);
                    }
                },
                event = events.recv() => match event {
                    Ok(Event::ModelActivated { character, version }) => {
                        self.model_activated(&character, version);
                    }
                    Ok(_) => {}
                    Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => return,
                },
                _ = tokio::time::sleep_until(next.unwrap_or_else(Instant::now).into()), if next.is_some() => {
                    self.check().await
                }
            }
        }
    }

    fn touch(&mut self, root: usize, wav: PathBuf, activity: Activity) {
        let Some(sig) = signature(&wav) else {
            // Gone (or not a file): forget it.
            self.pending.remove(&wav);
            self.handle.drop_waits_no_more(&wav);
            return;
        };
        if matches!(activity, Activity::Other | Activity::Removed)
            && self.known.get(&wav).is_some_and(|k| k.sig == sig)
        {
            return;
        }
        let now = Instant::now();
        let p = match self.pending.get_mut(&wav) {
            Some(p) => {
                if p.sig != sig {
                    p.sig = sig;
                    p.stable_since = now;
                }
                p
            }
            None => {
                if self.known.get(&wav).is_some_and(|k| k.sig == sig)
                    && activity == Activity::Closed
                {
                    // Closed without a change since it was keyed.
                    return;
                }
                self.handle.drop_seen(&wav, now);
                self.pending
                    .entry(wav)
                    .or_insert(Pending::new(root, sig, now))
            }
        };
        match activity {
            Activity::Written => p.writer_open = true,
            Activity::Closed => p.writer_open = false,
            Activity::Other | Activity::Removed => {}
        }
    }

    /// A new model: the drops that waited for it go now; with `regenerate_on_new_model`, every
    /// drop of the character is keyed again.
    fn model_activated(&mut self, character: &str, version: u32) {
        let h = self.handle.clone();
        let mut again: Vec<PathBuf> = h.drops_waiting_for(character);
        if h.config.results.regenerate_on_new_model {
            again.extend(self.known.keys().cloned());
        }
        info!(
            character,
            version,
            drops = again.len(),
            "a new model is active; looking at the drops again"
        );
        let ready = Instant::now()
            .checked_sub(h.config.settle * 3)
            .unwrap_or_else(Instant::now);
        for wav in again {
            self.known.remove(&wav);
            let Some(root) = h.layouts.iter().position(|l| wav.starts_with(&l.root)) else {
                continue;
            };
            if let Some(sig) = signature(&wav) {
                self.pending.insert(wav, Pending::new(root, sig, ready));
            }
        }
    }

    async fn check(&mut self) {
        let settle = self.handle.config.settle;
        let now = Instant::now();
        let mut ready = Vec::new();
        self.pending.retain(|wav, p| {
            let Some(sig) = signature(wav) else {
                return false;
            };
            if sig != p.sig {
                p.sig = sig;
                p.stable_since = now;
                return true;
            }
            if now.duration_since(p.stable_since) >= p.needed(settle) {
                ready.push((wav.clone(), p.sig));
            }
            true
        });
        if ready.is_empty() {
            return;
        }
        let paths: Vec<PathBuf> = ready.iter().map(|(w, _)| w.clone()).collect();
        let roots = self.handle.config.roots.clone();
        let limits = self.handle.config.limits.clone();
        let read = match tokio::task::spawn_blocking(move || {
            ready
                .into_iter()
                .map(|(wav, sig)| {
                    let r = read_drop(&roots, &limits, &wav, sig);
                    (wav, r)
                })
                .collect::<Vec<_>>()
        })
        .await
        {
            Ok(read) => read,
            Err(e) => {
                // Look again after another settle time.
                self.handle
                    .record_error("drop", None, format!("reading drops failed: {e}"));
                for wav in paths {
                    if let Some(p) = self.pending.get_mut(&wav) {
                        p.stable_since = Instant::now();
                    }
                }
                return;
            }
        };
        for (wav, result) in read {
            match result {
                Read::Changed => {
                    if let Some(p) = self.pending.get_mut(&wav) {
                        p.stable_since = Instant::now();
                    }
                }
                Read::BadWav(message) => {
                    let Some(p) = self.pending.get_mut(&wav) else {
                        continue;
                    };
                    if !p.failed_once {
                        // Perhaps still arriving (a copy that paused): one more settle time.
                        p.failed_once = true;
                        continue;
                    }
                    let (root, sig) = (p.root, p.sig);
                    self.pending.remove(&wav);
                    self.known.insert(wav.clone(), Known { sig });
                    self.fail(
                        root,
                        &wav,
                        &format!("the WAV cannot be read: {message}"),
                        "Export the WAV again (PCM or float, any rate) and drop it again.",
                    )
                    .await;
                }
                Read::Refused(message, help) => {
                    let Some(p) = self.pending.remove(&wav) else {
                        continue;
                    };
                    self.known.insert(wav.clone(), Known { sig: p.sig });
                    self.fail(p.root, &wav, &message, help).await;
                }
                Read::BadSettings(message) => {
                    let Some(p) = self.pending.remove(&wav) else {
                        continue;
                    };
                    self.known.insert(wav.clone(), Known { sig: p.sig });
                    self.fail(
                        p.root,
                        &wav,
                        &format!("the settings sidecar is not valid: {message}"),
                        "Fix the .json beside the WAV (see docs/formats.md, audio2rig-settings) \
                         and save it again; the drop is processed again when it changes.",
                    )
                    .await;
                }
                Read::Ok(ok) => {
                    let Some(p) = self.pending.remove(&wav) else {
                        continue;
                    };
                    self.known.insert(wav.clone(), Known { sig: p.sig });
                    self.submit(p.root, &wav, p.sig, *ok).await;
                }
            }
        }
    }

    async fn submit(&mut self, root: usize, wav: &Path, sig: Sig, read: ReadOk) {
        let h = self.handle.clone();
        let layout = &h.layouts[root];
        let Some(addr) = layout.parse_drop_dir(wav) else {
            return;
        };
        let name = drop_name(wav);
        let result_dir = layout.result_dir(&addr.seq, &addr.shot);
        let character = match self.resolve_character(root, &addr.seq, &addr.shot, &read.settings) {
            Ok(c) => c,
            Err((message, help)) => {
                self.fail(root, wav, &message, &help).await;
                return;
            }
        };
        let active = match h.models.active(&character).await {
            Ok(a) => a,
            Err(e) => {
                // The database is unavailable: try again at the next scan.
                self.known.remove(wav);
                h.record_error("drop", Some(wav), format!("cannot read the models: {e}"));
                return;
            }
        };
        let Some(active) = active else {
            inc(&h.metrics.drops_waiting);
            h.drop_waits(wav, &character);
            info!(wav = %wav.display(), %character, "drop waits for the first model");
            write_error(&h, &result_dir, &name, &waiting_report(&h, wav, &character)).await;
            return;
        };
        h.drop_waits_no_more(wav);
        let rel = wav.strip_prefix(&layout.root).unwrap_or(wav);
        let key = format!(
            "{}:{}",
            infer_key(&read.wav_sha256, &read.settings_sha256, active.version),
            rel.display()
        );
        // Relative to the root: another host finds them under its own mount of it.
        let payload = InferPayload {
            wav: rel.to_path_buf(),
            root: layout.root.clone(),
            seq: addr.seq,
            shot: addr.shot,
            name,
            result_dir: result_dir
                .strip_prefix(&layout.root)
                .unwrap_or(&result_dir)
                .to_path_buf(),
            character,
            model_version: active.version,
            wav_sha256: read.wav_sha256,
            settings_sha256: read.settings_sha256,
            settings: read.settings,
            sig,
        };
        let job = match serde_json::to_value(&payload) {
            Ok(v) => NewJob::new(JobKind::INFER, v).idempotency_key(key),
            Err(e) => {
                h.record_error("drop", Some(wav), format!("cannot encode the job: {e}"));
                return;
            }
        };
        match h.queue.enqueue(job).await {
            Ok(e) if e.created => {
                inc(&h.metrics.drops_enqueued);
                info!(job = %e.id, wav = %wav.display(), character = %payload.character, model = payload.model_version, "drop enqueued");
            }
            Ok(e) => self.again(e.id, wav, &payload).await,
            Err(e) => {
                self.known.remove(wav);
                h.record_error("drop", Some(wav), format!("cannot enqueue: {e}"));
            }
        }
    }

    fn resolve_character(
        &self,
        root: usize,
        seq: &str,
        shot: &str,
        settings: &Settings,
    ) -> Result<String, (String, String)> {
        let h = &self.handle;
        let clues = character::Clues {
            named: settings.character.as_deref(),
            shot: Some((seq, shot, h.shot_characters(root, seq, shot))),
        };
        character::resolve(
            &clues,
            &h.config.characters,
            h.config.default_character.as_deref(),
            character::Rules::DROPS,
        )
        .map_err(|why| unresolved_report(h, seq, shot, why))
    }

    /// The drop's job exists already: the same WAV and settings were keyed with this model. The
    /// gesture (dropped again, touched, result deleted) runs it again when it died, was
    /// cancelled, or succeeded but its result files are gone; a job still waiting is left alone.
    async fn again(&self, id: audio2rig_jobs::JobId, wav: &Path, p: &InferPayload) {
        let h = &self.handle;
        let Ok(p) = p.clone().localized(&h.config.paths) else {
            return;
        };
        let job = match h.queue.get(id).await {
            Ok(job) => job,
            Err(e) => {
                h.record_error("drop", Some(wav), format!("cannot read its job: {e}"));
                return;
            }
        };
        let rerun = match job.state {
            JobState::Pending | JobState::Running => false,
            JobState::Dead | JobState::Cancelled => true,
            JobState::Succeeded => {
                let (roots, dir, name) =
                    (h.config.roots.clone(), p.result_dir.clone(), p.name.clone());
                let maya = h.config.results.maya_anim;
                let skipped = job
                    .result
                    .as_ref()
                    .is_some_and(|r| r.get("skipped").is_some());
                skipped
                    || tokio::task::spawn_blocking(move || {
                        !results_present(&roots, &dir, &name, maya)
                    })
                    .await
                    .unwrap_or(false)
            }
        };
        if !rerun {
            debug!(job = %id, wav = %wav.display(), "this WAV and settings were already keyed with this model");
            h.drop_done(wav);
            return;
        }
        match h.queue.rerun(id, None).await {
            Ok(_) => {
                inc(&h.metrics.drops_enqueued);
                info!(job = %id, wav = %wav.display(), was = %job.state.as_str(), "drop keyed again");
            }
            Err(e) => h.record_error("drop", Some(wav), format!("cannot run its job again: {e}")),
        }
    }

    async fn fail(&self, root: usize, wav: &Path, message: &str, help: &str) {
        let h = &self.handle;
        inc(&h.metrics.drop_errors);
        h.drop_done(wav);
        h.record_error("drop", Some(wav), message);
        let layout = &h.layouts[root];
        if let Some(addr) = layout.parse_drop_dir(wav) {
            write_error(
                h,
                &layout.result_dir(&addr.seq, &addr.shot),
                &drop_name(wav),
                &ErrorReport {
                    message: message.into(),
                    help: help.into(),
                    retry: "fix and drop again",
                    wav: file_name(wav),
                    character: None,
                },
            )
            .await;
        }
    }
}

/// The error file's message and help for a drop without a character.
fn unresolved_report(
    h: &Handle,
    seq: &str,
    shot: &str,
    why: character::Unresolved,
) -> (String, String) {
    let configured: Vec<&str> = h.config.characters.keys().map(String::as_str).collect();
    let configured = configured.join(", ");
    match why {
        character::Unresolved::NamedUnconfigured(c) => (
            format!("the sidecar names the character {c:?}, which the daemon has no config for"),
            format!(
                "Use one of the configured characters ({configured}) in the sidecar's \"character\", \
                 or ask for {c:?} to be added to the daemon's config."
            ),
        ),
        character::Unresolved::PublishedUnconfigured { character: one, .. } => (
            format!(
                "shot {seq}/{shot} has published animation of {one} only, and the daemon has no \
                 config for {one}"
            ),
            format!(
                "Name a configured character ({configured}) in a sidecar <name>.json beside the \
                 WAV, or ask for {one} to be added to the daemon's config."
            ),
        ),
        character::Unresolved::Nothing { .. } => (
            format!(
                "no character to key for: shot {seq}/{shot} has no published character, the \
                 sidecar names none and no default_character is configured"
            ),
            format!(
                "Add a sidecar <name>.json beside the WAV: {{\"format\": \"audio2rig-settings\", \
                 \"version\": 1, \"character\": \"...\"}} with one of: {configured}."
            ),
        ),
        character::Unresolved::Ambiguous { characters, .. } => (
            format!(
                "ambiguous: shot {seq}/{shot} has published animation of {}, so the daemon will \
                 not guess which one speaks",
                characters.join(" and ")
            ),
            format!(
                "Add a sidecar <name>.json beside the WAV naming the character: {{\"format\": \
                 \"audio2rig-settings\", \"version\": 1, \"character\": \"{}\"}}.",
                characters[0]
            ),
        ),
    }
}

struct ReadOk {
    wav_sha256: String,
    settings: Settings,
    settings_sha256: String,
}

enum Read {
    Ok(Box<ReadOk>),
    /// Size or mtime moved while reading.
    Changed,
    BadWav(String),
    BadSettings(String),
    /// Outside the roots, not a regular file, or beyond a limit: refused, with the help text.
    Refused(String, &'static str),
}

const HELP_INSIDE: &str = "The daemon reads only files inside its roots: copy the WAV (and its \
                           .json) itself into in/, not a link to it, and drop it again.";

fn refused(what: &str, e: ConfineError) -> Read {
    let help = match e {
        ConfineError::TooLarge { .. } => {
            "Export a shorter WAV (or ask for the daemon's limits.wav_max_bytes to be raised) \
             and drop it again."
        }
        _ => HELP_INSIDE,
    };
    Read::Refused(format!("the {what} is refused: {e}"), help)
}

fn read_drop(roots: &[PathBuf], limits: &LimitsConfig, wav: &Path, sig: Sig) -> Read {
    let bytes = match confine::read_file(
        roots,
        wav,
        limits.wav_max_bytes,
        "a WAV (limits.wav_max_bytes)",
    ) {
        Ok(b) => b,
        Err(e) if e.is_refusal() => return refused("WAV", e),
        Err(e) => return Read::BadWav(e.to_string()),
    };
    let sidecar = layout::settings_path(wav);
    let side_bytes = if sig.sidecar.is_some() {
        match confine::read_file(roots, &sidecar, MAX_SIDECAR_BYTES, "a settings sidecar") {
            Ok(b) => Some(b),
            Err(e) if e.is_refusal() => return refused("settings sidecar", e),
            Err(_) => return Read::Changed,
        }
    } else {
        None
    };
    if signature(wav) != Some(sig) {
        return Read::Changed;
    }
    if let Err(e) = decode_wav_bytes_within(&bytes, wav, limits.wav_max_seconds) {
        return Read::BadWav(e.to_string());
    }
    let (settings, settings_sha256) = match side_bytes {
        None => (Settings::default(), "none".to_string()),
        Some(b) => match settings::from_slice(&b, &sidecar) {
            Ok(s) => (s, sha256_bytes(&b)),
            Err(e) => return Read::BadSettings(e.to_string()),
        },
    };
    Read::Ok(Box::new(ReadOk {
        wav_sha256: sha256_bytes(&bytes),
        settings,
        settings_sha256,
    }))
}

pub fn drop_name(wav: &Path) -> String {
    wav.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn file_name(wav: &Path) -> String {
    wav.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// `<name>.error.json` (format `audio2rig-error`, version 1).
#[derive(Debug, Serialize)]
pub struct ErrorReport {
    pub message: String,
    /// What the animator can do about it.
    pub help: String,
    /// `automatic` (nothing to do), `fix and drop again`.
    pub retry: &'static str,
    pub wav: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub character: Option<String>,
}

/// The error file of a drop waiting for its character's first model: automatic, unless that
/// character's training keeps failing, which it then says (with when it is tried again).
fn waiting_report(h: &Handle, wav: &Path, character: &str) -> ErrorReport {
    let failure = h.training_failure(character);
    let (message, help) = match failure {
        None => (
            format!("no model for {character} is trained yet, so this WAV cannot be keyed now"),
            "Nothing to do: it is keyed automatically as soon as the first model of this \
             character is active (after its shots are published)."
                .to_string(),
        ),
        Some(why) => (
            format!(
                "no model for {character} yet: its training failed ({why}), so this WAV cannot \
                 be keyed now"
            ),
            "Nothing to do here: the training is tried again at the next publish of this \
             character, at the next start of the daemon and every night; this WAV is keyed as \
             soon as a model is active. If it keeps failing, `audio2rig status` says why."
                .to_string(),
        ),
    };
    ErrorReport {
        message,
        help,
        retry: "automatic",
        wav: file_name(wav),
        character: Some(character.to_string()),
    }
}

/// Rewrites the error files of the drops waiting for `character`'s model (its training failed,
/// or failed no more).
pub async fn refresh_waiting(h: &Handle, character: &str) {
    for (wav, c) in h.waiting_drops() {
        if c != character {
            continue;
        }
        let Some((root, addr)) = h
            .layouts
            .iter()
            .enumerate()
            .find_map(|(i, l)| l.parse_drop_dir(&wav).map(|a| (i, a)))
        else {
            continue;
        };
        let dir = h.layouts[root].result_dir(&addr.seq, &addr.shot);
        write_error(
            h,
            &dir,
            &drop_name(&wav),
            &waiting_report(h, &wav, character),
        )
        .await;
    }
}

/// Whether a drop's result files are all there: the key file, and the `.anim` when asked for.
pub fn results_present(roots: &[PathBuf], result_dir: &Path, name: &str, maya: bool) -> bool {
    let Ok(dir) = Dir::open(roots, result_dir, false) else {
        return false;
    };
    dir.exists(&format!("{name}.keys.json")) && (!maya || dir.exists(&format!("{name}.anim")))
}

fn file_names(name: &str) -> (String, String, String) {
    let file = |p: PathBuf| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let dir = Path::new("");
    (
        file(keys_path(dir, name)),
        file(maya_anim_path(dir, name)),
        file(error_path(dir, name)),
    )
}

/// `<name>.error.json` (format `audio2rig-error`, version 1), written inside the roots; where
/// it cannot be (the out/ folder leads outside them, a full disk) the failure is logged and kept
/// for `status`.
pub async fn write_error(h: &Handle, result_dir: &Path, name: &str, report: &ErrorReport) {
    #[derive(Serialize)]
    struct Envelope<'a> {
        format: &'static str,
        version: u32,
        #[serde(flatten)]
        report: &'a ErrorReport,
        at: String,
    }
    let bytes = match serde_json::to_vec_pretty(&Envelope {
        format: "audio2rig-error",
        version: 1,
        report,
        at: crate::service::state::now_rfc3339(),
    }) {
        Ok(b) => b,
        Err(e) => {
            warn!("cannot encode an error file: {e}");
            return;
        }
    };
    let roots = h.config.roots.clone();
    let dir = result_dir.to_path_buf();
    let (_, _, error_name) = file_names(name);
    let path = error_path(result_dir, name);
    let written = tokio::task::spawn_blocking(move || {
        let dir = Dir::open(&roots, &dir, true).map_err(|e| e.to_string())?;
        dir.write_unit(&[(&error_name, &bytes)], &[])
            .map_err(|e| format!("{}: {e}", path.display()))
    })
    .await
    .unwrap_or_else(|e| Err(e.to_string()));
    if let Err(e) = written {
        h.record_error(
            "drop",
            Some(result_dir),
            format!("cannot write the error file of {name}: {e}"),
        );
    }
}

/// Runs inference jobs: the key file and `.anim` written as one unit, or an error file.
pub struct InferHandler {
    handle: Handle,
}

impl InferHandler {
    pub fn new(handle: Handle) -> Self {
        InferHandler { handle }
    }
}

impl Handler for InferHandler {
    fn handle(
        &self,
        ctx: JobContext,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let handle = self.handle.clone();
        async move {
            let p: InferPayload = ctx.payload()?;
            let p = p
                .localized(&handle.config.paths)
                .map_err(JobError::permanent)?;
            let span = info_span!(
                "job",
                id = %ctx.job.id,
                kind = "infer",
                shot = %format!("{}/{}", p.seq, p.shot),
                character = %p.character,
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
            info!(path = %out.display(), version, channels, keys, ms = started.elapsed().as_millis() as u64, "key file written");
            return Ok(serde_json::json!({
                "keys": out,
                "result_version": version,
                "channels": channels,
                "key_count": keys,
                "model_version": p.model_version,
            }));
        }
        Ok(Done::Skipped(why)) => {
            info!(why, "skipped");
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
                retry: "fix and drop again",
                wav: file_name(&p.wav),
                character: Some(p.character.clone()),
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
    let Some(p) = serde_json::from_value::<InferPayload>(job.payload.clone())
        .ok()
        .and_then(|p| p.localized(&h.config.paths).ok())
    else {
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
            retry: "fix and drop again",
            wav: file_name(&p.wav),
            character: Some(p.character.clone()),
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
    tokio::task::spawn_blocking(move || {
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
/// offset from: the character's newest ingested publish of the drop's shot, else its newest
/// ingested publish of any shot.
struct Reference {
    dir: PathBuf,
    same_shot: bool,
}

async fn reference_publish(h: &Handle, p: &InferPayload) -> Option<Reference> {
    let shots = match h
        .shots
        .list(
            Some(&p.character),
            Some(audio2rig_jobs::ShotStatus::Ingested),
        )
        .await
    {
        Ok(s) => s,
        Err(e) => {
            warn!("cannot list the publishes of {}: {e}", p.character);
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

/// The reference publish's audio start frame and anim (units, curve types); a publish that
/// cannot be read is logged and the key file goes without them.
fn read_reference(reference: &Reference) -> Option<(f64, audio2rig_core::formats::anim::Anim)> {
    let read = || -> audio2rig_core::Result<_> {
        let publish = audio2rig_core::formats::publish::read(&reference.dir.join(PUBLISH_FILE))?;
        let anim = audio2rig_core::formats::anim::read(&reference.dir.join(&publish.anim))?;
        Ok((publish.audio_start_frame, anim))
    };
    read()
        .map_err(|e| {
            warn!(publish = %reference.dir.display(), "cannot read the reference publish: {e}");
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
    // Units and curve types from the character's publishes; the sound offset from the sidecar,
    // else from the shot's publish, else 0.
    let published = reference.and_then(|r| Some((r.same_shot, read_reference(r)?)));
    let shot_start = published
        .as_ref()
        .and_then(|(same_shot, (start, _))| same_shot.then_some(start.round() as i64));
    let start_frame = p.settings.start_frame.or(shot_start).unwrap_or(0);
    let mut keys = engine::infer(
        &loaded.model,
        &InferRequest {
            character,
            audio: &audio,
            settings: &p.settings,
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
    if let Some((_, (_, anim))) = &published {
        keys.describe_from(anim);
    }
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
    let name_of = |path: PathBuf| {
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let here = Path::new("");
    let keys_version = name_of(layout::keys_version_path(here, &p.name, version));
    let anim_version = name_of(layout::maya_anim_version_path(here, &p.name, version));
    let mel_name = name_of(layout::selection_mel_path(here, &p.name));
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
    let newest = dir
        .names()
        .iter()
        .filter_map(|file| {
            let stem = file.strip_suffix(".keys.json")?;
            match layout::split_result_version(stem) {
                Some((n, v)) if n == name => Some(v),
                _ => None,
            }
        })
        .max();
    let version = match newest {
        Some(v) => {
            keys.result_version = Some(v);
            let file = format!("{name}.v{v:03}.keys.json");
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
