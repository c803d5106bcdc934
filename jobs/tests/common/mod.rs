//! Shared by the integration tests: real SQLite files in temporary directories.
#![allow(dead_code)]

use std::future::Future;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use audio2rig_jobs::{Db, Queue, QueueConfig, RetryPolicy};
use tempfile::TempDir;

pub struct Fixture {
    // Held so the directory lives as long as the test.
    pub dir: TempDir,
    pub path: PathBuf,
}

pub fn fixture() -> Fixture {
    let dir = tempfile::tempdir().expect("temporary directory");
    let path = dir.path().join("audio2rig.sqlite");
    Fixture { dir, path }
}

pub fn fast_retry(max_attempts: u32) -> RetryPolicy {
    RetryPolicy::builder()
        .max_attempts(max_attempts)
        .initial_interval(Duration::from_millis(100))
        .coefficient(2.0)
        .max_interval(Duration::from_secs(1))
        .jitter(0.1)
        .build()
}

pub fn config(lease: Duration) -> QueueConfig {
    QueueConfig {
        lease,
        default_retry: fast_retry(3),
        ..QueueConfig::default()
    }
}

pub async fn queue(path: &std::path::Path, lease: Duration) -> Queue {
    let db = Db::open(path).await.expect("open the database");
    Queue::new(db, config(lease))
}

/// Polls `check` until it returns true, failing the test after `limit`.
pub async fn wait_until<F, Fut>(limit: Duration, what: &str, mut check: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    let start = Instant::now();
    while !check().await {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
