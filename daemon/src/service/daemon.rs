//! `audio2rig daemon`: shared state, a cheap cloneable [`Handle`] to it, and the components that
//! run over it and talk over channels (atuin's daemon shape):
//!
//! ```text
//!  notify ──FsEvent──> router ──DropMsg──> drops (settle, character, enqueue) ──> queue: infer
//!  reconcile timer ──┘   └────PublishMsg──> publishes (hashes, record) ─────────> queue: ingest
//!  workers: infer (key files), ingest (validate) ──Event::DataChanged──> scheduler ──> queue: train
//!  worker: train ──Event::ModelActivated──> drops (waiting drops, regeneration)
//!  host heartbeat: hosts table, and models other hosts activated ──Event::ModelActivated──┘
//!  api (axum) reads the handle; every task holds the Shutdown.
//! ```
//!
//! Which parts run is the role's (docs/scale.md): a watcher runs the watch, the drops, the
//! publishes and the scheduler, and claims ingest jobs; a worker claims its kinds; `all` is both.

use std::collections::{BTreeSet, HashMap, VecDeque};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use audio2rig_jobs::{
    Db, DbLock, DbOptions, GateConfig, Hosts, JobKind, JobState, ModelStore, NewHost, Queue,
    QueueConfig, RetryPolicy, Shots, Worker, WorkerConfig,
};
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, mpsc};
use tokio::task::JoinSet;
use tracing::{error, info, warn};

use crate::service::config::Config;
use crate::service::drops::{self, DropMsg, InferHandler, died_with_the_daemon};
use crate::service::engine;
use crate::service::ingest::{self, IngestHandler, PublishMsg};
use crate::service::prometheus::{Metrics, inc};
use crate::service::scheduler::{self, TrainHandler};
use crate::service::shutdown::Shutdown;
use crate::service::watch::{self, Activity, FsEvent, FsWatcher, Target};
use crate::show::layout::Layout;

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
    pub(crate) waiting: Mutex<HashMap<PathBuf, String>>,
    /// character -> why its last training died (cleared when a model of it becomes active).
    pub(crate) training_failures: Mutex<HashMap<String, String>>,
    /// Held while a model is loaded, so that two callers never load (and run) two copies of one.
    model_loading: tokio::sync::Mutex<()>,
    /// Previews running at once (`api.max_previews`).
    pub(crate) preview_slots: Arc<tokio::sync::Semaphore>,
    /// When each pending drop was first seen (drop-to-key-file latency).
    pub(crate) first_seen: Mutex<HashMap<PathBuf, Instant>>,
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

pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Handle {
    pub fn record_error(&self, what: &str, path: Option<&Path>, message: impl Into<String>) {
        let message = message.into();
        warn!(what, path = ?path.map(Path::display), "{message}");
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

    /// The character config of a configured character.
    pub fn character(&self, name: &str) -> Option<&audio2rig_core::character::Character> {
        self.config.characters.get(name)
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

/// A started daemon.
pub struct Daemon {
    handle: Handle,
    tasks: JoinSet<()>,
    workers: JoinSet<()>,
    _watcher: Option<FsWatcher>,
    /// SQLite's lock beside the file, released when the daemon is dropped (or its process
    /// ends). PostgreSQL has none: several daemons share it (docs/scale.md).
    _db_lock: Option<DbLock>,
}

impl Daemon {
    /// Opens the database, scans the roots, and starts every component.
    pub async fn start(config: Config, options: DaemonOptions) -> anyhow::Result<Daemon> {
        use anyhow::Context as _;
        let db_lock = match config.database.file() {
            Some(file) => {
                if let Some(dir) = file.parent() {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create {}", dir.display()))?;
                }
                // One daemon per SQLite file: the second is refused, naming the first.
                Some(DbLock::acquire(file)?)
            }
            None => None,
        };
        let db = Db::open_with(
            config.database.clone(),
            DbOptions {
                quick_check: true,
                ..DbOptions::default()
            },
        )
        .await?;
        let queue = Queue::new(
            db.clone(),
            QueueConfig {
                lease: config.queue.lease,
                concurrency: HashMap::from([(JobKind::TRAIN, 1)]),
                default_retry: RetryPolicy::builder()
                    .max_attempts(config.queue.max_attempts)
                    .initial_interval(Duration::from_millis(500))
                    .max_interval(Duration::from_secs(60))
                    .build(),
            },
        );
        let models = ModelStore::with_bundles(
            db.clone(),
            GateConfig {
                skill_tolerance: config.training.gate_tolerance,
            },
            config.bundles.clone(),
        );
        let shots = Shots::new(db.clone());
        let hosts = Hosts::new(db.clone());
        let hostname = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into());
        let nonce = SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let host_id = format!("{hostname}:{}:{nonce:08x}", std::process::id());
        hosts
            .register(&NewHost {
                id: host_id.clone(),
                hostname,
                pid: std::process::id(),
                role: config.role.as_str().into(),
                kinds: config.kinds.clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                api: None,
            })
            .await?;
        // What is active now is not news (the heartbeat announces what changes from here).
        let announced = models.active_versions().await?.into_iter().collect();
        let (events, _) = broadcast::channel(1024);
        let layouts = config.layouts();
        let max_previews = config.api.max_previews;
        let handle = Handle(Arc::new(Shared {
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
        }));
        let h = &handle;
        info!(
            roots = ?h.config.roots,
            database = %h.config.database.display_name(),
            role = h.config.role.as_str(),
            kinds = ?h.config.kinds,
            host = %h.host_id,
            watcher = ?h.config.watcher,
            "audio2rig daemon starting"
        );

        // Startup: expired leases first (a killed predecessor's jobs), then what is on disk.
        match h.queue.reclaim_expired_jobs().await {
            Ok(jobs) if jobs.is_empty() => {}
            Ok(jobs) => {
                info!(
                    reclaimed = jobs.len(),
                    "reclaimed the jobs of a stopped daemon"
                );
                for job in jobs.iter().filter(|j| j.state == JobState::Dead) {
                    if job.kind == JobKind::INFER {
                        died_with_the_daemon(&handle, job).await;
                    } else if job.kind == JobKind::TRAIN {
                        scheduler::training_died(&handle, job).await;
                    }
                }
            }
            Err(e) => warn!("cannot reclaim expired leases: {e}"),
        }

        let mut tasks = JoinSet::new();
        tasks.spawn(heartbeat(handle.clone()));
        // Training is scheduled where publishes are ingested (and by every watcher).
        if h.config.role.watches() || h.config.claims(&JobKind::INGEST) {
            tasks.spawn(scheduler::run(handle.clone(), handle.events.subscribe()));
        }
        let watcher = if h.config.role.watches() {
            let (drops_tx, drops_rx) = mpsc::unbounded_channel();
            let (publish_tx, publish_rx) = mpsc::unbounded_channel();
            let (fs_tx, fs_rx) = mpsc::channel(8192);

            // Watch before the first scan, so nothing lands between the two unseen.
            let watcher = FsWatcher::start(h.config.watcher, &h.config.roots, fs_tx)?;
            info!(backend = ?h.config.watcher, "watching");

            let publishes = ingest::Publishes::new(handle.clone()).await?;
            let tracker = drops::Tracker::new(handle.clone()).await?;
            let router = Router {
                handle: handle.clone(),
                drops: drops_tx,
                publishes: publish_tx,
            };
            tasks.spawn(publishes.run(publish_rx));
            tasks.spawn(tracker.run(drops_rx, handle.events.subscribe()));
            // The first full scan, publishes before drops (a drop needs its shot's characters).
            router.full_scan("startup").await;
            tasks.spawn(router.run(fs_rx, watcher.overflow_flag()));
            Some(watcher)
        } else {
            None
        };

        if h.config.api.enabled {
            let listener = tokio::net::TcpListener::bind(h.config.api.address)
                .await
                .with_context(|| {
                    format!(
                        "cannot listen on {} (config api.address in {})",
                        h.config.api.address,
                        h.config.path.display()
                    )
                })?;
            let address = listener.local_addr()?;
            if !address.ip().is_loopback() {
                warn!(
                    %address,
                    "the API is bound beyond loopback (api.allow_remote): every request needs the \
                     api.token; make sure the network in between is trusted"
                );
            }
            *lock(&h.api_address) = Some(address);
            let file = h.config.api_address_file();
            if let Err(e) = std::fs::write(&file, address.to_string()) {
                warn!(file = %file.display(), "cannot record the API address: {e}");
            }
            info!(%address, "API listening");
            println!("audio2rig daemon: API on http://{address}");
            tasks.spawn(crate::service::api::serve(handle.clone(), listener));
        }

        let mut workers = JoinSet::new();
        let shutdown = h.shutdown.token();
        let w = &h.config.workers;
        let config = |slots: usize, kind: JobKind| WorkerConfig {
            slots,
            kinds: vec![kind],
            // On PostgreSQL, LISTEN/NOTIFY wakes idle workers for new work; this finds retries.
            poll_interval: Duration::from_secs(2),
            owner: Some(h.host_id.clone()),
        };
        let mut spawn =
            |name: &'static str, run: tokio::task::JoinHandle<audio2rig_jobs::Result<()>>| {
                workers.spawn(async move {
                    match run.await {
                        Ok(Ok(())) => {}
                        Ok(Err(e)) => error!(worker = name, "worker stopped: {e}"),
                        Err(e) => error!(worker = name, "worker failed: {e}"),
                    }
                });
            };
        if h.config.claims(&JobKind::INFER) {
            let infer = Worker::new(
                h.queue.clone(),
                InferHandler::new(handle.clone()),
                config(w.infer, JobKind::INFER),
            );
            spawn("infer", tokio::spawn(infer.run(shutdown.clone())));
        }
        if h.config.claims(&JobKind::INGEST) {
            let ingest_worker = Worker::new(
                h.queue.clone(),
                IngestHandler::new(handle.clone()),
                config(w.ingest, JobKind::INGEST),
            );
            spawn("ingest", tokio::spawn(ingest_worker.run(shutdown.clone())));
        }
        if h.config.claims(&JobKind::TRAIN) && w.train > 0 {
            let train = Worker::new(
                h.queue.clone(),
                TrainHandler::new(handle.clone()),
                config(1, JobKind::TRAIN),
            );
            spawn("train", tokio::spawn(train.run(shutdown.clone())));
        }

        Ok(Daemon {
            handle,
            tasks,
            workers,
            _watcher: watcher,
            _db_lock: db_lock,
        })
    }

    pub fn handle(&self) -> Handle {
        self.handle.clone()
    }

    /// Stops: no new claims, running inference finishes, training is released; waits at most
    /// `shutdown_timeout`.
    pub async fn stop(mut self) {
        let h = self.handle.clone();
        h.shutdown.trigger();
        self._watcher = None;
        let timeout = h.config.shutdown_timeout;
        let deadline = tokio::time::Instant::now() + timeout;
        let drained = tokio::time::timeout_at(deadline, async {
            while self.workers.join_next().await.is_some() {}
        })
        .await;
        if drained.is_err() {
            warn!(
                ?timeout,
                "jobs still running at the shutdown timeout; their leases expire and they run again at the next start"
            );
        }
        let _ = tokio::time::timeout(Duration::from_secs(2), async {
            while self.tasks.join_next().await.is_some() {}
        })
        .await;
        self.tasks.abort_all();
        if let Err(e) = h.hosts.stopped(&h.host_id).await {
            warn!("cannot record this host as stopped: {e}");
        }
        if let Err(e) = h.db.checkpoint().await {
            warn!("cannot checkpoint the database: {e}");
        }
        let _ = std::fs::remove_file(h.config.api_address_file());
        h.db.close().await;
        info!("audio2rig daemon stopped");
    }
}

/// Says this host is alive, every `heartbeat`, and announces the models another host activated
/// meanwhile (so that drops waiting for one go, within one heartbeat).
async fn heartbeat(h: Handle) {
    let mut tick = tokio::time::interval(h.config.heartbeat);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = h.shutdown.wait() => return,
            _ = tick.tick() => {}
        }
        let api = h.api_address().map(|a| a.to_string());
        if let Err(e) = h.hosts.heartbeat(&h.host_id, api.as_deref()).await {
            warn!("cannot record this host's heartbeat: {e}");
        }
        match h.models.active_versions().await {
            Ok(active) => {
                for (character, version) in active {
                    h.model_activated(&character, version);
                }
            }
            Err(e) => warn!("cannot read the active models: {e}"),
        }
    }
}

