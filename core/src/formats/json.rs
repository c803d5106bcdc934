//! The envelope all our JSON formats share: `"format"` and `"version"` first, checked before the
//! body so that a file of another kind or a newer version gets that error rather than a confusing
//! one about some field. Unknown fields are ignored (see docs/formats.md: a writer may add optional
//! fields without a new version; a change old readers would misread needs one).

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The format names we write, to tell a user which of ours a wrong file is.
const KNOWN: [&str; 4] = [
    "audio2rig-anim",
    "audio2rig-publish",
    "audio2rig-keys",
    "audio2rig-settings",
];

#[derive(Deserialize)]
struct Head {
    format: Option<serde_json::Value>,
    version: Option<serde_json::Value>,
}

/// One of our JSON formats: its envelope, how it is laid out, and what it requires beyond what
/// serde's types do.
pub(crate) trait JsonFormat: Serialize + DeserializeOwned {
    const FORMAT: &'static str;
    const VERSION: u64;
    /// Indented, for the small files people read (keys, publish, settings); anim files with
    /// thousands of samples stay compact.
    const PRETTY: bool;

    /// Everything the format requires that serde's types do not (the reason when not).
    fn check_content(&self) -> std::result::Result<(), String>;
}

/// Reads and checks a file of format `T`, naming it in every error.
pub(crate) fn read<T: JsonFormat>(path: &Path) -> Result<T> {
    from_slice(&super::read_bytes(path)?, path)
}

/// Parses and checks bytes of format `T`; `name` labels the errors.
pub(crate) fn from_slice<T: JsonFormat>(bytes: &[u8], name: &Path) -> Result<T> {
    let value: T = parse(bytes, name, T::FORMAT, T::VERSION)?;
    value
        .check_content()
        .map_err(|reason| Error::format(name, reason))?;
    Ok(value)
}

/// The file's bytes, once `value` is checked.
pub(crate) fn encode<T: JsonFormat>(value: &T) -> Result<Vec<u8>> {
    value
        .check_content()
        .map_err(|reason| Error::Invalid(format!("invalid {}: {reason}", T::FORMAT)))?;
    to_vec(value, T::FORMAT, T::VERSION, T::PRETTY)
}

/// Checks `value` and writes it to `path` atomically (an error names the file).
pub(crate) fn write<T: JsonFormat>(path: &Path, value: &T) -> Result<()> {
    value
        .check_content()
        .map_err(|reason| Error::format(path, format!("refusing to write: {reason}")))?;
    super::write_atomic(path, &to_vec(value, T::FORMAT, T::VERSION, T::PRETTY)?)
}

/// Parses one of our JSON files: checks the envelope, then the body into `T`, with the path of a
/// bad field in the message (`channels[2].keys[0].frame: invalid type ...`).
fn parse<T: DeserializeOwned>(bytes: &[u8], name: &Path, format: &str, version: u64) -> Result<T> {
    let fail = |reason: String| Error::format(name, reason);
    // serde would read a JSON array positionally into `Head`; only an object is one of our files.
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if first.is_some_and(|&b| b != b'{') {
        return Err(fail(format!(
            "not an {format} file: expected a JSON object"
        )));
    }
    let head: Head = serde_json::from_slice(bytes).map_err(|e| {
        if e.is_data() {
            fail(format!(
                "not an {format} file: expected a JSON object ({e})"
            ))
        } else {
            fail(format!("not valid JSON: {e}"))
        }
    })?;
    match head.format {
        None => return Err(fail(format!("missing \"format\" (expected \"{format}\")"))),
        Some(serde_json::Value::String(f)) if f == format => {}
        Some(serde_json::Value::String(f)) if KNOWN.contains(&f.as_str()) => {
            return Err(fail(format!("this is an {f} file, expected {format}")));
        }
        Some(other) => {
            return Err(fail(format!(
                "\"format\" is {other}, expected \"{format}\""
            )));
        }
    }
    let found = match head.version {
        None => {
            return Err(fail(format!(
                "missing \"version\" (this audio2rig reads {format} version {version})"
            )));
        }
        Some(v) => v,
    };
    match found.as_u64() {
        Some(v) if v == version => {}
        Some(v) if v > version => {
            return Err(fail(format!(
                "{format} version {v} was written by a newer audio2rig (this one reads version {version}); \
                 upgrade audio2rig"
            )));
        }
        _ => return Err(fail(format!("\"version\" is {found}, expected {version}"))),
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let body: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        if path.is_empty() || path == "." {
            fail(e.into_inner().to_string())
        } else {
            fail(format!("{path}: {}", e.into_inner()))
        }
    })?;
    de.end().map_err(|e| fail(format!("not valid JSON: {e}")))?;
    Ok(body)
}

#[derive(Serialize)]
struct Envelope<'a, T> {
    format: &'a str,
    version: u64,
    #[serde(flatten)]
    body: &'a T,
}

/// Serialises `body` with the envelope in front, indented when `pretty`.
fn to_vec<T: Serialize>(body: &T, format: &str, version: u64, pretty: bool) -> Result<Vec<u8>> {
    let envelope = Envelope {
        format,
        version,
        body,
    };
    let mut bytes = if pretty {
        serde_json::to_vec_pretty(&envelope)
    } else {
        serde_json::to_vec(&envelope)
    }
    .map_err(|e| Error::Invalid(format!("cannot serialise {format}: {e}")))?;
    bytes.push(b'\n');
    Ok(bytes)
}
