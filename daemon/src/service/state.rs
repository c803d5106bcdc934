//! The state every component of the daemon shares, and the cheap cloneable [`Handle`] to it:
//! components ask the handle (its methods), never its locks.

use std::collections::{BTreeSet, HashMap, VecDeque};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime};

use audio2rig_jobs::{Db, Hosts, ModelStore, Queue, Shots};
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;
use tracing::warn;

use crate::service::config::Config;
use crate::service::engine;
use crate::service::prometheus::Metrics;
use crate::service::shutdown::Shutdown;
use crate::show::layout::Layout;

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::daemon";

/// What components tell each other.
#[derive(Debug, Clone)]
pub enum Event {
    /// A character's training data changed (a shot ingested or superseded).
    DataChanged { character: String },
    /// A new model version is active.
    ModelActivated { character: String, version: u32 },
}

/// Something that went wrong, kept for `status`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecentError {
    /// RFC 3339.
    pub at: String,
    /// `drop`, `publish`, `watch`, `train`, ...
    pub what: String,
    pub path: Option<String>,
    pub message: String,
}

/// Options that do not come from the config file.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// The local time zone's offset, read before any thread starts (the nightly schedule).
    pub local_offset: time::UtcOffset,
    /// Where the networks run (`--device`).
    pub device: audio2rig_core::device::DeviceChoice,
}

impl Default for DaemonOptions {
    fn default() -> Self {
        DaemonOptions {
            local_offset: time::UtcOffset::UTC,
            device: audio2rig_core::device::DeviceChoice::Cpu,
        }
    }
}

/// The state every component shares.
pub struct Shared {
    pub config: Config,
    pub options: DaemonOptions,
    pub layouts: Vec<Layout>,
    pub db: Db,
    pub queue: Queue,
    pub models: ModelStore,
    pub shots: Shots,
    pub hosts: Hosts,
    /// This daemon's id in the hosts table, the prefix of its workers' lease owners.
    pub host_id: String,
    pub metrics: Metrics,
    pub events: broadcast::Sender<Event>,
    pub shutdown: Shutdown,
    pub started_at: SystemTime,
    recent_errors: Mutex<VecDeque<RecentError>>,
    /// (root, seq, shot) -> the characters with a complete publish there.
    shot_characters: Mutex<HashMap<(usize, String, String), BTreeSet<String>>>,
    /// character -> the loaded active-or-requested model.
    model_cache: Mutex<HashMap<String, Arc<LoadedModel>>>,
    /// Drops waiting for a model: WAV -> character.
    waiting: Mutex<HashMap<PathBuf, String>>,
    /// character -> why its last training died (cleared when a model of it becomes active).
    training_failures: Mutex<HashMap<String, String>>,
    /// Held while a model is loaded, so that two callers never load (and run) two copies of one.
    model_loading: tokio::sync::Mutex<()>,
    /// Previews running at once (`api.max_previews`).
    pub(crate) preview_slots: Arc<tokio::sync::Semaphore>,
    /// When each pending drop was first seen (drop-to-key-file latency).
    first_seen: Mutex<HashMap<PathBuf, Instant>>,
    api_address: Mutex<Option<SocketAddr>>,
    /// character -> the active version last announced (locally trained, or found by the
    /// heartbeat: another host's).
    announced: Mutex<HashMap<String, u32>>,
}

/// A cheap, cloneable handle to the shared state.
#[derive(Clone)]
pub struct Handle(Arc<Shared>);

