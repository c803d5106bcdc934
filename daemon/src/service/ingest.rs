//! Publishes: a version folder counts once its `publish.json` exists and its files match their
//! sha256 (a folder copied in file by file may show publish.json before the rest: it is checked
//! again until it matches). A counted version is recorded in the database (which supersedes the
//! older versions of the shot) and validated by an ingest job: the frame range against the audio,
//! NaNs, and the channels against the character's config. A valid version tells the scheduler
//! that the character's data changed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use audio2rig_core::formats::publish;
use audio2rig_jobs::{
    Handler, JobContext, JobError, JobKind, NewJob, NewShot, ShotChange, ShotStatus, content_sha256,
};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot};
use tracing::{Instrument, debug, info, info_span};

use crate::service::prometheus::inc;
use crate::service::state::{Event, Handle};
use crate::show::layout::PUBLISH_FILE;
use crate::show::takes::{self, Found};

/// What the router tells the publish intake.
#[derive(Debug)]
pub enum PublishMsg {
    Seen(usize, PathBuf),
    /// A full scan's version folders; the sender is told when they are all recorded.
    Scan(Vec<(usize, PathBuf)>, Option<oneshot::Sender<()>>),
}

/// An ingest job's payload.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IngestPayload {
    pub path: PathBuf,
    pub character: String,
    pub seq: String,
    pub shot: String,
    pub publish_version: u32,
    pub content_sha256: String,
}

struct Waiting {
    root: usize,
    since: Instant,
    reason: String,
}

/// The publish intake. One task owns it.
pub struct Publishes {
    handle: Handle,
    /// Version folder -> the content hash recorded.
    known: HashMap<PathBuf, String>,
    /// Folders whose files do not match yet.
    waiting: HashMap<PathBuf, Waiting>,
}

/// The reason an unconfigured character's publish is invalid (such shots are validated again
/// once the character is configured).
const NOT_CONFIGURED: &str = "is not in the daemon's config [characters]";

/// How long a publish whose files do not match its publish.json is re-checked before it is
/// recorded as invalid.
const MISMATCH_PATIENCE: Duration = Duration::from_secs(600);

impl Publishes {
    pub async fn new(handle: Handle) -> anyhow::Result<Publishes> {
        let shots = handle.shots.list(None, None).await?;
        let mut known = HashMap::new();
        for shot in shots {
            let path = PathBuf::from(&shot.path);
            // Every complete publish says who is animated in the shot, valid or not.
            if let Some(root) = handle
                .layouts
                .iter()
                .position(|l| path.starts_with(&l.root))
            {
                handle.add_shot_character(root, &shot.seq, &shot.shot, &shot.character);
            }
            let revalidate = shot.status == ShotStatus::Invalid
                && shot
                    .status_detail
                    .as_deref()
                    .is_some_and(|d| d.contains(NOT_CONFIGURED))
                && handle.character(&shot.character).is_some();
            if shot.status != ShotStatus::Seen && !revalidate {
                known.insert(path, shot.content_sha256);
            }
        }
        Ok(Publishes {
            handle,
            known,
            waiting: HashMap::new(),
        })
    }

