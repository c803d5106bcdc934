//! `POST /preview`: keys for a WAV, straight from the API (a path inside the roots, the WAV in
//! base64, or its bytes as the body), a few at a time.

use std::path::{Path, PathBuf};
use std::time::Instant;

use audio2rig_core::audio::decode_wav_bytes_within;
use audio2rig_core::formats::keys::{self, ModelRef};
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::formats::sha256_bytes;
use axum::body::Bytes;
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use base64::Engine as _;
use serde::Deserialize;
use tracing::info;

use super::{ApiError, LOG, MAX_BODY, bad};
use crate::service::confine::{self, ConfineError};
use crate::service::engine::{self, InferRequest};
use crate::service::prometheus::inc;
use crate::service::state::Handle;
use crate::show::character;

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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PreviewJson {
    path: Option<PathBuf>,
    wav_base64: Option<String>,
    character: Option<String>,
    settings: Option<serde_json::Value>,
}

#[derive(Debug, Deserialize)]
pub(super) struct PreviewQuery {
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

pub(super) async fn preview(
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
    let speaker = match character.or_else(|| settings.character.clone()) {
        Some(c) => c,
        None => guess_character(h, place.as_ref())?,
    };
    let (resolved, config) = serving(h, &speaker)?;
    let loaded = h
        .model(&resolved.model, None)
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
                member: resolved.member(),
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

/// The model that keys `speaker` and its character's config (a cast's member is keyed by the
/// cast's model, told which member speaks); 404 for a name no config serves.
fn serving(
    h: &Handle,
    speaker: &str,
) -> Result<(character::Resolved, audio2rig_core::character::Character), ApiError> {
    let Some((_, config)) = h.serving(speaker) else {
        return Err(ApiError(
            StatusCode::NOT_FOUND,
            format!(
                "no character {speaker:?} is configured (the characters and cast members are: \
                 {})",
                character::speakers(&h.config.characters).join(", ")
            ),
        ));
    };
    let resolved = character::Resolved::of(&h.config.characters, speaker);
    Ok((resolved, config.clone()))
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
    .map(|r| r.speaker)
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
