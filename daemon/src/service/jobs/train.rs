//! Training jobs: a character's payload, and its handler (train, save, gate, prune). A cast is
//! one character here: its config names its members, whose shots it trains on
//! ([`crate::service::scheduler::dataset`]), and its gate compares each member
//! (`ValidationMetrics::members`, docs/daemon.md "Learning").

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use audio2rig_core::coverage::{Coverage, coverage};
use audio2rig_core::manner_check::{self, MannerDoubt};
use audio2rig_jobs::{
    GateOutcome, JobContext, JobError, JobKind, ModelBundle, NewModel, Shot, ShotRef, ShotStatus,
    Task, TrainingManifest, ValidationMetrics,
};
use serde::{Deserialize, Serialize};
use tracing::{Instrument, info, info_span, warn};

use crate::service::engine::{self, TrainRequest};
use crate::service::prometheus::inc;
use crate::service::scheduler::{data_hash, dataset, trained_hashes};
use crate::service::state::Handle;
use crate::show::takes::{self, Found};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::scheduler";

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

/// What a model trained by the daemon records in its manifest beside its shots
/// ([`TrainingManifest::other`]; the field names are the stored format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainedOn {
    /// [`crate::service::scheduler::data_hash`] of the shots it was trained on.
    pub data_hash: String,
    /// `incremental` (fine-tuned from the active model) or `full` (from scratch).
    pub mode: Mode,
    /// [`engine::ENGINE`].
    pub engine: String,
    pub training_seconds: f64,
    /// What the data was too little for ([`audio2rig_core::coverage`]): `status` shows the
    /// newest model's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub data_warnings: Vec<String>,
    /// The takes whose curves move like another manner than they trained as
    /// ([`audio2rig_core::manner_check`]): `status` shows the newest model's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub manner_doubts: Vec<MannerDoubt>,
    /// A cast's data member by member (`status` shows a cast by manner's from the newest
    /// model, as the shots' manners are in their publishes, not the database).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub members: BTreeMap<String, MemberData>,
}

/// One member's training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemberData {
    /// Shots with audio.
    pub shots: usize,
    pub audio_minutes: f64,
}

/// What a training's data amounts to: the too-little-data warnings, the manner doubts, and a
/// cast's members' data.
pub struct DataSummary {
    pub warnings: Vec<String>,
    pub doubts: Vec<MannerDoubt>,
    pub members: BTreeMap<String, MemberData>,
}

impl DataSummary {
    fn of(
        character: &audio2rig_core::character::Character,
        takes: &[audio2rig_core::dataset::Take],
    ) -> Self {
        let coverage = coverage(character, takes);
        let members = (character.cast.iter())
            .flat_map(|cast| &cast.members)
            .filter_map(|m| coverage.iter().find(|c| &c.character == m))
            .map(|c| {
                let data = MemberData {
                    shots: c.shots,
                    audio_minutes: c.audio_minutes,
                };
                (c.character.clone(), data)
            })
            .collect();
        DataSummary {
            warnings: coverage.iter().flat_map(Coverage::warnings).collect(),
            doubts: manner_check::doubts_of_takes(character, takes),
            members,
        }
    }
}

impl TrainedOn {
    /// As the manifest's `other` map.
    pub fn to_other(&self) -> Result<BTreeMap<String, serde_json::Value>, serde_json::Error> {
        match serde_json::to_value(self)? {
            serde_json::Value::Object(map) => Ok(map.into_iter().collect()),
            other => Err(serde::ser::Error::custom(format!(
                "not a JSON object: {other}"
            ))),
        }
    }

    /// The data hash a manifest records (none for a model the daemon did not train).
    pub fn data_hash_of(manifest: &TrainingManifest) -> Option<String> {
        manifest
            .other
            .get("data_hash")
            .and_then(|v| String::deserialize(v).ok())
    }

