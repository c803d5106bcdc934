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

use std::collections::HashMap;
use std::time::{Duration, SystemTime};

use audio2rig_jobs::{
    Db, DbLock, DbOptions, GateConfig, Hosts, JobKind, JobState, ModelStore, NewHost, Queue,
    QueueConfig, RetryPolicy, Shots,
};
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use tracing::{info, warn};

use crate::service::config::Config;
use crate::service::drops;
use crate::service::ingest;
use crate::service::jobs;
use crate::service::jobs::infer::{InferJob, died_with_the_daemon};
use crate::service::jobs::ingest::IngestJob;
use crate::service::jobs::train::{TrainJob, training_died};
use crate::service::router::Router;
use crate::service::scheduler;
use crate::service::state::{DaemonOptions, Handle, Stores};
use crate::service::watch::FsWatcher;

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::daemon";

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
        let db_lock = lock_database(&config)?;
        let stores = open_stores(&config).await?;
        let host_id = register_host(&stores.hosts, &config).await?;
        // What is active now is not news (the heartbeat announces what changes from here).
        let announced = stores.models.active_versions().await?.into_iter().collect();
        let handle = Handle::new(config, options, stores, host_id, announced);
        let h = &handle;
        info!(target: LOG,
            roots = ?h.config.roots,
            database = %h.config.database.display_name(),
            role = h.config.role.as_str(),
            kinds = ?h.config.kinds,
            host = %h.host_id,
            watcher = ?h.config.watcher,
            "audio2rig daemon starting"
        );

        // Startup: expired leases first (a killed predecessor's jobs), then what is on disk.
        reclaim_expired(h).await;

        let mut tasks = JoinSet::new();
        tasks.spawn(heartbeat(handle.clone()));
        // Training is scheduled where publishes are ingested (and by every watcher).
        if h.config.role.watches() || h.config.claims(&JobKind::INGEST) {
            tasks.spawn(scheduler::run(handle.clone(), handle.events.subscribe()));
        }
        let watcher = if h.config.role.watches() {
            Some(start_watching(h, &mut tasks).await?)
        } else {
            None
        };
        if h.config.api.enabled {
            start_api(h, &mut tasks).await?;
        }
        let workers = spawn_workers(h);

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

    /// Stops: no new claims, running inference finishes, training stops at its next check and is
    /// released; waits at most `shutdown_timeout`.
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
            warn!(target: LOG,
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
            warn!(target: LOG, "cannot record this host as stopped: {e}");
        }
        if let Err(e) = h.db.checkpoint().await {
            warn!(target: LOG, "cannot checkpoint the database: {e}");
        }
        let _ = std::fs::remove_file(h.config.api_address_file());
        h.db.close().await;
        info!(target: LOG, "audio2rig daemon stopped");
    }
}

/// One daemon per SQLite file: the second is refused, naming the first (PostgreSQL: none).
fn lock_database(config: &Config) -> anyhow::Result<Option<DbLock>> {
    use anyhow::Context as _;
    let Some(file) = config.database.file() else {
        return Ok(None);
    };
    if let Some(dir) = file.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(Some(DbLock::acquire(file)?))
}

/// The database (checked on opening) and the stores over it: the queue, the models, the shots
/// and the hosts.
async fn open_stores(config: &Config) -> anyhow::Result<Stores> {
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
    Ok(Stores {
        db,
        queue,
        models,
        shots,
        hosts,
    })
}

/// Records this daemon in the hosts table; its id (`hostname:pid:nonce`).
async fn register_host(hosts: &Hosts, config: &Config) -> anyhow::Result<String> {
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
    Ok(host_id)
}

/// The jobs of a killed predecessor whose leases expired: back in the queue, or dead (their
/// drops and trainings then say so).
async fn reclaim_expired(h: &Handle) {
    match h.queue.reclaim_expired_jobs().await {
        Ok(jobs) if jobs.is_empty() => {}
        Ok(jobs) => {
            info!(target: LOG,
                reclaimed = jobs.len(),
                "reclaimed the jobs of a stopped daemon"
            );
            for job in jobs.iter().filter(|j| j.state == JobState::Dead) {
                if job.kind == JobKind::INFER {
                    died_with_the_daemon(h, job).await;
                } else if job.kind == JobKind::TRAIN {
                    training_died(h, job).await;
                }
            }
        }
        Err(e) => warn!(target: LOG, "cannot reclaim expired leases: {e}"),
    }
}

