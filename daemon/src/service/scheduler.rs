//! Retraining: when a character's data changes, a retrain is scheduled after a quiet period (a new
//! publish within it moves it back, so ten publishes in a row give one retrain). The retrain
//! fine-tunes the active model on all the character's current data (the newest version of each
//! shot); the gate decides whether the candidate becomes active. The nightly schedule trains every
//! character that had new data since its last full training from scratch.
//!
//! Training jobs are keyed `train:<character>:<data hash>` (`full-<data hash>` for the nightly
//! one), the data hash covering every shot version the training reads, so the same data is never
//! trained twice, and a restart re-derives what is due from the database.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use audio2rig_jobs::{
    GateOutcome, Handler, JobContext, JobError, JobKind, JobState, NewJob, NewModel, Shot, ShotRef,
    ShotStatus, TrainingManifest, ValidationMetrics, train_key,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tokio::sync::broadcast;
use tokio::time::Instant;
use tracing::{Instrument, info, info_span, warn};

use crate::service::engine::{self, TrainRequest};
use crate::service::prometheus::inc;
use crate::service::state::{Event, Handle};
use crate::show::takes::{self, Found};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Fine-tune the active model (from scratch when there is none).
    Incremental,
    /// From scratch (nightly).
    Full,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainPayload {
    pub character: String,
    pub mode: Mode,
}

/// The shots a character trains on: ingested, and the newest version of each shot.
pub async fn dataset(h: &Handle, character: &str) -> audio2rig_jobs::Result<Vec<Shot>> {
    let shots = h
        .shots
        .list(Some(character), Some(ShotStatus::Ingested))
        .await?;
    let mut newest: BTreeMap<(String, String, String), Shot> = BTreeMap::new();
    for s in shots {
        let local = h.config.paths.to_local(std::path::Path::new(&s.path));
        let root = h
            .layouts
            .iter()
            .find(|l| local.starts_with(&l.root))
            .map(|l| l.root.display().to_string())
            .unwrap_or_default();
        let key = (root, s.seq.clone(), s.shot.clone());
        match newest.get(&key) {
            Some(old) if old.publish_version >= s.publish_version => {}
            _ => {
                newest.insert(key, s);
            }
        }
    }
    Ok(newest.into_values().collect())
}

/// One hash over the (path, content) of every shot version trained on.
pub fn data_hash(shots: &[Shot]) -> String {
    let mut lines: Vec<String> = shots
        .iter()
        .map(|s| format!("{}\0{}\n", s.path, s.content_sha256))
        .collect();
    lines.sort();
    hex::encode(Sha256::digest(lines.concat().as_bytes()))
}

/// What the character's latest model (any state) and latest full training were trained on.
async fn trained_hashes(h: &Handle, character: &str) -> (Option<String>, Option<String>) {
    let models = h.models.list(Some(character)).await.unwrap_or_default();
    let hash = |m: &audio2rig_jobs::ModelInfo| {
        m.manifest
            .other
            .get("data_hash")
            .and_then(|v| v.as_str())
            .map(String::from)
    };
    let latest = models.last().and_then(hash);
    let full = models
        .iter()
        .rev()
        .find(|m| m.manifest.other.get("mode").and_then(|v| v.as_str()) == Some("full"))
        .and_then(hash);
    (latest, full)
}

/// Enqueues a training of `character` if its data has changed since its latest model.
pub async fn enqueue_training(h: &Handle, character: &str, mode: Mode) -> Option<i64> {
    let shots = match dataset(h, character).await {
        Ok(s) => s,
        Err(e) => {
            h.record_error(
                "train",
                None,
                format!("{character}: cannot list shots: {e}"),
            );
            return None;
        }
    };
    if shots.len() < h.config.training.min_shots {
        info!(
            character,
            shots = shots.len(),
            min_shots = h.config.training.min_shots,
            "not enough shots to train yet"
        );
        return None;
    }
    let hash = data_hash(&shots);
    let (latest, full) = trained_hashes(h, character).await;
    let (done, key) = match mode {
        Mode::Incremental => (
            latest.as_deref() == Some(&hash),
            train_key(character, &hash),
        ),
        Mode::Full => (
            full.as_deref() == Some(&hash),
            train_key(character, &format!("full-{hash}")),
        ),
    };
    if done {
        return None;
    }
    let payload = TrainPayload {
        character: character.to_string(),
        mode,
    };
    let job = NewJob::new(
        JobKind::TRAIN,
        serde_json::to_value(&payload).unwrap_or_default(),
    )
    .idempotency_key(key);
    match h.queue.enqueue(job).await {
        Ok(e) => {
            if e.created {
                info!(job = %e.id, character, ?mode, shots = shots.len(), "training enqueued");
            } else {
                rerun_if_dead(h, e.id, character).await;
            }
            Some(e.id.0)
        }
        Err(e) => {
            h.record_error("train", None, format!("{character}: cannot enqueue: {e}"));
            None
        }
    }
}