/// Runs the daemon until SIGINT or SIGTERM.
pub async fn run(config: Config, options: DaemonOptions) -> anyhow::Result<()> {
    let daemon = Daemon::start(config, options).await?;
    let handle = daemon.handle();
    tokio::select! {
        signal = crate::service::shutdown::signal() => info!(signal, "shutting down"),
        _ = handle.shutdown.wait() => info!("shutting down"),
    }
    daemon.stop().await;
    Ok(())
}

/// Turns file system events and scans into work for the drop tracker and the publish intake.
struct Router {
    handle: Handle,
    drops: mpsc::UnboundedSender<DropMsg>,
    publishes: mpsc::UnboundedSender<PublishMsg>,
}

impl Router {
    async fn run(
        self,
        mut events: mpsc::Receiver<FsEvent>,
        overflow: Arc<std::sync::atomic::AtomicBool>,
    ) {
        let h = self.handle.clone();
        let mut reconcile = tokio::time::interval(h.config.reconcile_interval);
        reconcile.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        reconcile.tick().await; // the startup scan just ran
        let mut overflow_check = tokio::time::interval(Duration::from_millis(250));
        loop {
            tokio::select! {
                _ = h.shutdown.wait() => return,
                event = events.recv() => match event {
                    None => return,
                    Some(FsEvent::Changed(paths, activity)) => {
                        inc(&h.metrics.watch_events);
                        self.route(paths, activity).await;
                    }
                    Some(FsEvent::Rescan) => {
                        inc(&h.metrics.watch_overflows);
                        self.full_scan("the watcher asked for a rescan").await;
                    }
                    Some(FsEvent::Error(e)) => h.record_error("watch", None, e.to_string()),
                },
                _ = overflow_check.tick() => {
                    if overflow.swap(false, std::sync::atomic::Ordering::Relaxed) {
                        inc(&h.metrics.watch_overflows);
                        self.full_scan("events were lost (queue full)").await;
                    }
                }
                _ = reconcile.tick() => self.full_scan("reconciliation").await,
            }
        }
    }

