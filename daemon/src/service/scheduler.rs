//! Retraining: when a character's data changes, a retrain is scheduled after a quiet period (a new
//! publish within it moves it back, so ten publishes in a row give one retrain). The retrain
//! fine-tunes the active model on all the character's current data (the newest version of each
//! shot); the gate decides whether the candidate becomes active. A cast is one character here: a
//! publish of any member moves the cast's retrain, which trains on every member's shots. The nightly schedule trains every
//! character that had new data since its last full training from scratch.
//!
//! Training jobs are keyed `train:<character>:<data hash>` (`full-<data hash>` for the nightly
//! one), the data hash covering every shot version the training reads, so the same data is never
//! trained twice, and a restart re-derives what is due from the database.

use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

use audio2rig_jobs::{JobState, Shot, ShotStatus, Task, train_key};
use sha2::{Digest, Sha256};
use tokio::sync::broadcast;
use tokio::time::Instant;
use tracing::info;

use crate::service::jobs::train::{Mode, TrainJob, TrainPayload, TrainedOn};
use crate::service::state::{Event, Handle};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::scheduler";

/// The shots a character (or a cast: its members') trains on: ingested, and the newest version
/// of each shot of each member.
pub async fn dataset(h: &Handle, character: &str) -> audio2rig_jobs::Result<Vec<Shot>> {
    let mut shots = Vec::new();
    for name in crate::show::character::publishers(&h.config.characters, character) {
        shots.extend(h.shots.list(Some(name), Some(ShotStatus::Ingested)).await?);
    }
    // Two members may both be published in one shot: the newest is per member.
    let mut newest: BTreeMap<(String, String, String, String), Shot> = BTreeMap::new();
    for s in shots {
        let local = h.config.paths.to_local(std::path::Path::new(&s.path));
        let root = h
            .layouts
            .iter()
            .find(|l| local.starts_with(&l.root))
            .map(|l| l.root.display().to_string())
            .unwrap_or_default();
        let key = (root, s.seq.clone(), s.shot.clone(), s.character.clone());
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
pub(crate) async fn trained_hashes(
    h: &Handle,
    character: &str,
) -> (Option<String>, Option<String>) {
    let models = h.models.list(Some(character)).await.unwrap_or_default();
    let hash = |m: &audio2rig_jobs::ModelInfo| TrainedOn::data_hash_of(&m.manifest);
    let latest = models.last().and_then(hash);
    let full = models
        .iter()
        .rev()
        .find(|m| TrainedOn::mode_of(&m.manifest) == Some(Mode::Full))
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
        info!(target: LOG,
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
    let job = match TrainJob::job(&payload) {
        Ok(job) => job.idempotency_key(key),
        Err(e) => {
            h.record_error(
                "train",
                None,
                format!("{character}: cannot encode the job: {e}"),
            );
            return None;
        }
    };
    match h.queue.enqueue(job).await {
        Ok(e) => {
            if e.created {
                info!(target: LOG, job = %e.id, character, ?mode, shots = shots.len(), "training enqueued");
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
        Ok(_) => info!(target: LOG, job = %id, character, "a training that died runs again"),
        Err(e) => h.record_error("train", None, format!("{character}: cannot retry: {e}")),
    }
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
                info!(target: LOG, "nightly full retraining");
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