    pub async fn run(mut self, mut rx: mpsc::UnboundedReceiver<PublishMsg>) {
        let h = self.handle.clone();
        let mut retry = tokio::time::interval(h.config.settle.max(Duration::from_millis(200)));
        retry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = h.shutdown.wait() => return,
                msg = rx.recv() => match msg {
                    None => return,
                    Some(PublishMsg::Seen(root, dir)) => self.seen(root, dir).await,
                    Some(PublishMsg::Scan(dirs, done)) => {
                        for (root, dir) in dirs {
                            self.seen(root, dir).await;
                        }
                        if let Some(done) = done {
                            let _ = done.send(());
                        }
                    }
                },
                _ = retry.tick(), if !self.waiting.is_empty() => {
                    let dirs: Vec<(usize, PathBuf)> =
                        self.waiting.iter().map(|(d, w)| (w.root, d.clone())).collect();
                    for (root, dir) in dirs {
                        self.seen(root, dir).await;
                    }
                }
            }
        }
    }

    async fn seen(&mut self, root: usize, dir: PathBuf) {
        let h = self.handle.clone();
        let layout = &h.layouts[root];
        let Some(addr) = layout.parse_publish_dir(&dir) else {
            return;
        };
        let marker = dir.join(PUBLISH_FILE);
        if !marker.is_file() {
            // Not complete yet (publish.json is written last), or removed.
            self.waiting.remove(&dir);
            return;
        }
        let p = match publish::read(&marker) {
            Ok(p) => p,
            Err(e) => {
                self.wait_or_give_up(root, &dir, &addr, format!("{e}"))
                    .await;
                return;
            }
        };
        let hash = content_sha256(&p.files);
        if self.known.get(&dir) == Some(&hash) {
            self.waiting.remove(&dir);
            return;
        }
        if (
            p.character.as_str(),
            p.seq.as_str(),
            p.shot.as_str(),
            p.publish_version,
        ) != (
            addr.character.as_str(),
            addr.seq.as_str(),
            addr.shot.as_str(),
            addr.version,
        ) {
            let reason = format!(
                "publish.json says {}/{}/{} v{:03} but the folder is {}/{}/{} v{:03}",
                p.seq,
                p.shot,
                p.character,
                p.publish_version,
                addr.seq,
                addr.shot,
                addr.character,
                addr.version
            );
            self.record_invalid(&dir, &addr, &p.files, reason).await;
            return;
        }
        let check_dir = dir.clone();
        let check = p.clone();
        let roots = h.config.roots.clone();
        let verified = tokio::task::spawn_blocking(move || {
            crate::service::confine::check_publish(&roots, &check_dir, &check)
                .map_err(|e| (true, e.to_string()))?;
            check
                .verify_files(&check_dir)
                .map_err(|e| (false, e.to_string()))
        })
        .await
        .map_err(|e| (false, e.to_string()))
        .and_then(|r| r);
        match verified {
            Ok(()) => {}
            Err((true, reason)) => {
                // A file that links out of the roots is never read: invalid at once.
                self.waiting.remove(&dir);
                self.record_invalid(&dir, &addr, &p.files, reason).await;
                return;
            }
            Err((false, reason)) => {
                self.wait_or_give_up(root, &dir, &addr, reason).await;
                return;
            }
        }
        self.waiting.remove(&dir);
        let new = NewShot {
            path: dir.display().to_string(),
            character: p.character.clone(),
            seq: p.seq.clone(),
            shot: p.shot.clone(),
            publish_version: p.publish_version,
            files: p.files.clone(),
        };
        let (shot, change) = match h.shots.record(&new).await {
            Ok(r) => r,
            Err(e) => {
                h.record_error("publish", Some(&dir), format!("cannot record: {e}"));
                return;
            }
        };
        h.add_shot_character(root, &p.seq, &p.shot, &p.character);
        self.known.insert(dir.clone(), hash.clone());
        if change != ShotChange::Unchanged {
            inc(&h.metrics.publishes_recorded);
            info!(dir = %dir.display(), ?change, status = %shot.status.as_str(), "publish recorded");
        }
        if shot.status == ShotStatus::Superseded {
            // An older version arriving after a newer one: recorded, never trained on.
            return;
        }
        let revalidate = shot.status == ShotStatus::Invalid
            && change == ShotChange::Unchanged
            && shot
                .status_detail
                .as_deref()
                .is_some_and(|d| d.contains(NOT_CONFIGURED))
            && h.character(&shot.character).is_some();
        if revalidate {
            // The character has been added to the config since: validate it again.
            if let Err(e) = h.shots.set_status(shot.id, ShotStatus::Seen, None).await {
                h.record_error("publish", Some(&dir), format!("cannot record: {e}"));
                return;
            }
        } else if shot.status != ShotStatus::Seen {
            return;
        }
        let payload = IngestPayload {
            path: dir.clone(),
            character: p.character,
            seq: p.seq,
            shot: p.shot,
            publish_version: p.publish_version,
            content_sha256: hash.clone(),
        };
        let job = NewJob::new(
            JobKind::INGEST,
            serde_json::to_value(&payload).unwrap_or_default(),
        )
        .idempotency_key(format!(
            "ingest:{}:{hash}{}",
            dir.display(),
            if revalidate { ":configured" } else { "" }
        ));
        match h.queue.enqueue(job).await {
            Ok(e) if e.created => debug!(job = %e.id, dir = %dir.display(), "ingest enqueued"),
            Ok(_) => {}
            Err(e) => {
                self.known.remove(&dir);
                h.record_error("publish", Some(&dir), format!("cannot enqueue: {e}"));
            }
        }
    }

    async fn wait_or_give_up(
        &mut self,
        root: usize,
        dir: &Path,
        addr: &crate::show::layout::PublishAddress,
        reason: String,
    ) {
        let now = Instant::now();
        let w = self.waiting.entry(dir.to_path_buf()).or_insert(Waiting {
            root,
            since: now,
            reason: String::new(),
        });
        if w.reason != reason {
            debug!(dir = %dir.display(), %reason, "publish not complete yet");
            w.reason = reason.clone();
        }
        if now.duration_since(w.since) >= MISMATCH_PATIENCE {
            self.waiting.remove(dir);
            let files = publish::read(&dir.join(PUBLISH_FILE))
                .map(|p| p.files)
                .unwrap_or_default();
            self.record_invalid(dir, addr, &files, reason).await;
        }
    }

    async fn record_invalid(
        &mut self,
        dir: &Path,
        addr: &crate::show::layout::PublishAddress,
        files: &std::collections::BTreeMap<String, String>,
        reason: String,
    ) {
        let h = &self.handle;
        let hash = content_sha256(files);
        if self.known.get(dir) == Some(&hash) {
            return;
        }
        let new = NewShot {
            path: dir.display().to_string(),
            character: addr.character.clone(),
            seq: addr.seq.clone(),
            shot: addr.shot.clone(),
            publish_version: addr.version,
            files: files.clone(),
        };
        match h.shots.record(&new).await {
            Ok((shot, _)) => {
                let _ = h
                    .shots
                    .set_status(shot.id, ShotStatus::Invalid, Some(&reason))
                    .await;
                inc(&h.metrics.shots_invalid);
                self.known.insert(dir.to_path_buf(), hash);
            }
            Err(e) => h.record_error("publish", Some(dir), format!("cannot record: {e}")),
        }
        h.record_error("publish", Some(dir), reason);
    }
}

