//! The file formats: our JSON formats (`audio2rig-anim`, `-publish`, `-keys`, the `-settings`
//! sidecar; a contract, docs/design.md "Data formats", documented with examples in docs/formats.md;
//! and the daemon's `-error` files, docs/daemon.md) and the inputs and exports around them (NumPy
//! `.npy`, Live Link Face CSV, Maya `.anim`).
//!
//! Every reader has `read(path)` plus `from_slice(bytes, name)` / `from_str(text, name)` for bytes
//! that arrive without a file (HTTP); `name` only labels the errors. Every error says which file
//! and what is wrong with it. Every writer validates first and writes atomically (temp file in the
//! same folder, fsync, rename), so a reader never sees half a file.

pub mod anim;
pub mod error;
mod json;
pub mod keys;
pub mod livelink;
pub mod maya_anim;
pub mod npy;
pub mod publish;
pub mod settings;
pub mod units;

use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

use crate::curve::Key;
use crate::{Error, Result};

/// Writes `bytes` to `path` so that `path` holds either its old content or all of the new: a temp
/// file in the same folder (a rename across file systems is not atomic), fsync, rename, then fsync
/// of the folder so the rename itself survives a crash.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |file| file.write_all(bytes))
}

/// Copies `from` to `to` atomically (as [`write_atomic`]), streaming rather than reading it whole.
pub fn copy_atomic(from: &Path, to: &Path) -> Result<()> {
    let mut source = File::open(from).map_err(|e| Error::io(from, e))?;
    write_atomic_with(to, |file| std::io::copy(&mut source, file).map(drop))
}

fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut File) -> std::io::Result<()>,
) -> Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| Error::format(path, "cannot write: the path names no file"))?;
    let temp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut file = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp)?;
        fill(&mut file)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&temp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&temp);
        return Err(Error::io(path, e));
    }
    sync_dir(&dir);
    Ok(())
}

/// Best effort: some file systems (and Windows) cannot fsync a folder; the data itself is synced.
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Err(e) = File::open(dir).and_then(|d| d.sync_all()) {
        tracing::debug!(dir = %dir.display(), error = %e, "could not fsync the folder");
    }
    #[cfg(not(unix))]
    let _ = dir;
}

/// The sha256 of a file's content, lower-case hex (the form `publish.json` stores).
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex::encode(hasher.finalize()))
}

/// The sha256 of bytes, lower-case hex.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Reads a whole file, naming it in the error.
fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| Error::io(path, e))
}

/// `what` must be a finite number; NaN and infinities are named as such.
fn check_finite(value: f64, what: impl FnOnce() -> String) -> std::result::Result<(), String> {
    if value.is_nan() {
        Err(format!("{} is NaN", what()))
    } else if value.is_infinite() {
        Err(format!("{} is infinite ({value})", what()))
    } else {
        Ok(())
    }
}

/// Keys must be finite and in strictly increasing frame order (the Hermite evaluation needs it).
fn check_keys(keys: &[Key], owner: &str) -> std::result::Result<(), String> {
    for (i, k) in keys.iter().enumerate() {
        check_finite(k.frame, || format!("{owner}: keys[{i}].frame"))?;
        check_finite(k.value, || format!("{owner}: keys[{i}].value"))?;
        check_finite(k.in_slope, || format!("{owner}: keys[{i}].in_slope"))?;
        check_finite(k.out_slope, || format!("{owner}: keys[{i}].out_slope"))?;
    }
    for (i, pair) in keys.windows(2).enumerate() {
        let (a, b) = (pair[0].frame, pair[1].frame);
        if b == a {
            return Err(format!(
                "{owner}: keys[{i}] and keys[{}] are both at frame {a} (duplicate frame)",
                i + 1
            ));
        }
        if b < a {
            return Err(format!(
                "{owner}: keys out of frame order: keys[{}] at frame {b} comes after keys[{i}] at frame {a}",
                i + 1
            ));
        }
    }
    Ok(())
}

/// Channel names are `node.attribute` without namespace (docs/design.md, "Data formats"); they also
/// become tokens of a Maya `.anim` file, so no whitespace or `;{}`.
fn check_channel_name(name: &str) -> std::result::Result<(), String> {
    let bad = |why: &str| Err(format!("channel name {name:?} {why}"));
    if name.is_empty() {
        return Err("a channel has an empty name".into());
    }
    if name
        .chars()
        .any(|c| c.is_whitespace() || c.is_control() || matches!(c, ';' | '{' | '}' | '"'))
    {
        return bad("contains whitespace or one of ;{}\"");
    }
    if name.contains(':') {
        return bad("has a namespace; channel names are node.attribute without namespace");
    }
    match name.split_once('.') {
        Some((node, attr)) if !node.is_empty() && !attr.is_empty() => Ok(()),
        _ => bad("is not of the form node.attribute"),
    }
}

/// Channel names must be unique within a file.
fn check_unique_names<'a>(
    names: impl IntoIterator<Item = &'a str>,
) -> std::result::Result<(), String> {
    let mut seen = std::collections::HashSet::new();
    for name in names {
        if !seen.insert(name) {
            return Err(format!(
                "channel {name:?} appears twice (duplicate channel name)"
            ));
        }
    }
    Ok(())
}

/// Emotion weights: finite and not negative.
fn check_weights(
    weights: &std::collections::BTreeMap<String, f64>,
    owner: &str,
) -> std::result::Result<(), String> {
    for (name, &w) in weights {
        if name.trim().is_empty() {
            return Err(format!("{owner}: an emotion has an empty name"));
        }
        check_finite(w, || format!("{owner}: weight of {name:?}"))?;
        if w < 0.0 {
            return Err(format!("{owner}: weight of {name:?} is negative ({w})"));
        }
    }
    Ok(())
}

/// The frame rate must be a number within the limits (1-240 fps, `crate::limits`).
fn check_fps(fps: f64) -> std::result::Result<(), String> {
    crate::limits::check_fps(fps, "fps")
}

/// `start_frame..=end_frame` must not be empty, nor longer than 24 h at `fps`.
fn check_range(start_frame: i64, end_frame: i64, fps: f64) -> std::result::Result<(), String> {
    if end_frame < start_frame {
        return Err(format!(
            "end_frame {end_frame} is before start_frame {start_frame}"
        ));
    }
    crate::limits::check_frame_range(start_frame, end_frame, fps)
}
