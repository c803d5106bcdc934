//! The checks before any route: the Host header (loopback only, unless `api.allow_remote`), the
//! bearer token (with `api.token`) and a POST's content type (none a web page may send without a
//! CORS preflight); then the whole request within `api.request_timeout`.

use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::ApiError;
use crate::service::prometheus::inc;
use crate::service::state::Handle;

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
pub(super) async fn guard(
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