/// The training of this data exists already: if it died (crashes or errors used up its
/// attempts), it runs again (at the next publish, the next start and every night, each of which
/// asks for it), with the queue's attempts once more.
async fn rerun_if_dead(h: &Handle, id: audio2rig_jobs::JobId, character: &str) {
    let Ok(job) = h.queue.get(id).await else {
        return;
    };
    if !matches!(job.state, JobState::Dead | JobState::Cancelled) {
        return;
    }
    match h.queue.rerun(id, None).await {
        Ok(_) => info!(job = %id, character, "a training that died runs again"),
        Err(e) => h.record_error("train", None, format!("{character}: cannot retry: {e}")),
    }
}

/// A training of `character` died: remembered for `status` and the waiting drops' error files.
pub async fn training_failed(h: &Handle, character: &str, message: String) {
    h.record_error("train", None, format!("{character}: {message}"));
    h.set_training_failure(character, message);
    crate::service::drops::refresh_waiting(h, character).await;
}

/// A training job a stopped daemon was running on its last attempt (found at startup).
pub async fn training_died(h: &Handle, job: &audio2rig_jobs::Job) {
    let Ok(p) = serde_json::from_value::<TrainPayload>(job.payload.clone()) else {
        return;
    };
    let message = format!(
        "the daemon stopped {} time(s) while training (killed, or crashed: out of memory, say)",
        job.attempts
    );
    training_failed(h, &p.character, message).await;
}