/// Runs ingest jobs: validates a recorded publish version.
pub struct IngestHandler {
    handle: Handle,
}

impl IngestHandler {
    pub fn new(handle: Handle) -> Self {
        IngestHandler { handle }
    }
}

impl Handler for IngestHandler {
    fn handle(
        &self,
        ctx: JobContext,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let h = self.handle.clone();
        async move {
            let p: IngestPayload = ctx.payload()?;
            let span = info_span!(
                "job",
                id = %ctx.job.id,
                kind = "ingest",
                shot = %format!("{}/{}", p.seq, p.shot),
                character = %p.character,
                version = p.publish_version,
            );
            ingest(h, p).instrument(span).await
        }
    }
}

async fn ingest(h: Handle, p: IngestPayload) -> Result<serde_json::Value, JobError> {
    let path_str = p.path.display().to_string();
    let Some(shot) = h.shots.by_path(&path_str).await? else {
        return Ok(serde_json::json!({"skipped": "no longer recorded"}));
    };
    if shot.content_sha256 != p.content_sha256 || shot.status != ShotStatus::Seen {
        return Ok(serde_json::json!({"skipped": format!("now {}", shot.status.as_str())}));
    }
    let character = h.character(&p.character).cloned();
    // The publish as this host mounts it (the watcher that recorded it may mount it elsewhere).
    let dir = h.config.paths.to_local(&p.path);
    let roots = h.config.roots.clone();
    let verdict = tokio::task::spawn_blocking(move || validate(&roots, &dir, character.as_ref()))
        .await
        .map_err(|e| JobError::retryable(format!("validation task failed: {e}")))?;
    // A newer version may have arrived meanwhile: do not resurrect a superseded one.
    let current = h.shots.by_path(&path_str).await?;
    if current
        .as_ref()
        .is_some_and(|s| s.status != ShotStatus::Seen)
    {
        return Ok(serde_json::json!({"skipped": "superseded while validating"}));
    }
    match verdict {
        Ok(detail) => {
            h.shots
                .set_status(shot.id, ShotStatus::Ingested, detail.as_deref())
                .await?;
            inc(&h.metrics.shots_ingested);
            info!(path = %path_str, detail = detail.as_deref().unwrap_or(""), "ingested");
            h.publish(Event::DataChanged {
                character: p.character.clone(),
            });
            Ok(serde_json::json!({"status": "ingested", "detail": detail}))
        }
        Err(reason) => {
            h.shots
                .set_status(shot.id, ShotStatus::Invalid, Some(&reason))
                .await?;
            inc(&h.metrics.shots_invalid);
            h.record_error("publish", Some(&p.path), reason.clone());
            Ok(serde_json::json!({"status": "invalid", "reason": reason}))
        }
    }
}