/// The watch of the roots, the router, the publishes and the drops, and the first full scan.
async fn start_watching(h: &Handle, tasks: &mut JoinSet<()>) -> anyhow::Result<FsWatcher> {
    let (drops_tx, drops_rx) = mpsc::unbounded_channel();
    let (publish_tx, publish_rx) = mpsc::unbounded_channel();
    let (fs_tx, fs_rx) = mpsc::channel(8192);

    // Watch before the first scan, so nothing lands between the two unseen.
    let watcher = FsWatcher::start(h.config.watcher, &h.config.roots, fs_tx)?;
    info!(target: LOG, backend = ?h.config.watcher, "watching");

    let publishes = ingest::Publishes::new(h.clone()).await?;
    let tracker = drops::Tracker::new(h.clone()).await?;
    let router = Router {
        handle: h.clone(),
        drops: drops_tx,
        publishes: publish_tx,
    };
    tasks.spawn(publishes.run(publish_rx));
    tasks.spawn(tracker.run(drops_rx, h.events.subscribe()));
    // The first full scan, publishes before drops (a drop needs its shot's characters).
    router.full_scan("startup").await;
    tasks.spawn(router.run(fs_rx, watcher.overflow_flag()));
    Ok(watcher)
}

/// Binds the API, records its address beside the database, and serves it.
async fn start_api(h: &Handle, tasks: &mut JoinSet<()>) -> anyhow::Result<()> {
    use anyhow::Context as _;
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
        warn!(target: LOG,
            %address,
            "the API is bound beyond loopback (api.allow_remote): every request needs the \
             api.token; make sure the network in between is trusted"
        );
    }
    h.set_api_address(address);
    let file = h.config.api_address_file();
    if let Err(e) = std::fs::write(&file, address.to_string()) {
        warn!(target: LOG, file = %file.display(), "cannot record the API address: {e}");
    }
    info!(target: LOG, %address, "API listening");
    println!("audio2rig daemon: API on http://{address}");
    tasks.spawn(crate::service::api::serve(h.clone(), listener));
    Ok(())
}

/// The workers of the kinds this daemon claims (training: one, if any).
fn spawn_workers(h: &Handle) -> JoinSet<()> {
    let mut workers = JoinSet::new();
    let shutdown = h.shutdown.token();
    let w = &h.config.workers;
    if h.config.claims(&JobKind::INFER) {
        jobs::spawn_worker(
            h,
            &mut workers,
            InferJob(h.clone()),
            w.infer,
            shutdown.clone(),
        );
    }
    if h.config.claims(&JobKind::INGEST) {
        jobs::spawn_worker(
            h,
            &mut workers,
            IngestJob(h.clone()),
            w.ingest,
            shutdown.clone(),
        );
    }
    if h.config.claims(&JobKind::TRAIN) && w.train > 0 {
        jobs::spawn_worker(h, &mut workers, TrainJob(h.clone()), 1, shutdown.clone());
    }
    workers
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
            warn!(target: LOG, "cannot record this host's heartbeat: {e}");
        }
        match h.models.active_versions().await {
            Ok(active) => {
                for (character, version) in active {
                    h.model_activated(&character, version);
                }
            }
            Err(e) => warn!(target: LOG, "cannot read the active models: {e}"),
        }
    }
}

/// Runs the daemon until SIGINT or SIGTERM.
pub async fn run(config: Config, options: DaemonOptions) -> anyhow::Result<()> {
    let daemon = Daemon::start(config, options).await?;
    let handle = daemon.handle();
    tokio::select! {
        signal = crate::service::shutdown::signal() => info!(target: LOG, signal, "shutting down"),
        _ = handle.shutdown.wait() => info!(target: LOG, "shutting down"),
    }
    daemon.stop().await;
    Ok(())
}
