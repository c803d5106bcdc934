//! The daemon's jobs, one file per kind (its payload type and its [`Task`]), and the one worker
//! set-up they share.

pub mod infer;
pub mod ingest;
pub mod train;

use std::time::Duration;

use audio2rig_jobs::{CancellationToken, Task, Typed, Worker, WorkerConfig};
use tokio::task::JoinSet;
use tracing::error;

use crate::service::state::Handle;

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::daemon";

/// Starts a worker of `task` with `slots` slots on the daemon's queue; its end is logged.
pub fn spawn_worker<T: Task>(
    h: &Handle,
    workers: &mut JoinSet<()>,
    task: T,
    slots: usize,
    shutdown: CancellationToken,
) {
    let worker = Worker::new(
        h.queue.clone(),
        Typed(task),
        WorkerConfig {
            slots,
            kinds: vec![T::KIND],
            // On PostgreSQL, LISTEN/NOTIFY wakes idle workers for new work; this finds retries.
            poll_interval: Duration::from_secs(2),
            owner: Some(h.host_id.clone()),
        },
    );
    let run = tokio::spawn(worker.run(shutdown));
    workers.spawn(async move {
        let name = T::KIND;
        match run.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => error!(target: LOG, worker = name.as_str(), "worker stopped: {e}"),
            Err(e) => error!(target: LOG, worker = name.as_str(), "worker failed: {e}"),
        }
    });
}

/// Runs a job's CPU work on a blocking thread. A panic in it is logged and comes back as an
/// error naming it (the callers fail the attempt as retryable), as the worker does with a
/// panicking handler.
pub async fn blocking<R: Send + 'static>(
    what: &'static str,
    work: impl FnOnce() -> R + Send + 'static,
) -> Result<R, String> {
    tokio::task::spawn_blocking(work).await.map_err(|e| {
        let message = match e.try_into_panic() {
            Ok(panic) => panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into()),
            Err(e) => e.to_string(),
        };
        error!(target: LOG, "{what} panicked: {message}");
        format!("{what} panicked: {message}")
    })
}

#[cfg(test)]
mod tests {
    #[tokio::test]
    async fn a_panic_in_blocking_work_is_an_error_that_names_it() {
        assert_eq!(super::blocking("sum", || 1 + 1).await, Ok(2));
        let e = super::blocking("training task", || -> u32 { panic!("out of tensors") })
            .await
            .unwrap_err();
        assert_eq!(e, "training task panicked: out of tensors");
    }
}
