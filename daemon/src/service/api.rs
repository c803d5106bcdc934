//! The local HTTP API (axum), on 127.0.0.1 unless the config says otherwise:
//!
//! | route | answers |
//! |---|---|
//! | `GET /health` | `{"status": "ok"}` |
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

use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Instant;

use audio2rig_core::audio::decode_wav_bytes_within;
use audio2rig_core::formats::keys::{self, ModelRef};
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::formats::sha256_bytes;
use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path as UrlPath, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use base64::Engine as _;
use serde::Deserialize;
use tracing::{info, warn};

use crate::service::confine::{self, ConfineError};
use crate::service::engine::{self, InferRequest};
use crate::service::prometheus::inc;
use crate::service::state::Handle;
use crate::show::character;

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

/// Whether a Host header names this machine's loopback (`localhost`, `127.x.y.z`, `[::1]`,
/// with or without a port).
pub fn loopback_host(host: &str) -> bool {
    let host = host.trim();
    let name = if let Some(rest) = host.strip_prefix('[') {
        match rest.split_once(']') {
            Some((ip, port)) if port.is_empty() || port.starts_with(':') => ip,
            _ => return false,
        }
    } else {
        match host.rsplit_once(':') {
            Some((name, port)) if port.bytes().all(|b| b.is_ascii_digit()) => name,
            Some(_) => return false,
            None => host,
        }
    };
    let name = name.trim_end_matches('.').to_ascii_lowercase();
    name == "localhost"
        || name.ends_with(".localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The content types a web page can POST without a CORS preflight ("simple" requests), and
/// none: refused, so a page can never make the API work.
pub fn simple_content_type(content_type: Option<&str>) -> bool {
    let Some(ct) = content_type else {
        return true;
    };
    let essence = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    matches!(
        essence.as_str(),
        "" | "text/plain" | "multipart/form-data" | "application/x-www-form-urlencoded"
    )
}

fn token_matches(given: &str, want: &str) -> bool {
    // Compared in time independent of where they differ.
    given.len() == want.len()
        && given
            .bytes()
            .zip(want.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

/// Host, token and content type before anything else; then the whole request in a time limit.
async fn guard(
    State(h): State<Handle>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let api = &h.config.api;
    // Owned: the request's body is not Sync, so no borrow of it may live across an await.
    let (host, auth, content_type) = {
        let get = |name| {
            req.headers()
                .get(name)
                .and_then(|v| v.to_str().ok())
                .map(str::to_owned)
        };
        (
            get(header::HOST),
            get(header::AUTHORIZATION),
            get(header::CONTENT_TYPE),
        )
    };
    let is_post = req.method() == axum::http::Method::POST;
    if !api.allow_remote && !host.as_deref().is_some_and(loopback_host) {
        inc(&h.metrics.api_refused);
        return ApiError(
            StatusCode::MISDIRECTED_REQUEST,
            "this API answers requests for localhost only (the Host header names another \
             host; api.allow_remote is off)"
                .into(),
        )
        .into_response();
    }
    if let Some(want) = &api.token {
        let given = auth.as_deref().and_then(|v| v.strip_prefix("Bearer "));
        if !given.is_some_and(|g| token_matches(g.trim(), want)) {
            inc(&h.metrics.api_refused);
            return (
                StatusCode::UNAUTHORIZED,
                [(header::WWW_AUTHENTICATE, "Bearer")],
                axum::Json(serde_json::json!({"error": "a bearer token is required (api.token)"})),
            )
                .into_response();
        }
    }
    if is_post && simple_content_type(content_type.as_deref()) {
        inc(&h.metrics.api_refused);
        return ApiError(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "POST with Content-Type: application/json (a request) or audio/wav (the WAV's \
             bytes); text/plain, forms and a missing type are refused"
                .into(),
        )
        .into_response();
    }
    match tokio::time::timeout(api.request_timeout, next.run(req)).await {
        Ok(response) => response,
        Err(_) => ApiError(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "the request took longer than api.request_timeout ({:?})",
                api.request_timeout
            ),
        )
        .into_response(),
    }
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

/// A WAV inside the roots, read as [`confine::read_file`] does (resolved, `O_NOFOLLOW`,
/// checked again after opening, bounded): (root index, canonical path, bytes).
fn read_inside_roots(
    roots: &[PathBuf],
    path: &Path,
    max: u64,
) -> Result<(usize, PathBuf, Vec<u8>), ApiError> {
    if !path.is_absolute() {
        return Err(bad(format!(
            "{}: give an absolute path inside the watched roots",
            path.display()
        )));
    }
    let refuse = |e: ConfineError| {
        let status = match &e {
            ConfineError::Outside { .. } | ConfineError::NotAFile { .. } => StatusCode::FORBIDDEN,
            ConfineError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            _ => StatusCode::NOT_FOUND,
        };
        ApiError(status, e.to_string())
    };
    let (root, canonical) = confine::resolve(roots, path).map_err(refuse)?;
    let bytes = confine::read_file(roots, &canonical, max, "a WAV (limits.wav_max_bytes)")
        .map_err(refuse)?;
    Ok((root, canonical, bytes))
}

fn plain_name(s: &str) -> bool {
    !s.is_empty() && s != "." && s != ".." && !s.contains(['/', '\\', '\0'])
}

async fn results(
    State(h): State<Handle>,
    UrlPath((seq, shot)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    if !plain_name(&seq) || !plain_name(&shot) {
        return Err(bad("seq and shot must be plain folder names"));
    }
    let roots = h.config.roots.clone();
    let dirs: Vec<PathBuf> = h
        .layouts
        .iter()
        .map(|l| l.result_dir(&seq, &shot))
        .collect();
    // Off the async workers: a FIFO or a share that hangs must not stall the API.
    let (keys_out, errors_out) = tokio::task::spawn_blocking(move || shot_results(&roots, &dirs))
        .await
        .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    Ok(axum::Json(serde_json::json!({
        "seq": seq, "shot": shot, "keys": keys_out, "errors": errors_out,
    }))
    .into_response())
}

/// A result file larger than this is not one of ours: it is listed without its content.
pub(crate) const MAX_RESULT_BYTES: u64 = 64 << 20;

/// The key files and error files of a shot's result folders, read inside the roots: a folder
/// that leads outside them, and a file that is a link or not a regular file, are skipped.
fn shot_results(
    roots: &[PathBuf],
    dirs: &[PathBuf],
) -> (Vec<serde_json::Value>, Vec<serde_json::Value>) {
    let mut keys_out = Vec::new();
    let mut errors_out = Vec::new();
    for dir in dirs {
        let Ok(dir) = confine::Dir::open(roots, dir, false) else {
            continue;
        };
        for file in dir.names() {
            let path = dir.path().join(&file);
            if let Some(name) = crate::show::layout::keys_stem(&file) {
                // `<name>.vNNN.keys.json` are the older versions of `<name>.keys.json`.
                if crate::show::layout::split_result_version(name).is_some() {
                    continue;
                }
                let summary = dir
                    .read(&file, MAX_RESULT_BYTES, "a key file")
                    .ok()
                    .and_then(|b| keys::from_slice(&b, &path).ok())
                    .map(|k| {
                        serde_json::json!({
                            "character": k.character,
                            "model": k.model,
                            "channels": k.channels.len(),
                            "frames": [k.start_frame, k.end_frame],
                        })
                    });
                keys_out.push(serde_json::json!({
                    "name": name, "path": path, "summary": summary,
                }));
            } else if let Some(name) = crate::show::layout::error_stem(&file) {
                // Only our own error files are served: an object of format audio2rig-error.
                let body: Option<serde_json::Value> = dir
                    .read(&file, MAX_RESULT_BYTES, "an error file")
                    .ok()
                    .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
                    .filter(|v| {
                        v.get("format").and_then(|f| f.as_str()) == Some("audio2rig-error")
                    });
                errors_out.push(serde_json::json!({
                    "name": name, "path": path, "error": body,
                }));
            }
        }
    }
    (keys_out, errors_out)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PreviewJson {
    path: Option<PathBuf>,
    wav_base64: Option<String>,
    character: Option<String>,
    settings: Option<serde_json::Value>,
}

#[derive(Debug, Deserialize)]
struct PreviewQuery {
    character: Option<String>,
    settings: Option<String>,
}

fn parse_settings(value: Option<serde_json::Value>) -> Result<Settings, ApiError> {
    let Some(mut value) = value else {
        return Ok(Settings::default());
    };
    if let Some(obj) = value.as_object_mut() {
        // The sidecar's envelope is welcome but not needed.
        obj.remove("format");
        obj.remove("version");
    }
    let settings: Settings =
        serde_json::from_value(value).map_err(|e| bad(format!("settings: {e}")))?;
    settings
        .validate()
        .map_err(|e| bad(format!("settings: {e}")))?;
    Ok(settings)
}

async fn preview(
    State(h): State<Handle>,
    Query(query): Query<PreviewQuery>,
    headers: HeaderMap,
    body: axum::body::Body,
) -> Response {
    let started = Instant::now();
    // A watcher never infers (docs/scale.md): previews go to a host that does.
    if !h.config.claims(&audio2rig_jobs::JobKind::INFER) {
        inc(&h.metrics.preview_errors);
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(serde_json::json!({
                "error": format!(
                    "this daemon does not infer (role {}, kinds without infer); ask a worker's API",
                    h.config.role.as_str()
                )
            })),
        )
            .into_response();
    }
    // A slot before the body is read: bodies in memory are bounded by the slots, not by the
    // clients (four 256 MiB uploads at once would otherwise all be held).
    let Ok(_slot) = h.preview_slots.clone().try_acquire_owned() else {
        inc(&h.metrics.preview_errors);
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            [(header::RETRY_AFTER, "1")],
            axum::Json(serde_json::json!({
                "error": "every preview slot is busy (api.max_previews); try again"
            })),
        )
            .into_response();
    };
    let result = match axum::body::to_bytes(body, MAX_BODY).await {
        Ok(body) => preview_inner(&h, query, &headers, body).await,
        Err(e) => Err(ApiError(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("the body could not be read (at most {MAX_BODY} bytes): {e}"),
        )),
    };
    h.metrics.preview_seconds.observe(started.elapsed());
    match result {
        Ok(r) => {
            inc(&h.metrics.previews);
            r
        }
        Err(e) => {
            inc(&h.metrics.preview_errors);
            info!(target: LOG, status = %e.0, "preview refused: {}", e.1);
            e.into_response()
        }
    }
}

async fn preview_inner(
    h: &Handle,
    query: PreviewQuery,
    headers: &HeaderMap,
    body: Bytes,
) -> Result<Response, ApiError> {
    let is_json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    let (bytes, name, place, character, settings) = if is_json {
        let req: PreviewJson =
            serde_json::from_slice(&body).map_err(|e| bad(format!("the request: {e}")))?;
        let settings = parse_settings(req.settings)?;
        match (req.path, req.wav_base64) {
            (Some(path), None) => {
                let roots = h.config.roots.clone();
                let max = h.config.limits.wav_max_bytes;
                let (root, canonical, bytes) =
                    tokio::task::spawn_blocking(move || read_inside_roots(&roots, &path, max))
                        .await
                        .map_err(|e| {
                            ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())
                        })??;
                (
                    bytes,
                    canonical.clone(),
                    Some((root, canonical)),
                    req.character,
                    settings,
                )
            }
            (None, Some(b64)) => {
                let bytes = base64::engine::general_purpose::STANDARD
                    .decode(b64.trim())
                    .map_err(|e| bad(format!("wav_base64: {e}")))?;
                (
                    bytes,
                    PathBuf::from("(request body)"),
                    None,
                    req.character,
                    settings,
                )
            }
            _ => return Err(bad("give exactly one of \"path\" and \"wav_base64\"")),
        }
    } else {
        if body.is_empty() {
            return Err(bad(
                "send JSON ({\"path\": ...}) or the WAV bytes as the body (Content-Type: audio/wav)",
            ));
        }
        let settings = match query.settings {
            None => Settings::default(),
            Some(text) => parse_settings(Some(
                serde_json::from_str(&text).map_err(|e| bad(format!("settings: {e}")))?,
            ))?,
        };
        (
            body.to_vec(),
            PathBuf::from("(request body)"),
            None,
            query.character,
            settings,
        )
    };
    let character = match character.or_else(|| settings.character.clone()) {
        Some(c) => c,
        None => guess_character(h, place.as_ref())?,
    };
    let Some(config) = h.character(&character).cloned() else {
        return Err(ApiError(
            StatusCode::NOT_FOUND,
            format!("no character {character:?} is configured"),
        ));
    };
    let loaded = h
        .model(&character, None)
        .await
        .map_err(|e| ApiError(StatusCode::SERVICE_UNAVAILABLE, e.to_string()))?;
    if bytes.len() as u64 > h.config.limits.wav_max_bytes {
        return Err(ApiError(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "the WAV is {} bytes, more than limits.wav_max_bytes ({})",
                bytes.len(),
                h.config.limits.wav_max_bytes
            ),
        ));
    }
    let max_seconds = h.config.limits.wav_max_seconds;
    let keys = tokio::task::spawn_blocking(move || {
        let audio = decode_wav_bytes_within(&bytes, &name, max_seconds)
            .map_err(|e| ApiError(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        let sha = sha256_bytes(&bytes);
        let keys = engine::infer(
            &loaded.model,
            &InferRequest {
                character: &config,
                audio: &audio,
                settings: &settings,
                audio_sha256: &sha,
                model: ModelRef {
                    id: loaded.id.clone(),
                    version: loaded.version,
                },
                start_frame: settings.start_frame.unwrap_or(0),
            },
        )
        .map_err(|e| ApiError(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        keys::to_vec(&keys).map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))
    })
    .await
    .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    Ok(([(header::CONTENT_TYPE, "application/json")], keys).into_response())
}

/// The character of a WAV (inside a shot, when `place` is): the shared resolver's
/// [`character::Rules::PREVIEW`].
fn guess_character(h: &Handle, place: Option<&(usize, PathBuf)>) -> Result<String, ApiError> {
    let shot = place.and_then(|(root, path)| {
        let layout = &h.layouts[*root];
        layout
            .parse_drop_dir(path)
            .map(|a| (a.seq, a.shot))
            .or_else(|| layout.parse_publish_dir(path).map(|a| (a.seq, a.shot)))
            .map(|(seq, shot)| {
                let published = h.shot_characters(*root, &seq, &shot);
                (seq, shot, published)
            })
    });
    let clues = character::Clues {
        named: None,
        shot: shot
            .as_ref()
            .map(|(seq, shot, published)| (seq.as_str(), shot.as_str(), published.clone())),
    };
    character::resolve(
        &clues,
        &h.config.characters,
        h.config.default_character.as_deref(),
        character::Rules::PREVIEW,
    )
    .map_err(|why| match why {
        character::Unresolved::Ambiguous {
            seq,
            shot,
            characters,
        } => bad(format!(
            "ambiguous: shot {seq}/{shot} has {}; say which with \"character\"",
            characters.join(" and ")
        )),
        _ => bad("say which character with \"character\""),
    })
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
