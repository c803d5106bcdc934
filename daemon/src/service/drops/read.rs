//! Reading a drop that held still: its WAV and sidecar, inside the roots and within the limits,
//! checked unchanged since they were seen, the WAV decoded and the settings parsed.

use std::path::{Path, PathBuf};

use audio2rig_core::audio::decode_wav_bytes_within;
use audio2rig_core::formats::settings::{self, Settings};
use audio2rig_core::formats::sha256_bytes;

use super::{MAX_SIDECAR_BYTES, Sig, signature};
use crate::service::config::LimitsConfig;
use crate::service::confine::{self, ConfineError};
use crate::show::layout;

pub(crate) struct ReadOk {
    pub(super) wav_sha256: String,
    pub(super) settings: Settings,
    pub(super) settings_sha256: String,
}

pub(crate) enum Read {
    Ok(Box<ReadOk>),
    /// Size or mtime moved while reading.
    Changed,
    BadWav(String),
    BadSettings(String),
    /// Outside the roots, not a regular file, or beyond a limit: refused, with the help text.
    Refused(String, &'static str),
}

pub(crate) const HELP_INSIDE: &str = "The daemon reads only files inside its roots: copy the WAV (and its \
                           .json) itself into in/, not a link to it, and drop it again.";

pub(crate) fn refused(what: &str, e: ConfineError) -> Read {
    let help = match e {
        ConfineError::TooLarge { .. } => {
            "Export a shorter WAV (or ask for the daemon's limits.wav_max_bytes to be raised) \
             and drop it again."
        }
        _ => HELP_INSIDE,
    };
    Read::Refused(format!("the {what} is refused: {e}"), help)
}

pub(super) fn read_drop(roots: &[PathBuf], limits: &LimitsConfig, wav: &Path, sig: Sig) -> Read {
    let bytes = match confine::read_file(
        roots,
        wav,
        limits.wav_max_bytes,
        "a WAV (limits.wav_max_bytes)",
    ) {
        Ok(b) => b,
        Err(e) if e.is_refusal() => return refused("WAV", e),
        Err(e) => return Read::BadWav(e.to_string()),
    };
    let sidecar = layout::settings_path(wav);
    let side_bytes = if sig.sidecar.is_some() {
        match confine::read_file(roots, &sidecar, MAX_SIDECAR_BYTES, "a settings sidecar") {
            Ok(b) => Some(b),
            Err(e) if e.is_refusal() => return refused("settings sidecar", e),
            Err(_) => return Read::Changed,
        }
    } else {
        None
    };
    if signature(wav) != Some(sig) {
        return Read::Changed;
    }
    if let Err(e) = decode_wav_bytes_within(&bytes, wav, limits.wav_max_seconds) {
        return Read::BadWav(e.to_string());
    }
    let (settings, settings_sha256) = match side_bytes {
        None => (Settings::default(), "none".to_string()),
        Some(b) => match settings::from_slice(&b, &sidecar) {
            Ok(s) => (s, sha256_bytes(&b)),
            Err(e) => return Read::BadSettings(e.to_string()),
        },
    };
    Read::Ok(Box::new(ReadOk {
        wav_sha256: sha256_bytes(&bytes),
        settings,
        settings_sha256,
    }))
}
