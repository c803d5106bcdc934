//! Ingest jobs: a recorded publish version's payload, and its handler (validation).

use std::path::{Path, PathBuf};

use audio2rig_core::formats::publish;
use audio2rig_jobs::{JobContext, JobError, JobKind, ShotStatus, Task};
use serde::{Deserialize, Serialize};
use tracing::{Instrument, info, info_span};

use crate::service::ingest::NOT_CONFIGURED;
use crate::service::prometheus::inc;
use crate::service::state::{Event, Handle};
use crate::show::layout::PUBLISH_FILE;
use crate::show::takes::{self, Found};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::ingest";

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

/// Runs ingest jobs: validates a recorded publish version.
pub struct IngestJob(pub Handle);

impl Task for IngestJob {
    const KIND: JobKind = JobKind::INGEST;
    type Payload = IngestPayload;

    fn run(
        &self,
        ctx: JobContext,
        p: IngestPayload,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let h = self.0.clone();
        async move {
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
    // A cast's member is validated against the cast's config, and retrains the cast.
    let serving = h.serving(&p.character);
    let model = serving.map(|(m, _)| m.to_string());
    let character = serving.map(|(_, c)| c.clone());
    // The publish as this host mounts it (the watcher that recorded it may mount it elsewhere).
    let dir = h.config.paths.to_local(&p.path);
    let roots = h.config.roots.clone();
    let verdict = super::blocking("validation task", move || {
        validate(&roots, &dir, character.as_ref())
    })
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
            info!(target: LOG, path = %path_str, detail = detail.as_deref().unwrap_or(""), "ingested");
            if let Some(character) = model {
                h.publish(Event::DataChanged { character });
            }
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
    if let Some(problem) = character.manner_problem(take.manner.as_deref()) {
        return Err(problem);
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