    /// Classifies the paths off the async workers (it stats them; a share may be slow) and
    /// hands each to the drops or the publishes; a new folder is scanned.
    async fn route(&self, paths: Vec<PathBuf>, activity: Activity) {
        let layouts = self.handle.layouts.clone();
        let targets = tokio::task::spawn_blocking(move || {
            let mut out = Vec::new();
            for path in paths {
                match watch::classify(&layouts, &path) {
                    Some(Target::Folder { dir, .. }) => {
                        out.extend(watch::scan_folder(&layouts, &dir))
                    }
                    Some(t) => out.push(t),
                    None => {}
                }
            }
            out
        })
        .await
        .unwrap_or_default();
        for target in targets {
            match target {
                Target::Drop { root, wav } => {
                    let _ = self.drops.send(DropMsg::Touch(root, wav, activity));
                }
                Target::Publish { root, dir } => {
                    let _ = self.publishes.send(PublishMsg::Seen(root, dir));
                }
                Target::Result { root, wav } if activity == Activity::Removed => {
                    let _ = self.drops.send(DropMsg::ResultGone(root, wav));
                }
                Target::Result { .. } | Target::Folder { .. } => {}
            }
        }
    }

    /// Scans everything; the publishes are recorded before the drops are looked at.
    async fn full_scan(&self, why: &str) {
        let h = &self.handle;
        inc(&h.metrics.scans);
        let started = Instant::now();
        let layouts = h.layouts.clone();
        let options = watch::ScanOptions {
            maya_anim: h.config.results.maya_anim,
            sweep: why == "startup",
        };
        let scan =
            match tokio::task::spawn_blocking(move || watch::scan_all(&layouts, options)).await {
                Ok(scan) => scan,
                Err(e) => {
                    h.record_error("scan", None, format!("the scan failed: {e}"));
                    return;
                }
            };
        let level_info = why != "reconciliation";
        macro_rules! report {
            ($($t:tt)*) => {
                if level_info { info!($($t)*) } else { tracing::debug!($($t)*) }
            };
        }
        report!(
            why,
            publishes = scan.publishes.len(),
            drops = scan.drops.len(),
            missing_results = scan.missing_results.len(),
            swept_temp_files = scan.swept,
            folders = scan.folders,
            elapsed_ms = started.elapsed().as_millis() as u64,
            "scanned the roots"
        );
        let (done_tx, done_rx) = tokio::sync::oneshot::channel();
        let _ = self
            .publishes
            .send(PublishMsg::Scan(scan.publishes, Some(done_tx)));
        // Wait (bounded) until the publishes are recorded, so the drops see their characters.
        let _ = tokio::time::timeout(Duration::from_secs(60), done_rx).await;
        let _ = self
            .drops
            .send(DropMsg::Scan(scan.drops, scan.missing_results));
    }
}