/// Ok(a note, if any) or Err(why the version cannot be trained on).
fn validate(
    roots: &[PathBuf],
    dir: &Path,
    character: Option<&audio2rig_core::character::Character>,
) -> Result<Option<String>, String> {
    let marker = dir.join(PUBLISH_FILE);
    crate::service::confine::check_inside(roots, &marker).map_err(|e| e.to_string())?;
    let p = publish::read(&marker).map_err(|e| e.to_string())?;
    crate::service::confine::check_publish(roots, dir, &p).map_err(|e| e.to_string())?;
    let Some(character) = character else {
        return Err(format!(
            "the character {:?} {NOT_CONFIGURED}; its shots are not trained on",
            p.character
        ));
    };
    // Hashes, the anim (NaNs, ranges), the audio, and the frame range against the audio.
    let take = takes::load(&Found {
        dir: dir.to_path_buf(),
        publish: p,
    })
    .map_err(|e| e.to_string())?;
    let (matched, unmatched): (Vec<&String>, Vec<&String>) = take
        .channels
        .iter()
        .partition(|c| character.part_of(c).is_some());
    if matched.is_empty() {
        return Err(format!(
            "none of its {} channels belongs to a face part of {} (parts: {}); check the channel \
             names or the character's part patterns",
            take.channels.len(),
            character.name,
            character
                .parts
                .iter()
                .map(|p| p.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    if take.frame_count() == 0 {
        return Err("the animation has no frames".into());
    }
    let mut notes = Vec::new();
    if take.audio.is_empty() {
        notes.push("no audio: trains the pose model only".to_string());
    }
    if (take.fps - character.fps).abs() > 1e-6 {
        // A character's networks run at one frame rate: a mix of rates cannot be trained.
        return Err(format!(
            "animated at {} fps, but the character's config says {} fps; publish it at {} fps \
             or change the character's fps",
            take.fps, character.fps, character.fps
        ));
    }
    if !unmatched.is_empty() {
        notes.push(format!(
            "{} channel(s) in no face part, not learned: {}",
            unmatched.len(),
            unmatched
                .iter()
                .take(8)
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    Ok((!notes.is_empty()).then(|| notes.join("; ")))
}
