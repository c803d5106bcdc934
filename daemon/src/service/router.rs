//! The file-system event routing: notify's events and the reconcile scans, turned into work for
//! the drop tracker and the publish intake.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use tracing::info;

use crate::service::drops::DropMsg;
use crate::service::ingest::PublishMsg;
use crate::service::prometheus::inc;
use crate::service::state::Handle;
use crate::service::watch::{self, Activity, FsEvent, Target};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::daemon";

/// Turns file system events and scans into work for the drop tracker and the publish intake.
pub struct Router {
    pub handle: Handle,
    pub drops: mpsc::UnboundedSender<DropMsg>,
    pub publishes: mpsc::UnboundedSender<PublishMsg>,
}

impl Router {
    pub async fn run(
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
    pub async fn full_scan(&self, why: &str) {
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
                if level_info { info!(target: LOG, $($t)*) } else { tracing::debug!(target: LOG, $($t)*) }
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
