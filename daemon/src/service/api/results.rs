//! `GET /results/{seq}/{shot}`: a shot's key files and error files.

use std::path::PathBuf;

use audio2rig_core::formats::{error, keys};
use axum::extract::{Path as UrlPath, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use super::{ApiError, bad};
use crate::service::confine;
use crate::service::state::Handle;

fn plain_name(s: &str) -> bool {
    !s.is_empty() && s != "." && s != ".." && !s.contains(['/', '\\', '\0'])
}

pub(super) async fn results(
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
                    .filter(error::is_error_file);
                errors_out.push(serde_json::json!({
                    "name": name, "path": path, "error": body,
                }));
            }
        }
    }
    (keys_out, errors_out)
}
