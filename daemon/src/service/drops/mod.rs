//! Drops: a WAV in a shot's `audio2rig/in/` (with an optional `<name>.json` settings sidecar)
//! becomes an inference job, and the job's result a key file in `audio2rig/out/`.
//!
//! - A drop counts once its size and mtime (and its sidecar's) have held still for the settle time
//!   and the WAV parses; a WAV that still does not parse after twice the settle time is corrupt
//!   and gets an error file. A file that changes while it is read waits another settle time.
//! - The character: the sidecar's `character`, else the shot's only published (configured)
//!   character, else `default_character`; two candidates are an error file, never a guess. A
//!   cast's member is keyed by the cast's model, told which member speaks
//!   ([`crate::show::character`]).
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

use audio2rig_core::formats::settings::Settings;
use audio2rig_jobs::{JobFilter, JobKind, JobState, Task, infer_key};
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, mpsc};
use tracing::{debug, info};

use crate::service::jobs::infer::{InferJob, InferPayload};
use crate::service::prometheus::inc;
use crate::service::state::{Event, Handle};

pub use crate::service::watch::Activity;

mod errors;
mod read;

use crate::show::character;
use crate::show::layout;
pub(crate) use errors::file_names;
pub use errors::{ErrorReport, Retry, refresh_waiting, results_present, write_error};
use errors::{unresolved_report, waiting_report};
use read::read_drop;
pub(crate) use read::{HELP_INSIDE, Read, ReadOk};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::drops";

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
        info!(target: LOG, drops = known.len(), "drops already in the queue");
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
        info!(target: LOG,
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
        let resolved = match self.resolve_character(root, &addr.seq, &addr.shot, &read.settings) {
            Ok(r) => r,
            Err((message, help)) => {
                self.fail(root, wav, &message, &help).await;
                return;
            }
        };
        // The model is the character's, or its cast's (keyed with the member as the condition).
        let member = resolved.member().map(str::to_string);
        let character = resolved.model;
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
            info!(target: LOG, wav = %wav.display(), %character, "drop waits for the first model");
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
            member,
            model_version: active.version,
            wav_sha256: read.wav_sha256,
            settings_sha256: read.settings_sha256,
            settings: read.settings,
            sig,
        };
        let job = match InferJob::job(&payload) {
            Ok(job) => job.idempotency_key(key),
            Err(e) => {
                h.record_error("drop", Some(wav), format!("cannot encode the job: {e}"));
                return;
            }
        };
        match h.queue.enqueue(job).await {
            Ok(e) if e.created => {
                inc(&h.metrics.drops_enqueued);
                info!(target: LOG, job = %e.id, wav = %wav.display(), character = %payload.character, member = payload.member.as_deref().unwrap_or(""), model = payload.model_version, "drop enqueued");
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
    ) -> Result<character::Resolved, (String, String)> {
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
        .map_err(|why| unresolved_report(&h.config.characters, seq, shot, why))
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
            debug!(target: LOG, job = %id, wav = %wav.display(), "this WAV and settings were already keyed with this model");
            h.drop_done(wav);
            return;
        }
        match h.queue.rerun(id, None).await {
            Ok(_) => {
                inc(&h.metrics.drops_enqueued);
                info!(target: LOG, job = %id, wav = %wav.display(), was = %job.state.as_str(), "drop keyed again");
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
                    retry: Retry::FixAndDropAgain,
                    wav: file_name(wav),
                    character: None,
                },
            )
            .await;
        }
    }
}

pub fn drop_name(wav: &Path) -> String {
    wav.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

pub(crate) fn file_name(wav: &Path) -> String {
    wav.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}
