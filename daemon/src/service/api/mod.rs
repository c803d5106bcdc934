//! The local HTTP API (axum), on 127.0.0.1 unless the config says otherwise:
//!
//! | route | answers |
//! |---|---|
//! | `GET /health` | `{"status": "ok", "version": "..."}` |
//! | `GET /status` | the status report (`audio2rig status` prints the same) |
//! | `GET /results/{seq}/{shot}` | the shot's key files and error files |
//! | `POST /preview` | keys for a WAV, directly: JSON `{"path": ..., "character": ..., "settings": {...}}` or `{"wav_base64": ...}`, or the WAV bytes as the body (`Content-Type: audio/wav`) with `?character=...&settings=<json>` |
//! | `GET /metrics` | Prometheus text format |
//!
//! Every path the API accepts is canonicalised (symlinks resolved) and refused unless it lies in a
//! configured root.
//!
//! A web page cannot drive it: only loopback Host headers are answered (a DNS-rebinding page
//! sends its own name) unless `api.allow_remote`; a `POST` must carry a content type a page can
//! only send after a CORS preflight (JSON, `audio/wav`), which is never granted; with
//! `api.token` every request needs `Authorization: Bearer <token>`. A stuck client cannot
//! exhaust it: connections are limited and time out (headers, idle, whole request), previews
//! run a few at a time, and blocking file work runs off the async workers.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Instant;

use axum::Router;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use tracing::warn;

use crate::service::state::Handle;

mod guard;
mod preview;
mod results;

use guard::guard;
pub use guard::{loopback_host, simple_content_type};
use preview::preview;
pub(crate) use results::MAX_RESULT_BYTES;
use results::results;

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::api";

/// The largest request body (a WAV, or a JSON request with the WAV in base64).
pub const MAX_BODY: usize = 256 * 1024 * 1024;

/// Serves until the daemon shuts down: at most `api.max_connections` at once, each with a
/// header-read timeout and closed when idle.
pub async fn serve(handle: Handle, listener: tokio::net::TcpListener) {
    let api = handle.config.api.clone();
    let shutdown = handle.shutdown.clone();
    let app = router(handle);
    let slots = Arc::new(tokio::sync::Semaphore::new(api.max_connections));
    let mut connections = tokio::task::JoinSet::new();
    loop {
        let permit = tokio::select! {
            _ = shutdown.wait() => break,
            p = slots.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
        };
        let stream = tokio::select! {
            _ = shutdown.wait() => break,
            r = listener.accept() => match r {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // EMFILE and the like: wait a little rather than spin.
                    warn!(target: LOG, "the API cannot accept a connection: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
                    continue;
                }
            },
        };
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let shutdown = shutdown.clone();
        let (header_timeout, idle_timeout) = (api.header_timeout, api.idle_timeout);
        connections.spawn(async move {
            let _permit = permit;
            let io = IdleIo::new(stream);
            let last = io.last.clone();
            let started = Instant::now();
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(header_timeout)
                .keep_alive(true);
            let conn = builder.serve_connection(hyper_util::rt::TokioIo::new(io), service);
            tokio::pin!(conn);
            let mut tick = tokio::time::interval(idle_timeout / 4);
            loop {
                tokio::select! {
                    r = conn.as_mut() => {
                        if let Err(e) = r {
                            tracing::debug!(target: LOG, "API connection: {e}");
                        }
                        return;
                    }
                    _ = shutdown.wait() => {
                        conn.as_mut().graceful_shutdown();
                        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), conn).await;
                        return;
                    }
                    _ = tick.tick() => {
                        let quiet = started.elapsed().as_millis() as u64
                            - last.load(Ordering::Relaxed).min(started.elapsed().as_millis() as u64);
                        if quiet >= idle_timeout.as_millis() as u64 {
                            tracing::debug!(target: LOG, "closing an idle API connection");
                            return;
                        }
                    }
                }
            }
        });
        while connections.try_join_next().is_some() {}
    }
    connections.shutdown().await;
}

