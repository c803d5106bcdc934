//! Graceful shutdown, as in mini-redis: every task holds a [`Shutdown`] and stops when it fires.
//! Only [`crate::service::daemon::Daemon::stop`] fires it: `daemon::run` calls that on the first SIGINT or
//! SIGTERM ([`signal`]), and the demo when it is done with the daemon. A component that fails
//! does not: a job worker that stops is logged, and the rest of the daemon runs on.

use tokio_util::sync::CancellationToken;

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::shutdown";

/// A cheap, cloneable shutdown signal.
#[derive(Debug, Clone, Default)]
pub struct Shutdown {
    token: CancellationToken,
}

impl Shutdown {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts the shutdown (idempotent).
    pub fn trigger(&self) {
        self.token.cancel();
    }

    /// Resolves once the shutdown has started.
    pub async fn wait(&self) {
        self.token.cancelled().await
    }

    /// The token the job workers take.
    pub fn token(&self) -> CancellationToken {
        self.token.clone()
    }
}

/// Resolves on the first SIGINT (Ctrl-C) or SIGTERM, naming it.
pub async fn signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = match signal(SignalKind::terminate()) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(target: LOG, "cannot listen for SIGTERM: {e}");
                let _ = tokio::signal::ctrl_c().await;
                return "SIGINT";
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => "SIGINT",
            _ = term.recv() => "SIGTERM",
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "Ctrl-C"
    }
}