/// The scheduler task.
pub async fn run(h: Handle, mut events: broadcast::Receiver<Event>) {
    let quiet = h.config.training.quiet_period;
    let mut due: HashMap<String, Instant> = HashMap::new();
    // After a restart: whatever changed while the daemon was down.
    for character in h.config.characters.keys() {
        if needs_training(&h, character).await {
            due.insert(character.clone(), Instant::now() + quiet);
        }
    }
    let mut nightly_at = next_nightly(&h);
    let mut retry_at = next_retry(&h);
    loop {
        let next_due = due.values().min().copied();
        let far = Instant::now() + Duration::from_secs(3600);
        tokio::select! {
            _ = h.shutdown.wait() => return,
            event = events.recv() => match event {
                Ok(Event::DataChanged { character }) => {
                    due.insert(character, Instant::now() + quiet);
                }
                Ok(_) => {}
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    for character in h.config.characters.keys() {
                        due.insert(character.clone(), Instant::now() + quiet);
                    }
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
            _ = tokio::time::sleep_until(next_due.unwrap_or(far)), if next_due.is_some() => {
                let now = Instant::now();
                let ready: Vec<String> =
                    due.iter().filter(|(_, t)| **t <= now).map(|(c, _)| c.clone()).collect();
                for character in ready {
                    due.remove(&character);
                    enqueue_training(&h, &character, Mode::Incremental).await;
                }
            }
            _ = tokio::time::sleep_until(nightly_at.unwrap_or(far)), if nightly_at.is_some() => {
                info!("nightly full retraining");
                for character in h.config.characters.keys() {
                    enqueue_training(&h, character, Mode::Full).await;
                    // An incremental training that died is retried too.
                    if needs_training(&h, character).await {
                        enqueue_training(&h, character, Mode::Incremental).await;
                    }
                }
                // Past this minute before computing the next one.
                tokio::time::sleep(Duration::from_secs(61)).await;
                nightly_at = next_nightly(&h);
            }
            _ = tokio::time::sleep_until(retry_at.unwrap_or(far)), if retry_at.is_some() => {
                // Nightly full retrains off: trainings that died are still retried every night.
                for character in h.config.characters.keys() {
                    if needs_training(&h, character).await {
                        enqueue_training(&h, character, Mode::Incremental).await;
                    }
                }
                tokio::time::sleep(Duration::from_secs(61)).await;
                retry_at = next_retry(&h);
            }
        }
    }
}

async fn needs_training(h: &Handle, character: &str) -> bool {
    let Ok(shots) = dataset(h, character).await else {
        return false;
    };
    if shots.len() < h.config.training.min_shots {
        return false;
    }
    let (latest, _) = trained_hashes(h, character).await;
    latest.as_deref() != Some(data_hash(&shots).as_str())
}

/// The next nightly time, in the local offset read at startup.
fn next_nightly(h: &Handle) -> Option<Instant> {
    let (hour, minute) = h.config.training.nightly?;
    at_local(h, hour, minute)
}

/// With the nightly retrain off, the time of the nightly retry of dead trainings.
fn next_retry(h: &Handle) -> Option<Instant> {
    if h.config.training.nightly.is_some() {
        return None;
    }
    let (hour, minute) = h.config.training.retry_dead?;
    at_local(h, hour, minute)
}

fn at_local(h: &Handle, hour: u8, minute: u8) -> Option<Instant> {
    let now = time::OffsetDateTime::now_utc().to_offset(h.options.local_offset);
    Some(Instant::now() + until(now, hour, minute)?)
}

/// How long from `now` to the next `hour:minute` of its offset (tomorrow's if today's has passed).
fn until(now: time::OffsetDateTime, hour: u8, minute: u8) -> Option<Duration> {
    let today = now.replace_time(time::Time::from_hms(hour, minute, 0).ok()?);
    let at = if today > now {
        today
    } else {
        today + time::Duration::days(1)
    };
    Some(Duration::from_millis(
        (at - now).whole_milliseconds().max(0) as u64,
    ))
}

/// Runs training jobs.
pub struct TrainHandler {
    handle: Handle,
}

impl TrainHandler {
    pub fn new(handle: Handle) -> Self {
        TrainHandler { handle }
    }
}

impl Handler for TrainHandler {
    fn handle(
        &self,
        ctx: JobContext,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let h = self.handle.clone();
        async move {
            let p: TrainPayload = ctx.payload()?;
            let span = info_span!(
                "job",
                id = %ctx.job.id,
                kind = "train",
                shot = "",
                character = %p.character,
                mode = ?p.mode,
            );
            let last_attempt = ctx.attempt() >= ctx.job.max_attempts;
            let cancelled = ctx.cancellation().clone();
            let character = p.character.clone();
            let result = train(h.clone(), ctx, p).instrument(span).await;
            match &result {
                Err(e) if (!e.retryable || last_attempt) && !cancelled.is_cancelled() => {
                    training_failed(&h, &character, e.message.clone()).await;
                }
                Ok(_) => {
                    h.clear_training_failure(&character);
                }
                Err(_) => {}
            }
            result
        }
    }
}

async fn train(h: Handle, ctx: JobContext, p: TrainPayload) -> Result<serde_json::Value, JobError> {
    let Some(character) = h.character(&p.character).cloned() else {
        return Err(JobError::permanent(format!(
            "the character {} is not configured",
            p.character
        )));
    };
    let shots = dataset(&h, &p.character).await?;
    if shots.len() < h.config.training.min_shots {
        return Ok(serde_json::json!({"skipped": "not enough shots"}));
    }
    let hash = data_hash(&shots);
    let (latest, _) = trained_hashes(&h, &p.character).await;
    if p.mode == Mode::Incremental && latest.as_deref() == Some(&hash) {
        return Ok(serde_json::json!({"skipped": "a model of this data exists"}));
    }
    let parent = match p.mode {
        Mode::Incremental => match h.models.load_active(&p.character).await {
            Ok(b) => Some(b),
            Err(audio2rig_jobs::Error::NoActiveModel { .. }) => None,
            Err(e) => {
                warn!("cannot load the active model, training from scratch: {e}");
                None
            }
        },
        Mode::Full => None,
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let started = std::time::Instant::now();
    let work = {
        let cancel = cancel.clone();
        let shots = shots.clone();
        let character = character.clone();
        let parent_bytes = parent.as_ref().map(|b| b.bytes.clone());
        let effort = h.config.training.effort.clone();
        let steps = h.config.training.steps;
        let device = h.options.device;
        let roots = h.config.roots.clone();
        let paths = h.config.paths.clone();
        tokio::task::spawn_blocking(move || {
            let mut takes = Vec::new();
            let mut publish_sha256 = Vec::new();
            let mut failed = Vec::new();
            for s in &shots {
                // Recorded by the watcher, read where this (training) host mounts it.
                let dir = paths.to_local(std::path::Path::new(&s.path));
                let marker = dir.join("publish.json");
                let loaded = crate::service::confine::check_inside(&roots, &marker)
                    .map_err(|e| audio2rig_core::Error::Invalid(e.to_string()))
                    .and_then(|()| audio2rig_core::formats::publish::read(&marker))
                    .and_then(|publish| {
                        crate::service::confine::check_publish(&roots, &dir, &publish)
                            .map_err(|e| audio2rig_core::Error::Invalid(e.to_string()))?;
                        takes::load(&Found { dir, publish })
                    })
                    .and_then(|t| Ok((t, audio2rig_core::formats::sha256_file(&marker)?)));
                match loaded {
                    Ok((t, sha)) => {
                        takes.push(t);
                        publish_sha256.push(sha);
                    }
                    Err(e) => failed.push((s.clone(), e.to_string())),
                }
            }
            let trained = engine::train(&TrainRequest {
                character: &character,
                takes: &takes,
                publish_sha256: &publish_sha256,
                device,
                parent: parent_bytes.as_deref(),
                effort: &effort,
                steps,
                cancel: &cancel,
            });
            (trained, failed)
        })
    };
    let (trained, failed) = tokio::select! {
        r = work => r.map_err(|e| JobError::retryable(format!("training task failed: {e}")))?,
        _ = ctx.cancellation().cancelled() => {
            // Shutdown (or the job was cancelled): stop the training at its next check and hand
            // the job back; it starts over at the next start.
            cancel.store(true, Ordering::Relaxed);
            return Err(JobError::retryable("stopped: the daemon is shutting down"));
        }
    };
    for (shot, reason) in &failed {
        let _ = h
            .shots
            .set_status(shot.id, ShotStatus::Invalid, Some(reason))
            .await;
        h.record_error(
            "train",
            Some(std::path::Path::new(&shot.path)),
            reason.clone(),
        );
    }
    let trained = trained.map_err(|e| match e {
        engine::EngineError::Invalid(m) => JobError::permanent(m),
        other => JobError::retryable(other.to_string()),
    })?;
    let used: Vec<&Shot> = shots
        .iter()
        .filter(|s| !failed.iter().any(|(f, _)| f.id == s.id))
        .collect();
    let used_owned: Vec<Shot> = used.iter().map(|s| (*s).clone()).collect();
    let mut other = BTreeMap::new();
    other.insert("data_hash".into(), data_hash(&used_owned).into());
    other.insert(
        "mode".into(),
        match p.mode {
            Mode::Incremental if parent.is_some() => "incremental",
            _ => "full",
        }
        .into(),
    );
    other.insert("engine".into(), engine::ENGINE.into());
    other.insert(
        "training_seconds".into(),
        started.elapsed().as_secs_f64().into(),
    );
    let info = h
        .models
        .save(NewModel {
            character: p.character.clone(),
            parent_version: parent.as_ref().map(|b| b.info.version),
            bundle: trained.bundle,
            metrics: ValidationMetrics {
                skill: trained.skill,
                other: trained.metrics,
            },
            manifest: TrainingManifest {
                shots: used
                    .iter()
                    .map(|s| ShotRef {
                        path: s.path.clone(),
                        content_sha256: s.content_sha256.clone(),
                    })
                    .collect(),
                other,
            },
        })
        .await?;
    inc(&h.metrics.trainings);
    let outcome = h.models.promote(&p.character, info.version).await?;
    let result = match &outcome {
        GateOutcome::Promoted {
            version, reason, ..
        } => {
            inc(&h.metrics.models_promoted);
            h.model_activated(&p.character, *version);
            serde_json::json!({"version": version, "promoted": true, "reason": reason, "skill": trained.skill})
        }
        GateOutcome::Rejected { version, reason } => {
            inc(&h.metrics.models_rejected);
            serde_json::json!({"version": version, "promoted": false, "reason": reason, "skill": trained.skill})
        }
    };
    if let Err(e) = h
        .models
        .prune(&p.character, h.config.training.keep_versions)
        .await
    {
        warn!("cannot prune old models: {e}");
    }
    info!(
        version = info.version,
        skill = trained.skill,
        seconds = started.elapsed().as_secs_f64(),
        shots = used.len(),
        "trained"
    );
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nightly_time_is_today_or_tomorrow() {
        let at = |h, m| {
            time::OffsetDateTime::UNIX_EPOCH
                .replace_time(time::Time::from_hms(h, m, 0).unwrap())
                .to_offset(time::UtcOffset::from_hms(2, 0, 0).unwrap())
        };
        // 01:00 UTC is 03:00 at +02:00: 02:30 local is 23.5 h away, 03:30 half an hour.
        let now = at(1, 0);
        assert_eq!(
            until(now, 2, 30),
            Some(Duration::from_secs(23 * 3600 + 1800))
        );
        assert_eq!(until(now, 3, 30), Some(Duration::from_secs(1800)));
        assert_eq!(until(now, 3, 0), Some(Duration::from_secs(24 * 3600)));
    }

    #[test]
    fn the_data_hash_ignores_order_and_sees_content() {
        let shot = |path: &str, sha: &str| Shot {
            id: 1,
            path: path.into(),
            character: "sam".into(),
            seq: "sq".into(),
            shot: "sh".into(),
            publish_version: 1,
            files: Default::default(),
            content_sha256: sha.into(),
            status: ShotStatus::Ingested,
            status_detail: None,
            first_seen_at: time::OffsetDateTime::UNIX_EPOCH,
            updated_at: time::OffsetDateTime::UNIX_EPOCH,
        };
        let a = [shot("/a", "1"), shot("/b", "2")];
        let b = [shot("/b", "2"), shot("/a", "1")];
        assert_eq!(data_hash(&a), data_hash(&b));
        assert_ne!(
            data_hash(&a),
            data_hash(&[shot("/a", "1"), shot("/b", "3")])
        );
    }
}