    /// The data warnings a manifest records.
    pub fn data_warnings_of(manifest: &TrainingManifest) -> Vec<String> {
        manifest
            .other
            .get("data_warnings")
            .and_then(|v| Vec::<String>::deserialize(v).ok())
            .unwrap_or_default()
    }

    /// The manner doubts a manifest records.
    pub fn manner_doubts_of(manifest: &TrainingManifest) -> Vec<MannerDoubt> {
        manifest
            .other
            .get("manner_doubts")
            .and_then(|v| Vec::<MannerDoubt>::deserialize(v).ok())
            .unwrap_or_default()
    }

    /// A cast's members' data a manifest records (none for models from before it was).
    pub fn members_of(manifest: &TrainingManifest) -> BTreeMap<String, MemberData> {
        manifest
            .other
            .get("members")
            .and_then(|v| BTreeMap::deserialize(v).ok())
            .unwrap_or_default()
    }

    /// The mode a manifest records.
    pub fn mode_of(manifest: &TrainingManifest) -> Option<Mode> {
        manifest
            .other
            .get("mode")
            .and_then(|v| Mode::deserialize(v).ok())
    }
}

/// The takes of `shots` (where this host mounts them, confined to the roots), the sha256 of each
/// one's publish.json, and the shots that cannot be read, with why.
#[allow(clippy::type_complexity)]
fn load_takes(
    roots: &[std::path::PathBuf],
    paths: &crate::show::paths::PathMap,
    shots: &[Shot],
) -> (
    Vec<audio2rig_core::dataset::Take>,
    Vec<String>,
    Vec<(Shot, String)>,
) {
    let mut takes = Vec::new();
    let mut publish_sha256 = Vec::new();
    let mut failed = Vec::new();
    for s in shots {
        // Recorded by the watcher, read where this (training) host mounts it.
        let dir = paths.to_local(std::path::Path::new(&s.path));
        let marker = dir.join("publish.json");
        let loaded = crate::service::confine::check_inside(roots, &marker)
            .map_err(|e| audio2rig_core::Error::Invalid(e.to_string()))
            .and_then(|()| audio2rig_core::formats::publish::read(&marker))
            .and_then(|publish| {
                crate::service::confine::check_publish(roots, &dir, &publish)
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
    (takes, publish_sha256, failed)
}

/// A training of `character` died: remembered for `status` and the waiting drops' error files.
pub async fn training_failed(h: &Handle, character: &str, message: String) {
    h.record_error("train", None, format!("{character}: {message}"));
    h.set_training_failure(character, message);
    crate::service::drops::refresh_waiting(h, character).await;
}

/// A training job a stopped daemon was running on its last attempt (found at startup).
pub async fn training_died(h: &Handle, job: &audio2rig_jobs::Job) {
    let Some(p) = TrainJob::payload_of(job) else {
        return;
    };
    let message = format!(
        "the daemon stopped {} time(s) while training (killed, or crashed: out of memory, say)",
        job.attempts
    );
    training_failed(h, &p.character, message).await;
}

/// Runs training jobs.
pub struct TrainJob(pub Handle);

impl Task for TrainJob {
    const KIND: JobKind = JobKind::TRAIN;
    type Payload = TrainPayload;

    fn run(
        &self,
        ctx: JobContext,
        p: TrainPayload,
    ) -> impl std::future::Future<Output = Result<serde_json::Value, JobError>> + Send {
        let h = self.0.clone();
        async move {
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
    let parent = parent_model(&h, &p).await;
    let started = std::time::Instant::now();
    let (trained, failed, data) =
        run_training(&h, &ctx, character, &shots, parent.as_ref()).await?;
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
    let skill = trained.skill;
    // A cast's gate compares these member by member; the log says them beside the mean.
    let members = trained.member_skills.clone();
    let version = save(&h, &p, parent.as_ref(), (trained, data), &used, started).await?;
    inc(&h.metrics.trainings);
    let result = promote(&h, &p.character, version, skill).await?;
    if let Err(e) = h
        .models
        .prune(&p.character, h.config.training.keep_versions)
        .await
    {
        warn!(target: LOG, "cannot prune old models: {e}");
    }
    info!(target: LOG,
        version,
        skill,
        members = ?members,
        seconds = started.elapsed().as_secs_f64(),
        shots = used.len(),
        "trained"
    );
    Ok(result)
}

/// The model an incremental training fine-tunes: the active one, if any (a full training, or one
/// whose active model cannot be loaded, starts from scratch).
async fn parent_model(h: &Handle, p: &TrainPayload) -> Option<ModelBundle> {
    match p.mode {
        Mode::Incremental => match h.models.load_active(&p.character).await {
            Ok(b) => Some(b),
            Err(audio2rig_jobs::Error::NoActiveModel { .. }) => None,
            Err(e) => {
                warn!(target: LOG, "cannot load the active model, training from scratch: {e}");
                None
            }
        },
        Mode::Full => None,
    }
}

/// What a training task gives back: the trained model (or why not), the shots whose takes could
/// not be read (and why), and what the data amounts to.
type Training = (
    engine::Result<engine::Trained>,
    Vec<(Shot, String)>,
    DataSummary,
);

/// The takes read and the networks trained off the async workers; stopped at the next check
/// when the job is cancelled (shutdown).
async fn run_training(
    h: &Handle,
    ctx: &JobContext,
    character: audio2rig_core::character::Character,
    shots: &[Shot],
    parent: Option<&ModelBundle>,
) -> Result<Training, JobError> {
    let cancel = Arc::new(AtomicBool::new(false));
    let work = {
        let cancel = cancel.clone();
        let shots = shots.to_vec();
        let parent_bytes = parent.map(|b| b.bytes.clone());
        let effort = h.config.training.effort;
        let steps = h.config.training.steps;
        let device = h.options.device;
        let roots = h.config.roots.clone();
        let paths = h.config.paths.clone();
        super::blocking("training task", move || {
            info!(target: LOG, character = %character.name, shots = shots.len(), "training started");
            let (takes, publish_sha256, failed) = load_takes(&roots, &paths, &shots);
            // Too little data trains anyway (a first model beats none), but says so.
            let data = DataSummary::of(&character, &takes);
            for w in &data.warnings {
                warn!(target: LOG, character = %character.name, "too little data: {w}");
            }
            // The label may be right: it trains as labelled, but the log and status say so.
            for d in &data.doubts {
                warn!(target: LOG, character = %character.name, "manner: {d}");
            }
            let trained = engine::train(&TrainRequest {
                character: &character,
                takes: &takes,
                publish_sha256: &publish_sha256,
                device,
                parent: parent_bytes.as_deref(),
                effort,
                steps,
                cancel: &cancel,
            });
            if let Err(engine::EngineError::Cancelled) = &trained {
                info!(target: LOG, character = %character.name, "training stopped");
            }
            (trained, failed, data)
        })
    };
    tokio::pin!(work);
    tokio::select! {
        r = &mut work => r.map_err(|e| JobError::retryable(format!("training task failed: {e}"))),
        _ = ctx.cancellation().cancelled() => {
            // Shutdown (or the lease was lost): stop the training at its next check (before an
            // epoch) and wait for it, so that no thread is left inside libtorch when the process
            // ends and the worker's slot is not freed while it runs; the daemon's stop bounds the
            // wait by `shutdown_timeout`. The job is handed back and starts over.
            cancel.store(true, Ordering::Relaxed);
            let _ = work.await;
            Err(JobError::retryable("stopped: the daemon is shutting down"))
        }
    }
}

/// Saves the candidate with its metrics and manifest (the shots it learnt from); its version.
async fn save(
    h: &Handle,
    p: &TrainPayload,
    parent: Option<&ModelBundle>,
    (trained, data): (engine::Trained, DataSummary),
    used: &[&Shot],
    started: std::time::Instant,
) -> Result<u32, JobError> {
    let used_owned: Vec<Shot> = used.iter().map(|s| (*s).clone()).collect();
    let other = TrainedOn {
        data_hash: data_hash(&used_owned),
        mode: match p.mode {
            Mode::Incremental if parent.is_some() => Mode::Incremental,
            _ => Mode::Full,
        },
        engine: engine::ENGINE.into(),
        training_seconds: started.elapsed().as_secs_f64(),
        data_warnings: data.warnings,
        manner_doubts: data.doubts,
        members: data.members,
    }
    .to_other()
    .map_err(|e| JobError::permanent(format!("cannot record the training: {e}")))?;
    let info = h
        .models
        .save(NewModel {
            character: p.character.clone(),
            parent_version: parent.map(|b| b.info.version),
            bundle: trained.bundle,
            metrics: ValidationMetrics {
                skill: trained.skill,
                members: trained.member_skills,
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
    Ok(info.version)
}

/// The gate: the candidate becomes the active model, or is rejected; the job's result says which.
async fn promote(
    h: &Handle,
    character: &str,
    version: u32,
    skill: f64,
) -> Result<serde_json::Value, JobError> {
    let outcome = h.models.promote(character, version).await?;
    Ok(match &outcome {
        GateOutcome::Promoted {
            version, reason, ..
        } => {
            inc(&h.metrics.models_promoted);
            h.model_activated(character, *version);
            serde_json::json!({"version": version, "promoted": true, "reason": reason, "skill": skill})
        }
        GateOutcome::Rejected { version, reason } => {
            inc(&h.metrics.models_rejected);
            serde_json::json!({"version": version, "promoted": false, "reason": reason, "skill": skill})
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use audio2rig_core::character::{Cast, Character};
    use audio2rig_core::nets::testing::styled_take;
    use audio2rig_core::synthetic::Style;

    /// A SYNTHETIC cast by manner whose `still` takes hold the mouth's width: a `wide` take
    /// published as `still` is doubted, and the manifest keeps the doubt for `status`.
    #[test]
    fn a_doubted_manner_is_kept_in_the_manifest() {
        let mut c = Character::new("sam", 24.0);
        c.cast = Some(Cast::of_manners(
            vec!["wide".into(), "still".into()],
            "wide",
        ));
        let take = |seed: u64, style: &str, label: &str| {
            let mut t =
                styled_take(seed, 6.0, (24.0, 1001), 0.0, ("sam", &Style::default())).unwrap();
            if style == "still" {
                let wide = t.channels.iter().position(|n| n == "mouth_ctrl.wide");
                let v = &mut t.values[wide.unwrap()];
                let first = v[0];
                v.fill(first);
            }
            t.manner = Some(label.into());
            t
        };
        let mut takes = vec![
            take(1, "wide", "wide"),
            take(2, "wide", "wide"),
            take(3, "still", "still"),
            take(4, "still", "still"),
        ];
        let right = DataSummary::of(&c, &takes);
        assert!(right.doubts.is_empty(), "{:?}", right.doubts);
        takes.push(take(5, "wide", "still"));
        let data = DataSummary::of(&c, &takes);
        assert_eq!(data.doubts.len(), 1, "{:?}", data.doubts);
        let d = &data.doubts[0];
        assert_eq!(
            (d.take.as_str(), d.like.as_str()),
            (takes[4].name.as_str(), "wide")
        );
        assert_eq!(d.channels[0].name, "mouth_ctrl.wide");
        let trained = TrainedOn {
            data_hash: "h".into(),
            mode: Mode::Full,
            engine: engine::ENGINE.into(),
            training_seconds: 1.0,
            data_warnings: data.warnings,
            manner_doubts: data.doubts.clone(),
            members: data.members,
        };
        let manifest = TrainingManifest {
            other: trained.to_other().unwrap(),
            ..Default::default()
        };
        assert_eq!(TrainedOn::manner_doubts_of(&manifest), data.doubts);
        assert_eq!(
            TrainedOn::manner_doubts_of(&TrainingManifest::default()),
            []
        );
    }
}
