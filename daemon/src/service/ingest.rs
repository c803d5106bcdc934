//! Publishes: a version folder counts once its `publish.json` exists and its files match their
//! sha256 (a folder copied in file by file may show publish.json before the rest: it is checked
//! again until it matches). A counted version is recorded in the database (which supersedes the
//! older versions of the shot) and validated by an ingest job: the frame range against the audio,
//! NaNs, and the channels against the character's config (a cast's member: the cast's). A valid
//! version tells the scheduler that the data of the character (or of its cast) changed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use audio2rig_core::formats::publish;
use audio2rig_jobs::{NewShot, ShotChange, ShotStatus, Task, content_sha256};
use tokio::sync::{mpsc, oneshot};
use tracing::{debug, info};

use crate::service::jobs::ingest::{IngestJob, IngestPayload};
use crate::service::prometheus::inc;
use crate::service::state::Handle;
use crate::show::layout::{PUBLISH_FILE, PublishAddress};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::ingest";

/// What the router tells the publish intake.
#[derive(Debug)]
pub enum PublishMsg {
    Seen(usize, PathBuf),
    /// A full scan's version folders; the sender is told when they are all recorded.
    Scan(Vec<(usize, PathBuf)>, Option<oneshot::Sender<()>>),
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
pub(crate) const NOT_CONFIGURED: &str = "is not in the daemon's config [characters]";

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
                && handle.serving(&shot.character).is_some();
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
        if let Some(reason) = mismatch(&p, &addr) {
            self.record_invalid(&dir, &addr, &p.files, reason).await;
            return;
        }
        match verify(h.config.roots.clone(), &dir, &p).await {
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
        self.record(root, dir, p, hash).await;
    }

    /// Records a complete version folder, and validates it (an ingest job) when it is new, or
    /// invalid only for want of a character config that has been added since.
    async fn record(&mut self, root: usize, dir: PathBuf, p: publish::Publish, hash: String) {
        let h = self.handle.clone();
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
            info!(target: LOG, dir = %dir.display(), ?change, status = %shot.status.as_str(), "publish recorded");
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
            && h.serving(&shot.character).is_some();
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
        self.enqueue(&dir, &payload, &hash, revalidate).await;
    }

    async fn enqueue(&mut self, dir: &Path, payload: &IngestPayload, hash: &str, revalidate: bool) {
        let h = &self.handle;
        let job = match IngestJob::job(payload) {
            Ok(job) => job,
            Err(e) => {
                h.record_error("publish", Some(dir), format!("cannot encode the job: {e}"));
                return;
            }
        };
        let job = job.idempotency_key(format!(
            "ingest:{}:{hash}{}",
            dir.display(),
            if revalidate { ":configured" } else { "" }
        ));
        match h.queue.enqueue(job).await {
            Ok(e) if e.created => {
                debug!(target: LOG, job = %e.id, dir = %dir.display(), "ingest enqueued")
            }
            Ok(_) => {}
            Err(e) => {
                self.known.remove(dir);
                h.record_error("publish", Some(dir), format!("cannot enqueue: {e}"));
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
            debug!(target: LOG, dir = %dir.display(), %reason, "publish not complete yet");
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

/// Why a publish.json does not match the folder it is in (character, seq, shot, version), if it
/// does not.
fn mismatch(p: &publish::Publish, addr: &PublishAddress) -> Option<String> {
    let said = (
        p.character.as_str(),
        p.seq.as_str(),
        p.shot.as_str(),
        p.publish_version,
    );
    let folder = (
        addr.character.as_str(),
        addr.seq.as_str(),
        addr.shot.as_str(),
        addr.version,
    );
    (said != folder).then(|| {
        format!(
            "publish.json says {}/{}/{} v{:03} but the folder is {}/{}/{} v{:03}",
            p.seq,
            p.shot,
            p.character,
            p.publish_version,
            addr.seq,
            addr.shot,
            addr.character,
            addr.version
        )
    })
}

/// The folder's files, off the async workers: inside the roots (else `(true, why)`: invalid at
/// once) and matching their sha256 (else `(false, why)`: maybe still being copied).
async fn verify(
    roots: Vec<PathBuf>,
    dir: &Path,
    p: &publish::Publish,
) -> Result<(), (bool, String)> {
    let check_dir = dir.to_path_buf();
    let check = p.clone();
    tokio::task::spawn_blocking(move || {
        crate::service::confine::check_publish(&roots, &check_dir, &check)
            .map_err(|e| (true, e.to_string()))?;
        check
            .verify_files(&check_dir)
            .map_err(|e| (false, e.to_string()))
    })
    .await
    .map_err(|e| (false, e.to_string()))
    .and_then(|r| r)
}