/// A connection that records when it last moved a byte, either way (ms since it was made).
struct IdleIo {
    inner: tokio::net::TcpStream,
    started: Instant,
    last: Arc<AtomicU64>,
}

impl IdleIo {
    fn new(inner: tokio::net::TcpStream) -> Self {
        IdleIo {
            inner,
            started: Instant::now(),
            last: Arc::new(AtomicU64::new(0)),
        }
    }

    fn touch(&self) {
        self.last
            .store(self.started.elapsed().as_millis() as u64, Ordering::Relaxed);
    }
}

impl tokio::io::AsyncRead for IdleIo {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        if buf.filled().len() > before {
            self.touch();
        }
        r
    }
}

impl tokio::io::AsyncWrite for IdleIo {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let r = Pin::new(&mut self.inner).poll_write(cx, data);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            self.touch();
        }
        r
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

pub fn router(handle: Handle) -> Router {
    Router::new()
        .route("/health", get(health))
        .route("/status", get(status))
        .route("/results/{seq}/{shot}", get(results))
        .route("/preview", post(preview))
        .route("/metrics", get(metrics))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn_with_state(handle.clone(), guard))
        .with_state(handle)
}

/// A refusal: the status and why.
pub struct ApiError(pub StatusCode, pub String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, axum::Json(serde_json::json!({"error": self.1}))).into_response()
    }
}

fn bad(message: impl Into<String>) -> ApiError {
    ApiError(StatusCode::BAD_REQUEST, message.into())
}

async fn health() -> impl IntoResponse {
    axum::Json(serde_json::json!({"status": "ok", "version": env!("CARGO_PKG_VERSION")}))
}

async fn status(State(h): State<Handle>) -> Result<Response, ApiError> {
    let report = crate::service::status::of_daemon(&h)
        .await
        .map_err(|e| ApiError(StatusCode::SERVICE_UNAVAILABLE, e.to_string()))?;
    Ok(axum::Json(report).into_response())
}

async fn metrics(State(h): State<Handle>) -> Response {
    use std::fmt::Write as _;
    let mut out = String::new();
    h.metrics.render(&mut out);
    if let Ok(report) = crate::service::status::of_daemon(&h).await {
        let _ = writeln!(
            out,
            "# HELP audio2rig_queue_jobs Jobs waiting or running, by kind and state.\n# TYPE audio2rig_queue_jobs gauge"
        );
        for (kind, states) in &report.queue.depth {
            for (state, n) in states {
                let _ = writeln!(
                    out,
                    "audio2rig_queue_jobs{{kind=\"{kind}\",state=\"{state}\"}} {n}"
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP audio2rig_jobs Jobs by final or current state, every kind.\n# TYPE audio2rig_jobs gauge"
        );
        for (state, n) in &report.queue.totals {
            let _ = writeln!(out, "audio2rig_jobs{{state=\"{state}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "# HELP audio2rig_active_model_version The active model version per character (0: none).\n# TYPE audio2rig_active_model_version gauge"
        );
        for m in &report.models {
            let _ = writeln!(
                out,
                "audio2rig_active_model_version{{character=\"{}\"}} {}",
                m.character.replace(['"', '\\', '\n'], "_"),
                m.active_version.unwrap_or(0)
            );
        }
        let _ = writeln!(
            out,
            "# HELP audio2rig_drops_waiting Drops waiting for a first model.\n# TYPE audio2rig_drops_waiting gauge\naudio2rig_drops_waiting {}",
            report.waiting_drops.len()
        );
    }
    if let Some(rss) = resident_bytes() {
        let _ = writeln!(
            out,
            "# HELP process_resident_memory_bytes Resident memory.\n# TYPE process_resident_memory_bytes gauge\nprocess_resident_memory_bytes {rss}"
        );
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
        .into_response()
}

/// This process's resident memory, from /proc (Linux).
pub fn resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
