//! The error file `<name>.error.json` (format `audio2rig-error`, version 1) that the daemon writes
//! in a shot's `audio2rig/out/` in place of the key file of a drop it could not key: what went
//! wrong, what the animator can do about it, and whether the daemon retries by itself
//! (docs/daemon.md, "Drops"). `GET /results` serves it and the Maya hooks show it; the key file
//! that later succeeds removes it.
//!
//! ```json
//! {
//!   "format": "audio2rig-error",
//!   "version": 1,
//!   "message": "the WAV cannot be read: ...",
//!   "help": "Export the WAV again and drop it again.",
//!   "retry": "fix and drop again",
//!   "wav": "line1.wav",
//!   "character": "shirley",
//!   "at": "2024-05-01T10:00:00Z"
//! }
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::json::{self, JsonFormat};
use crate::{Error, Result};

pub const FORMAT: &str = "audio2rig-error";
pub const VERSION: u64 = 1;

/// Whether the drop is keyed again by itself (`"retry"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Retry {
    /// Nothing to do: the daemon keys the drop as soon as it can (it waits for its character's
    /// first model).
    #[serde(rename = "automatic")]
    Automatic,
    /// Fix what the message says, then drop the WAV again.
    #[serde(rename = "fix and drop again")]
    FixAndDropAgain,
}

/// What went wrong with a drop, and what to do about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReport {
    pub message: String,
    /// What the animator can do about it.
    pub help: String,
    pub retry: Retry,
    /// The dropped WAV's file name.
    pub wav: String,
    /// The character it was (to be) keyed for, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub character: Option<String>,
}

/// An error file as read: the report, and when it was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorFile {
    #[serde(flatten)]
    pub report: ErrorReport,
    /// RFC 3339, UTC.
    pub at: String,
}

impl JsonFormat for ErrorFile {
    const FORMAT: &'static str = FORMAT;
    const VERSION: u64 = VERSION;
    const PRETTY: bool = true;

    fn check_content(&self) -> std::result::Result<(), String> {
        Ok(())
    }
}

/// The file's bytes for `report` written at `at` (RFC 3339): indented JSON, the envelope first,
/// then the report's fields and `at`, without a final newline (as the daemon has always written
/// it).
pub fn to_vec(report: &ErrorReport, at: &str) -> Result<Vec<u8>> {
    #[derive(Serialize)]
    struct Envelope<'a> {
        format: &'static str,
        version: u64,
        #[serde(flatten)]
        report: &'a ErrorReport,
        at: &'a str,
    }
    serde_json::to_vec_pretty(&Envelope {
        format: FORMAT,
        version: VERSION,
        report,
        at,
    })
    .map_err(|e| Error::Invalid(format!("cannot serialise {FORMAT}: {e}")))
}

/// Reads and checks an error file.
pub fn read(path: &Path) -> Result<ErrorFile> {
    json::read(path)
}

/// Parses and checks an error file's bytes; `name` labels the errors.
pub fn from_slice(bytes: &[u8], name: &Path) -> Result<ErrorFile> {
    json::from_slice(bytes, name)
}

/// Whether a JSON value is one of ours: an object of format `audio2rig-error`, whatever else it
/// holds (`GET /results` serves such a value as it is, and nothing else as an error file).
pub fn is_error_file(value: &serde_json::Value) -> bool {
    value.get("format").and_then(|f| f.as_str()) == Some(FORMAT)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(character: Option<&str>) -> ErrorReport {
        ErrorReport {
            message: "the WAV cannot be read: not a RIFF file".into(),
            help: "Export the WAV again and drop it again.".into(),
            retry: Retry::FixAndDropAgain,
            wav: "line1.wav".into(),
            character: character.map(String::from),
        }
    }

    /// The bytes on disk, exactly: the envelope first, the fields in this order, no newline.
    #[test]
    fn the_bytes_are_the_daemons() {
        let bytes = to_vec(&report(Some("shirley")), "2024-05-01T10:00:00Z").unwrap();
        assert_eq!(
            String::from_utf8(bytes).unwrap(),
            "{\n  \"format\": \"audio2rig-error\",\n  \"version\": 1,\n  \"message\": \"the WAV \
             cannot be read: not a RIFF file\",\n  \"help\": \"Export the WAV again and drop it \
             again.\",\n  \"retry\": \"fix and drop again\",\n  \"wav\": \"line1.wav\",\n  \
             \"character\": \"shirley\",\n  \"at\": \"2024-05-01T10:00:00Z\"\n}"
        );
        let waiting = ErrorReport {
            retry: Retry::Automatic,
            ..report(None)
        };
        let text = String::from_utf8(to_vec(&waiting, "2024-05-01T10:00:00Z").unwrap()).unwrap();
        assert!(text.contains("\"retry\": \"automatic\""), "{text}");
        assert!(!text.contains("character"), "no character, no key: {text}");
    }

    #[test]
    fn reads_back_and_tells_its_own_from_others() {
        let bytes = to_vec(&report(Some("shirley")), "2024-05-01T10:00:00Z").unwrap();
        let file = from_slice(&bytes, Path::new("line1.error.json")).unwrap();
        assert_eq!(file.report, report(Some("shirley")));
        assert_eq!(file.at, "2024-05-01T10:00:00Z");
        let value: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert!(is_error_file(&value));
        assert!(!is_error_file(
            &serde_json::json!({"error": "no active model"})
        ));
        assert!(!is_error_file(
            &serde_json::json!({"format": "audio2rig-keys"})
        ));
        assert!(!is_error_file(&serde_json::json!(["audio2rig-error"])));
        let e = from_slice(
            br#"{"format": "audio2rig-keys", "version": 1}"#,
            Path::new("x.error.json"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("x.error.json") && e.contains(FORMAT), "{e}");
    }
}