impl std::ops::Deref for Handle {
    type Target = Shared;
    fn deref(&self) -> &Shared {
        &self.0
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The database's stores, opened by [`crate::service::state::Daemon::start`].
pub struct Stores {
    pub db: Db,
    pub queue: Queue,
    pub models: ModelStore,
    pub shots: Shots,
    pub hosts: Hosts,
}

impl Handle {
    /// The shared state of a daemon starting with `config`; `announced` are the versions active
    /// at start (not news).
    pub fn new(
        config: Config,
        options: DaemonOptions,
        stores: Stores,
        host_id: String,
        announced: HashMap<String, u32>,
    ) -> Handle {
        let (events, _) = broadcast::channel(1024);
        let layouts = config.layouts();
        let max_previews = config.api.max_previews;
        let Stores {
            db,
            queue,
            models,
            shots,
            hosts,
        } = stores;
        Handle(Arc::new(Shared {
            config,
            options,
            layouts,
            db,
            queue,
            models,
            shots,
            hosts,
            host_id,
            metrics: Metrics::default(),
            events,
            shutdown: Shutdown::new(),
            started_at: SystemTime::now(),
            recent_errors: Mutex::new(VecDeque::new()),
            shot_characters: Mutex::new(HashMap::new()),
            model_cache: Mutex::new(HashMap::new()),
            waiting: Mutex::new(HashMap::new()),
            training_failures: Mutex::new(HashMap::new()),
            model_loading: tokio::sync::Mutex::new(()),
            preview_slots: Arc::new(tokio::sync::Semaphore::new(max_previews)),
            first_seen: Mutex::new(HashMap::new()),
            api_address: Mutex::new(None),
            announced: Mutex::new(announced),
        }))
    }

    /// A drop waits for `character`'s first model.
    pub fn drop_waits(&self, wav: &Path, character: &str) {
        lock(&self.waiting).insert(wav.to_path_buf(), character.to_string());
    }

    /// A drop no longer waits (it is gone, or enqueued).
    pub fn drop_waits_no_more(&self, wav: &Path) {
        lock(&self.waiting).remove(wav);
    }

    /// The drops waiting for `character`'s model.
    pub fn drops_waiting_for(&self, character: &str) -> Vec<PathBuf> {
        lock(&self.waiting)
            .iter()
            .filter(|(_, c)| c.as_str() == character)
            .map(|(p, _)| p.clone())
            .collect()
    }

    /// A pending drop is seen (at `now`, unless it was seen before): its latency starts.
    pub fn drop_seen(&self, wav: &Path, now: Instant) {
        lock(&self.first_seen)
            .entry(wav.to_path_buf())
            .or_insert(now);
    }

    /// A drop is done with (keyed, or failed): when it was first seen, if it was.
    pub fn drop_done(&self, wav: &Path) -> Option<Instant> {
        lock(&self.first_seen).remove(wav)
    }

    /// Why `character`'s last training died, until one of its models becomes active.
    pub fn training_failure(&self, character: &str) -> Option<String> {
        lock(&self.training_failures).get(character).cloned()
    }

    pub fn set_training_failure(&self, character: &str, message: String) {
        lock(&self.training_failures).insert(character.to_string(), message);
    }

    pub fn clear_training_failure(&self, character: &str) {
        lock(&self.training_failures).remove(character);
    }

    pub fn set_api_address(&self, address: SocketAddr) {
        *lock(&self.api_address) = Some(address);
    }

    pub fn record_error(&self, what: &str, path: Option<&Path>, message: impl Into<String>) {
        let message = message.into();
        warn!(target: LOG, what, path = ?path.map(Path::display), "{message}");
        let mut errors = lock(&self.recent_errors);
        if errors.len() >= 50 {
            errors.pop_front();
        }
        errors.push_back(RecentError {
            at: now_rfc3339(),
            what: what.into(),
            path: path.map(|p| p.display().to_string()),
            message,
        });
    }

    pub fn recent_errors(&self) -> Vec<RecentError> {
        lock(&self.recent_errors).iter().rev().cloned().collect()
    }

    pub fn add_shot_character(&self, root: usize, seq: &str, shot: &str, character: &str) {
        lock(&self.shot_characters)
            .entry((root, seq.to_string(), shot.to_string()))
            .or_default()
            .insert(character.to_string());
    }

    pub fn shot_characters(&self, root: usize, seq: &str, shot: &str) -> BTreeSet<String> {
        lock(&self.shot_characters)
            .get(&(root, seq.to_string(), shot.to_string()))
            .cloned()
            .unwrap_or_default()
    }

    pub fn waiting_drops(&self) -> Vec<(PathBuf, String)> {
        let mut v: Vec<_> = lock(&self.waiting)
            .iter()
            .map(|(p, c)| (p.clone(), c.clone()))
            .collect();
        v.sort();
        v
    }

    pub fn api_address(&self) -> Option<SocketAddr> {
        *lock(&self.api_address)
    }

    pub fn publish(&self, event: Event) {
        // No receiver (shutting down) is fine.
        let _ = self.events.send(event);
    }

    /// A version of `character` is active (trained here, or found active by the heartbeat):
    /// announced once, however many times it is found.
    pub fn model_activated(&self, character: &str, version: u32) {
        let new = lock(&self.announced).insert(character.to_string(), version) != Some(version);
        if new {
            self.publish(Event::ModelActivated {
                character: character.to_string(),
                version,
            });
        }
    }

    /// A character's model at `version` (the active one when `None`), loaded once and cached.
    pub async fn model(
        &self,
        character: &str,
        version: Option<u32>,
    ) -> Result<Arc<LoadedModel>, ModelError> {
        let version = match version {
            Some(v) => v,
            None => {
                self.models
                    .active(character)
                    .await
                    .map_err(ModelError::Store)?
                    .ok_or_else(|| ModelError::NoModel(character.to_string()))?
                    .version
            }
        };
        if let Some(m) = lock(&self.model_cache).get(character)
            && m.version == version
        {
            return Ok(m.clone());
        }
        // One load at a time: a second caller waits and finds the first one's model, so a
        // version is one model with one lock (docs/daemon.md: one inference at a time).
        let _loading = self.model_loading.lock().await;
        if let Some(m) = lock(&self.model_cache).get(character)
            && m.version == version
        {
            return Ok(m.clone());
        }
        let bundle = self
            .models
            .load(character, version)
            .await
            .map_err(ModelError::Store)?;
        let device = self.options.device;
        let model = tokio::task::spawn_blocking(move || engine::load(&bundle.bytes, device))
            .await
            .map_err(|e| ModelError::Load(e.to_string()))?
            .map_err(|e| ModelError::Load(e.to_string()))?;
        let loaded = Arc::new(LoadedModel {
            version,
            id: model.id().to_string(),
            model,
        });
        lock(&self.model_cache).insert(character.to_string(), loaded.clone());
        Ok(loaded)
    }

    /// The character config of a configured character (a cast by its own name).
    pub fn character(&self, name: &str) -> Option<&audio2rig_core::character::Character> {
        self.config.characters.get(name)
    }

    /// The configured character whose model serves `speaker` (the cast, for one of its
    /// members), by its config key, with its config ([`crate::show::character::serving`]).
    pub fn serving(&self, speaker: &str) -> Option<(&str, &audio2rig_core::character::Character)> {
        crate::show::character::serving(&self.config.characters, speaker)
    }
}

/// A model version loaded for inference.
pub struct LoadedModel {
    pub version: u32,
    /// The model's content id (key files name it).
    pub id: String,
    pub model: engine::Model,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("no model for {0} is active yet")]
    NoModel(String),
    #[error("{0}")]
    Store(audio2rig_jobs::Error),
    #[error("cannot load the model: {0}")]
    Load(String),
}

pub fn now_rfc3339() -> String {
    audio2rig_core::formats::publish::rfc3339_utc(SystemTime::now())
}
