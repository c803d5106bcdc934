//! The folder conventions (docs/design.md, "Folders"), configurable by patterns, and writing a
//! publish folder.
//!
//! ```text
//! <root>/<seq>/<shot>/publish/anim/<character>/v<NNN>/{publish.json,anim.json,audio.wav}
//! <root>/<seq>/<shot>/audio2rig/in/<name>.wav  (+ <name>.json settings)
//! <root>/<seq>/<shot>/audio2rig/out/<name>.keys.json  (+ <name>.anim, or <name>.error.json)
//! ```
//!
//! A pattern is a path relative to the root with `{seq}`, `{shot}`, `{character}` and `{version}`
//! placeholders; a placeholder matches part of one folder name, never a `/`. `{version}` is written
//! with at least three digits (`v003`).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Component, Path, PathBuf};
use std::time::SystemTime;

use audio2rig_core::formats::{self, anim, anim::Anim, publish, publish::Publish};
use serde::{Deserialize, Serialize};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::layout";

pub const PUBLISH_FILE: &str = "publish.json";
pub const ANIM_FILE: &str = "anim.json";
pub const AUDIO_FILE: &str = "audio.wav";

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LayoutError {
    /// Published versions are immutable.
    #[error("{}: this version is already published; published versions are immutable, publish a new version", .path.display())]
    VersionExists { path: PathBuf },
    /// A folder of this version exists without publish.json: an interrupted publish, or one being
    /// written right now.
    #[error("{}: this version's folder exists without publish.json (an interrupted or running publish); remove it or publish a new version", .path.display())]
    VersionIncomplete { path: PathBuf },
    #[error("bad folder pattern {pattern:?}: {reason}")]
    Pattern { pattern: String, reason: String },
    #[error(
        "bad {what} {value:?}: it becomes a folder name, so it must be non-empty with no / or \\"
    )]
    Name { what: &'static str, value: String },
    #[error(transparent)]
    Core(#[from] audio2rig_core::Error),
}

pub type Result<T, E = LayoutError> = std::result::Result<T, E>;

/// The folder patterns, relative to the root.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Patterns {
    /// One published version.
    pub publish: String,
    /// Where animators drop WAVs.
    pub drops: String,
    /// Where results are written.
    pub results: String,
}

impl Default for Patterns {
    fn default() -> Self {
        Patterns {
            publish: "{seq}/{shot}/publish/anim/{character}/v{version}".into(),
            drops: "{seq}/{shot}/audio2rig/in".into(),
            results: "{seq}/{shot}/audio2rig/out".into(),
        }
    }
}

/// Where a publish version lives, as its folder path says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublishAddress {
    pub seq: String,
    pub shot: String,
    pub character: String,
    pub version: u32,
}

/// A shot's place in the tree, as a drop or result folder says; a pattern without `{seq}` or
/// `{shot}` leaves that part empty.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShotAddress {
    pub seq: String,
    pub shot: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub root: PathBuf,
    patterns: Patterns,
    publish: Vec<Vec<Piece>>,
    drops: Vec<Vec<Piece>>,
    results: Vec<Vec<Piece>>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Piece {
    Text(String),
    Var(Var),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Var {
    Seq,
    Shot,
    Character,
    Version,
}

impl Layout {
    /// The default folders (docs/design.md, "Folders") under `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        // The default patterns are valid; parsing them cannot fail.
        Self::with_patterns(root, Patterns::default())
            .unwrap_or_else(|_| unreachable!("default patterns parse"))
    }

    pub fn with_patterns(root: impl Into<PathBuf>, patterns: Patterns) -> Result<Self> {
        let publish = parse_pattern(&patterns.publish)?;
        let drops = parse_pattern(&patterns.drops)?;
        let results = parse_pattern(&patterns.results)?;
        let vars = |p: &[Vec<Piece>]| -> Vec<Var> {
            p.iter()
                .flatten()
                .filter_map(|x| {
                    if let Piece::Var(v) = x {
                        Some(*v)
                    } else {
                        None
                    }
                })
                .collect()
        };
        let bad = |pattern: &str, reason: &str| LayoutError::Pattern {
            pattern: pattern.into(),
            reason: reason.into(),
        };
        for var in [Var::Seq, Var::Shot, Var::Character, Var::Version] {
            if !vars(&publish).contains(&var) {
                return Err(bad(
                    &patterns.publish,
                    "the publish pattern needs {seq}, {shot}, {character} and {version}",
                ));
            }
        }
        let last = publish.last().map(Vec::as_slice).unwrap_or_default();
        if !last.contains(&Piece::Var(Var::Version))
            || vars(&publish[..publish.len() - 1]).contains(&Var::Version)
            || last
                .iter()
                .any(|p| matches!(p, Piece::Var(v) if *v != Var::Version))
        {
            return Err(bad(
                &patterns.publish,
                "{version} must be in the last folder name, alone among the placeholders",
            ));
        }
        for (p, text) in [(&drops, &patterns.drops), (&results, &patterns.results)] {
            if vars(p)
                .iter()
                .any(|v| matches!(v, Var::Character | Var::Version))
            {
                return Err(bad(
                    text,
                    "drop and result folders can use {seq} and {shot} only",
                ));
            }
        }
        Ok(Layout {
            root: root.into(),
            patterns,
            publish,
            drops,
            results,
        })
    }

    pub fn patterns(&self) -> &Patterns {
        &self.patterns
    }

    /// `<root>/<seq>/<shot>/publish/anim/<character>/v<NNN>`.
    pub fn publish_dir(&self, seq: &str, shot: &str, character: &str, version: u32) -> PathBuf {
        self.render(&self.publish, seq, shot, character, Some(version))
    }

    /// The folder holding a character's versions of a shot (`.../publish/anim/<character>`).
    pub fn versions_dir(&self, seq: &str, shot: &str, character: &str) -> PathBuf {
        self.render(
            &self.publish[..self.publish.len() - 1],
            seq,
            shot,
            character,
            None,
        )
    }

    /// `<root>/<seq>/<shot>/audio2rig/in`.
    pub fn drop_dir(&self, seq: &str, shot: &str) -> PathBuf {
        self.render(&self.drops, seq, shot, "", None)
    }

    /// `<root>/<seq>/<shot>/audio2rig/out`.
    pub fn result_dir(&self, seq: &str, shot: &str) -> PathBuf {
        self.render(&self.results, seq, shot, "", None)
    }

    fn render(
        &self,
        pattern: &[Vec<Piece>],
        seq: &str,
        shot: &str,
        character: &str,
        version: Option<u32>,
    ) -> PathBuf {
        let mut path = self.root.clone();
        for component in pattern {
            let mut name = String::new();
            for piece in component {
                match piece {
                    Piece::Text(t) => name.push_str(t),
                    Piece::Var(Var::Seq) => name.push_str(seq),
                    Piece::Var(Var::Shot) => name.push_str(shot),
                    Piece::Var(Var::Character) => name.push_str(character),
                    Piece::Var(Var::Version) => {
                        name.push_str(&format!("{:03}", version.unwrap_or(0)))
                    }
                }
            }
            path.push(name);
        }
        path
    }

    /// The address of a publish version folder (or of a file in it), if it fits the pattern.
    pub fn parse_publish_dir(&self, path: &Path) -> Option<PublishAddress> {
        let vars = self.match_path(&self.publish, path)?;
        let get = |v: Var| vars.get(&var_key(v)).cloned();
        Some(PublishAddress {
            seq: get(Var::Seq)?,
            shot: get(Var::Shot)?,
            character: get(Var::Character)?,
            version: get(Var::Version)?.parse().ok()?,
        })
    }

    /// The shot of a drop folder (or of a WAV in it), if it fits the pattern.
    pub fn parse_drop_dir(&self, path: &Path) -> Option<ShotAddress> {
        let vars = self.match_path(&self.drops, path)?;
        Some(ShotAddress {
            seq: vars.get("seq").cloned().unwrap_or_default(),
            shot: vars.get("shot").cloned().unwrap_or_default(),
        })
    }

    /// The shot of a result folder (or of a file in it), if it fits the pattern.
    pub fn parse_result_dir(&self, path: &Path) -> Option<ShotAddress> {
        let vars = self.match_path(&self.results, path)?;
        Some(ShotAddress {
            seq: vars.get("seq").cloned().unwrap_or_default(),
            shot: vars.get("shot").cloned().unwrap_or_default(),
        })
    }

    /// Matches `path` (or its folder, when it names a file one level below) against a pattern.
    fn match_path(&self, pattern: &[Vec<Piece>], path: &Path) -> Option<BTreeMap<String, String>> {
        let rel = path.strip_prefix(&self.root).ok()?;
        let names: Vec<String> = rel
            .components()
            .map(|c| match c {
                Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
                _ => None,
            })
            .collect::<Option<_>>()?;
        let names = match names.len() {
            n if n == pattern.len() => &names[..],
            n if n == pattern.len() + 1 => &names[..n - 1],
            _ => return None,
        };
        let mut vars = BTreeMap::new();
        for (component, name) in pattern.iter().zip(names) {
            if !match_component(component, name, &mut vars) {
                return None;
            }
        }
        Some(vars)
    }

    /// The versions present for a shot and character (complete or not), ascending.
    pub fn versions(&self, seq: &str, shot: &str, character: &str) -> Result<Vec<u32>> {
        let dir = self.versions_dir(seq, shot, character);
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(audio2rig_core::Error::io(&dir, e).into()),
        };
        let last = self.publish.last().map(Vec::as_slice).unwrap_or_default();
        let mut versions = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| audio2rig_core::Error::io(&dir, e))?;
            let mut vars = BTreeMap::new();
            let name = entry.file_name().to_string_lossy().into_owned();
            if entry.path().is_dir()
                && match_component(last, &name, &mut vars)
                && let Some(v) = vars.get("version").and_then(|v| v.parse::<u32>().ok())
            {
                versions.push(v);
            }
        }
        versions.sort_unstable();
        Ok(versions)
    }

    /// The versions with a publish.json, ascending.
    pub fn complete_versions(&self, seq: &str, shot: &str, character: &str) -> Result<Vec<u32>> {
        let mut versions = self.versions(seq, shot, character)?;
        versions.retain(|&v| {
            self.publish_dir(seq, shot, character, v)
                .join(PUBLISH_FILE)
                .is_file()
        });
        Ok(versions)
    }

    /// One more than the highest version present (1 for the first).
    pub fn next_version(&self, seq: &str, shot: &str, character: &str) -> Result<u32> {
        Ok(self
            .versions(seq, shot, character)?
            .last()
            .map_or(1, |v| v + 1))
    }
}

fn var_key(v: Var) -> String {
    match v {
        Var::Seq => "seq",
        Var::Shot => "shot",
        Var::Character => "character",
        Var::Version => "version",
    }
    .to_string()
}

fn parse_pattern(pattern: &str) -> Result<Vec<Vec<Piece>>> {
    let bad = |reason: &str| LayoutError::Pattern {
        pattern: pattern.into(),
        reason: reason.into(),
    };
    if pattern.starts_with('/') || pattern.starts_with('\\') {
        return Err(bad("must be relative to the root"));
    }
    let mut components = Vec::new();
    for part in pattern.split(['/', '\\']).filter(|p| !p.is_empty()) {
        if part == "." || part == ".." {
            return Err(bad("no . or .. folders"));
        }
        let mut pieces = Vec::new();
        let mut rest = part;
        while let Some(open) = rest.find('{') {
            if open > 0 {
                pieces.push(Piece::Text(rest[..open].to_string()));
            }
            let close = rest[open..].find('}').ok_or_else(|| bad("unclosed {"))? + open;
            let var = match &rest[open + 1..close] {
                "seq" => Var::Seq,
                "shot" => Var::Shot,
                "character" => Var::Character,
                "version" => Var::Version,
                other => return Err(bad(&format!("unknown placeholder {{{other}}}"))),
            };
            if matches!(pieces.last(), Some(Piece::Var(_))) {
                return Err(bad("two placeholders need text between them"));
            }
            pieces.push(Piece::Var(var));
            rest = &rest[close + 1..];
        }
        if rest.contains('}') {
            return Err(bad("unmatched }"));
        }
        if !rest.is_empty() {
            pieces.push(Piece::Text(rest.to_string()));
        }
        components.push(pieces);
    }
    if components.is_empty() {
        return Err(bad("empty pattern"));
    }
    Ok(components)
}

/// Matches one folder name; a placeholder takes at least one character (digits only for
/// `{version}`), and one that appears twice must agree.
fn match_component(pieces: &[Piece], name: &str, vars: &mut BTreeMap<String, String>) -> bool {
    match pieces.split_first() {
        None => name.is_empty(),
        Some((Piece::Text(t), rest)) => name
            .strip_prefix(t.as_str())
            .is_some_and(|r| match_component(rest, r, vars)),
        Some((Piece::Var(_), _)) if name.is_empty() => false,
        Some((Piece::Var(v), rest)) => {
            let key = var_key(*v);
            // Try every split point; names are short.
            for (end, _) in name
                .char_indices()
                .skip(1)
                .chain(std::iter::once((name.len(), ' ')))
            {
                let value = &name[..end];
                if *v == Var::Version && !value.bytes().all(|b| b.is_ascii_digit()) {
                    break;
                }
                if vars.get(&key).is_some_and(|old| old != value) {
                    continue;
                }
                let mut trial = vars.clone();
                trial.insert(key.clone(), value.to_string());
                if match_component(rest, &name[end..], &mut trial) {
                    *vars = trial;
                    return true;
                }
            }
            false
        }
    }
}

// A drop's result files, named after its WAV's stem `<name>` (docs/formats.md): the names below
// are the one home of these spellings; the `_path` functions put them in a result folder, the
// `_stem` ones read a file name back.
const KEYS_SUFFIX: &str = ".keys.json";
const MAYA_ANIM_SUFFIX: &str = ".anim";
const SELECTION_MEL_SUFFIX: &str = ".mel";
const ERROR_SUFFIX: &str = ".error.json";

/// `<name>.keys.json`: the result of a drop.
pub fn keys_file(name: &str) -> String {
    format!("{name}{KEYS_SUFFIX}")
}

/// `<name>.anim`: the Maya export beside the key file.
pub fn maya_anim_file(name: &str) -> String {
    format!("{name}{MAYA_ANIM_SUFFIX}")
}

/// `<name>.v<NNN>.keys.json`: version NNN of a drop's result; the newest is also
/// `<name>.keys.json`.
pub fn keys_version_file(name: &str, version: u32) -> String {
    keys_file(&format!("{name}.v{version:03}"))
}

/// `<name>.v<NNN>.anim`: the Maya export of version NNN.
pub fn maya_anim_version_file(name: &str, version: u32) -> String {
    maya_anim_file(&format!("{name}.v{version:03}"))
}

/// `<name>.mel`: selects the nodes of `<name>.anim` in its row order, for File > Import.
pub fn selection_mel_file(name: &str) -> String {
    format!("{name}{SELECTION_MEL_SUFFIX}")
}

/// `<name>.error.json`: why a drop failed.
pub fn error_file(name: &str) -> String {
    format!("{name}{ERROR_SUFFIX}")
}

/// `<dir>/<name>.keys.json`: the result of a drop.
pub fn keys_path(result_dir: &Path, name: &str) -> PathBuf {
    result_dir.join(keys_file(name))
}

/// `<dir>/<name>.anim`: the Maya export beside the key file.
pub fn maya_anim_path(result_dir: &Path, name: &str) -> PathBuf {
    result_dir.join(maya_anim_file(name))
}

/// `<dir>/<name>.v<NNN>.keys.json`: version NNN of a drop's result.
pub fn keys_version_path(result_dir: &Path, name: &str, version: u32) -> PathBuf {
    result_dir.join(keys_version_file(name, version))
}

/// `<dir>/<name>.v<NNN>.anim`: the Maya export of version NNN.
pub fn maya_anim_version_path(result_dir: &Path, name: &str, version: u32) -> PathBuf {
    result_dir.join(maya_anim_version_file(name, version))
}

/// `<dir>/<name>.mel`: selects the nodes of `<name>.anim` in its row order.
pub fn selection_mel_path(result_dir: &Path, name: &str) -> PathBuf {
    result_dir.join(selection_mel_file(name))
}

/// `<dir>/<name>.error.json`: why a drop failed.
pub fn error_path(result_dir: &Path, name: &str) -> PathBuf {
    result_dir.join(error_file(name))
}

/// `<name>` of a key file's name `<name>.keys.json` (versioned ones included).
pub fn keys_stem(file: &str) -> Option<&str> {
    file.strip_suffix(KEYS_SUFFIX)
}

/// `<name>` of an error file's name `<name>.error.json`.
pub fn error_stem(file: &str) -> Option<&str> {
    file.strip_suffix(ERROR_SUFFIX)
}

/// `<name>` of any result file that tells whether a drop is done: `<name>.keys.json`,
/// `<name>.anim` or `<name>.error.json`.
pub fn result_stem(file: &str) -> Option<&str> {
    [KEYS_SUFFIX, MAYA_ANIM_SUFFIX, ERROR_SUFFIX]
        .iter()
        .find_map(|s| file.strip_suffix(s))
}

/// Whether a drop's result files are all there (`exists` answers for a file name of the result
/// folder): the key file, and the `.anim` when `maya`.
pub fn results_complete(name: &str, maya: bool, exists: impl Fn(&str) -> bool) -> bool {
    exists(&keys_file(name)) && (!maya || exists(&maya_anim_file(name)))
}

/// The `.anim` beside a key file given by path: `x.keys.json` (or `x.json`, or `x`) -> `x.anim`.
pub fn maya_anim_path_beside(keys: &Path) -> PathBuf {
    let name = keys
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let stem = keys_stem(&name)
        .or_else(|| name.strip_suffix(".json"))
        .unwrap_or(&name);
    keys.with_file_name(maya_anim_file(stem))
}

/// A versioned result's stem: `line1.v003` -> (`line1`, 3); `None` for a plain name.
pub fn split_result_version(stem: &str) -> Option<(&str, u32)> {
    let (name, v) = stem.rsplit_once(".v")?;
    if name.is_empty() || v.len() < 3 || !v.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((name, v.parse().ok()?))
}

/// The versions of drop `name`'s result among the file names of its result folder
/// (`<name>.vNNN.keys.json`), ascending.
pub fn versions_among<'a>(files: impl IntoIterator<Item = &'a str>, name: &str) -> Vec<u32> {
    let mut out: Vec<u32> = files
        .into_iter()
        .filter_map(|file| match split_result_version(keys_stem(file)?) {
            Some((n, v)) if n == name => Some(v),
            _ => None,
        })
        .collect();
    out.sort_unstable();
    out
}

/// The versions of a drop's result in `result_dir` (`<name>.vNNN.keys.json`), ascending.
pub fn result_versions(result_dir: &Path, name: &str) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir(result_dir) else {
        return Vec::new();
    };
    let files: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    versions_among(files.iter().map(String::as_str), name)
}

/// The dropped WAV of drop `name` in `drop_dir`: `<name>.wav`, or `<name>.WAV` when only that
/// exists.
pub fn drop_wav(drop_dir: &Path, name: &str) -> PathBuf {
    existing_wav(drop_dir.join(format!("{name}.wav")))
}

/// `x.wav` as it is, or `x.WAV` when only that exists.
pub fn existing_wav(lower: PathBuf) -> PathBuf {
    let upper = lower.with_extension("WAV");
    if !lower.exists() && upper.exists() {
        upper
    } else {
        lower
    }
}

/// The settings sidecar of a dropped WAV: `<name>.json` beside `<name>.wav`.
pub fn settings_path(wav: &Path) -> PathBuf {
    wav.with_extension("json")
}

/// What to publish.
#[derive(Debug, Clone)]
pub struct PublishRequest<'a> {
    pub seq: &'a str,
    pub shot: &'a str,
    pub character: &'a str,
    /// `None`: the next free version.
    pub version: Option<u32>,
    pub anim: &'a Anim,
    /// The WAV to copy in as `audio.wav`; `None` publishes without audio (`"audio": null`).
    pub audio: Option<&'a Path>,
    pub audio_start_frame: f64,
    pub emotion: BTreeMap<String, f64>,
    /// The manner the shot was animated in (`publish.json`'s `manner`; docs/character.md,
    /// "Manners").
    pub manner: Option<&'a str>,
}

fn check_name(what: &'static str, value: &str) -> Result<()> {
    if value.trim().is_empty() || value == "." || value == ".." || value.contains(['/', '\\']) {
        return Err(LayoutError::Name {
            what,
            value: value.into(),
        });
    }
    Ok(())
}

/// Writes a publish version: `anim.json` and `audio.wav` first (each temp file + rename), then
/// `publish.json` with their sha256, so a reader that sees publish.json sees a complete version.
/// Refuses to touch an existing version; the version folder is created exclusively, so two
/// publishers cannot both get it. On failure the half-written folder is removed. Returns the
/// version folder.
pub fn write_publish(layout: &Layout, req: &PublishRequest<'_>) -> Result<PathBuf> {
    check_name("seq", req.seq)?;
    check_name("shot", req.shot)?;
    check_name("character", req.character)?;
    req.anim.validate()?;
    if let Some(audio) = req.audio
        && !audio.is_file()
    {
        return Err(
            audio2rig_core::Error::format(audio, "the audio to publish is not a file").into(),
        );
    }
    let version = match req.version {
        Some(v) => v,
        None => layout.next_version(req.seq, req.shot, req.character)?,
    };
    let dir = layout.publish_dir(req.seq, req.shot, req.character, version);
    if let Some(parent) = dir.parent() {
        fs::create_dir_all(parent).map_err(|e| audio2rig_core::Error::io(parent, e))?;
    }
    if let Err(e) = fs::create_dir(&dir) {
        return Err(match e.kind() {
            std::io::ErrorKind::AlreadyExists if dir.join(PUBLISH_FILE).exists() => {
                LayoutError::VersionExists { path: dir }
            }
            std::io::ErrorKind::AlreadyExists => LayoutError::VersionIncomplete { path: dir },
            _ => audio2rig_core::Error::io(&dir, e).into(),
        });
    }
    match fill_publish(&dir, version, req) {
        Ok(()) => {
            tracing::info!(target: LOG, dir = %dir.display(), "published");
            Ok(dir)
        }
        Err(e) => {
            // The folder is ours (created exclusively above); leave no unfinished version behind.
            if let Err(rm) = fs::remove_dir_all(&dir) {
                tracing::warn!(target: LOG, dir = %dir.display(), error = %rm, "could not remove the unfinished publish");
            }
            Err(e)
        }
    }
}

fn fill_publish(dir: &Path, version: u32, req: &PublishRequest<'_>) -> Result<()> {
    let mut files = BTreeMap::new();
    let anim_path = dir.join(ANIM_FILE);
    anim::write(&anim_path, req.anim)?;
    files.insert(ANIM_FILE.to_string(), formats::sha256_file(&anim_path)?);
    if let Some(audio) = req.audio {
        let audio_path = dir.join(AUDIO_FILE);
        formats::copy_atomic(audio, &audio_path)?;
        files.insert(AUDIO_FILE.to_string(), formats::sha256_file(&audio_path)?);
    }
    let p = Publish {
        character: req.character.into(),
        seq: req.seq.into(),
        shot: req.shot.into(),
        publish_version: version,
        anim: ANIM_FILE.into(),
        audio: req.audio.map(|_| AUDIO_FILE.to_string()),
        audio_start_frame: req.audio_start_frame,
        emotion: req.emotion.clone(),
        manner: req.manner.map(str::to_string),
        files,
        published_at: publish::rfc3339_utc(SystemTime::now()),
    };
    publish::write(&dir.join(PUBLISH_FILE), &p)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use audio2rig_core::formats::anim::AnimChannel;

    fn anim() -> Anim {
        Anim {
            fps: 24.0,
            start_frame: 1001,
            end_frame: 1003,
            channels: vec![AnimChannel {
                name: "jaw.ty".into(),
                keys: vec![],
                samples: vec![0.0, 0.5, 1.0],
            }],
            units: None,
            curve_types: Default::default(),
        }
    }

    #[test]
    fn default_folders() {
        let l = Layout::new("/show");
        assert_eq!(
            l.publish_dir("sq010", "sh0020", "shirley", 3),
            Path::new("/show/sq010/sh0020/publish/anim/shirley/v003")
        );
        assert_eq!(
            l.publish_dir("a", "b", "c", 1234),
            Path::new("/show/a/b/publish/anim/c/v1234")
        );
        assert_eq!(
            l.versions_dir("sq010", "sh0020", "shirley"),
            Path::new("/show/sq010/sh0020/publish/anim/shirley")
        );
        assert_eq!(
            l.drop_dir("sq010", "sh0020"),
            Path::new("/show/sq010/sh0020/audio2rig/in")
        );
        assert_eq!(
            l.result_dir("sq010", "sh0020"),
            Path::new("/show/sq010/sh0020/audio2rig/out")
        );
        let out = l.result_dir("sq010", "sh0020");
        assert_eq!(keys_path(&out, "line1"), out.join("line1.keys.json"));
        assert_eq!(maya_anim_path(&out, "line1"), out.join("line1.anim"));
        assert_eq!(error_path(&out, "line1"), out.join("line1.error.json"));
        assert_eq!(
            keys_version_path(&out, "line1", 3),
            out.join("line1.v003.keys.json")
        );
        assert_eq!(split_result_version("line1.v003"), Some(("line1", 3)));
        assert_eq!(split_result_version("line1.v1000"), Some(("line1", 1000)));
        assert_eq!(split_result_version("line1.v03"), None);
        assert_eq!(split_result_version("line1"), None);
        assert_eq!(split_result_version(".v001"), None);
        assert_eq!(
            settings_path(Path::new("/in/line1.wav")),
            Path::new("/in/line1.json")
        );
    }

    #[test]
    fn result_file_names_read_back() {
        assert_eq!(keys_version_file("line1", 12), "line1.v012.keys.json");
        assert_eq!(maya_anim_version_file("line1", 3), "line1.v003.anim");
        assert_eq!(selection_mel_file("line1"), "line1.mel");
        assert_eq!(keys_stem("a.b.keys.json"), Some("a.b"));
        assert_eq!(keys_stem("a.anim"), None);
        assert_eq!(error_stem("a.error.json"), Some("a"));
        for file in ["a.keys.json", "a.anim", "a.error.json"] {
            assert_eq!(result_stem(file), Some("a"), "{file}");
        }
        assert_eq!(result_stem("a.mel"), None);
        assert_eq!(result_stem("a.json"), None);
        let have = ["a.keys.json", "b.keys.json", "b.anim"];
        let exists = |f: &str| have.contains(&f);
        assert!(results_complete("a", false, exists));
        assert!(!results_complete("a", true, exists));
        assert!(results_complete("b", true, exists));
        assert!(!results_complete("c", false, exists));
        for (keys, anim) in [
            ("/o/x.keys.json", "/o/x.anim"),
            ("/o/x.json", "/o/x.anim"),
            ("/o/x", "/o/x.anim"),
            ("x.v002.keys.json", "x.v002.anim"),
        ] {
            assert_eq!(maya_anim_path_beside(Path::new(keys)), Path::new(anim));
        }
        let files = [
            "a.v002.keys.json",
            "a.keys.json",
            "a.v001.keys.json",
            "a.v003.anim",
            "ab.v004.keys.json",
        ];
        assert_eq!(versions_among(files, "a"), [1, 2]);
    }

    #[test]
    fn parses_paths_back() {
        let l = Layout::new("/show");
        let want = PublishAddress {
            seq: "sq010".into(),
            shot: "sh0020".into(),
            character: "shirley".into(),
            version: 3,
        };
        assert_eq!(
            l.parse_publish_dir(&l.publish_dir("sq010", "sh0020", "shirley", 3)),
            Some(want.clone())
        );
        assert_eq!(
            l.parse_publish_dir(Path::new(
                "/show/sq010/sh0020/publish/anim/shirley/v003/publish.json"
            )),
            Some(want)
        );
        assert_eq!(
            l.parse_publish_dir(Path::new("/show/sq010/sh0020/publish/anim/shirley/vX")),
            None
        );
        assert_eq!(
            l.parse_publish_dir(Path::new(
                "/elsewhere/sq010/sh0020/publish/anim/shirley/v003"
            )),
            None
        );
        assert_eq!(
            l.parse_drop_dir(Path::new("/show/sq010/sh0020/audio2rig/in/line1.wav")),
            Some(ShotAddress {
                seq: "sq010".into(),
                shot: "sh0020".into()
            })
        );
        assert_eq!(
            l.parse_drop_dir(Path::new("/show/sq010/sh0020/audio2rig/out/line1.wav")),
            None
        );
    }

    #[test]
    fn custom_patterns() {
        let patterns = Patterns {
            publish: "shots/{seq}_{shot}/anim/{character}/pub_v{version}".into(),
            drops: "drops/{seq}_{shot}".into(),
            results: "results".into(),
        };
        let l = Layout::with_patterns("/r", patterns).unwrap();
        let dir = l.publish_dir("sq1", "sh_5", "bob", 7);
        assert_eq!(dir, Path::new("/r/shots/sq1_sh_5/anim/bob/pub_v007"));
        // `{seq}_{shot}` is ambiguous with underscores in names; the first split that fits wins.
        let parsed = l.parse_publish_dir(&dir).unwrap();
        assert_eq!((parsed.character.as_str(), parsed.version), ("bob", 7));
        assert_eq!(format!("{}_{}", parsed.seq, parsed.shot), "sq1_sh_5");
        assert_eq!(l.result_dir("a", "b"), Path::new("/r/results"));

        let bad = |publish: &str, drops: &str| {
            Layout::with_patterns(
                "/r",
                Patterns {
                    publish: publish.into(),
                    drops: drops.into(),
                    results: "out".into(),
                },
            )
            .unwrap_err()
            .to_string()
        };
        assert!(
            bad("{seq}/{shot}/{character}", "in")
                .contains("needs {seq}, {shot}, {character} and {version}")
        );
        assert!(bad("{seq}/{shot}/v{version}/{character}", "in").contains("last folder name"));
        assert!(
            bad("{seq}/{shot}/{character}/v{version}", "{character}")
                .contains("{seq} and {shot} only")
        );
        assert!(
            bad("{seq}/{shot}/{character}/v{verson}", "in")
                .contains("unknown placeholder {verson}")
        );
        assert!(bad("/{seq}/{shot}/{character}/v{version}", "in").contains("relative"));
        assert!(bad("{seq}/../{shot}/{character}/v{version}", "in").contains(".."));
        assert!(bad("{seq}{shot}/{character}/v{version}", "in").contains("text between"));
    }

    #[test]
    fn writes_a_publish_and_refuses_to_overwrite_it() {
        let tmp = tempfile::tempdir().unwrap();
        let l = Layout::new(tmp.path());
        let wav = tmp.path().join("take.wav");
        fs::write(&wav, b"RIFF....WAVE").unwrap();
        let a = anim();
        let req = PublishRequest {
            seq: "sq010",
            shot: "sh0020",
            character: "shirley",
            version: None,
            anim: &a,
            audio: Some(&wav),
            audio_start_frame: 1001.0,
            emotion: BTreeMap::from([("happy".into(), 1.0)]),
            manner: None,
        };
        let dir = write_publish(&l, &req).unwrap();
        assert_eq!(dir, l.publish_dir("sq010", "sh0020", "shirley", 1));
        let mut names: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, [ANIM_FILE, AUDIO_FILE, PUBLISH_FILE]);
        let p = publish::read(&dir.join(PUBLISH_FILE)).unwrap();
        assert_eq!(
            (p.publish_version, p.audio.as_deref()),
            (1, Some(AUDIO_FILE))
        );
        assert_eq!(p.files[AUDIO_FILE], formats::sha256_bytes(b"RIFF....WAVE"));
        p.verify_files(&dir).unwrap();
        assert_eq!(anim::read(&dir.join(ANIM_FILE)).unwrap(), a);

        // The same version again is refused; the next one is v002.
        let again = write_publish(
            &l,
            &PublishRequest {
                version: Some(1),
                ..req.clone()
            },
        )
        .unwrap_err();
        assert!(
            matches!(again, LayoutError::VersionExists { .. }),
            "{again}"
        );
        assert!(again.to_string().contains("immutable"));
        assert_eq!(p, publish::read(&dir.join(PUBLISH_FILE)).unwrap());
        let v2 = write_publish(&l, &req).unwrap();
        assert!(v2.ends_with("v002"));
        assert_eq!(l.versions("sq010", "sh0020", "shirley").unwrap(), [1, 2]);

        // An interrupted publish (a folder without publish.json) is not overwritten either.
        fs::create_dir(l.publish_dir("sq010", "sh0020", "shirley", 3)).unwrap();
        let e = write_publish(
            &l,
            &PublishRequest {
                version: Some(3),
                ..req.clone()
            },
        )
        .unwrap_err();
        assert!(matches!(e, LayoutError::VersionIncomplete { .. }), "{e}");
        assert_eq!(
            l.complete_versions("sq010", "sh0020", "shirley").unwrap(),
            [1, 2]
        );
        assert_eq!(l.next_version("sq010", "sh0020", "shirley").unwrap(), 4);
    }

    #[test]
    fn publishes_without_audio_and_checks_inputs() {
        let tmp = tempfile::tempdir().unwrap();
        let l = Layout::new(tmp.path());
        let a = anim();
        let req = PublishRequest {
            seq: "livelink",
            shot: "cap1",
            character: "arkit",
            version: None,
            anim: &a,
            audio: None,
            audio_start_frame: 0.0,
            emotion: BTreeMap::new(),
            manner: None,
        };
        let dir = write_publish(&l, &req).unwrap();
        let text = fs::read_to_string(dir.join(PUBLISH_FILE)).unwrap();
        assert!(text.contains("\"audio\": null"), "{text}");
        assert!(!dir.join(AUDIO_FILE).exists());

        let e = write_publish(
            &l,
            &PublishRequest {
                shot: "../x",
                ..req.clone()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("bad shot \"../x\""), "{e}");
        let missing = tmp.path().join("missing.wav");
        let e = write_publish(
            &l,
            &PublishRequest {
                audio: Some(&missing),
                ..req.clone()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("missing.wav"), "{e}");
        let mut bad = anim();
        bad.channels[0].samples.pop();
        let e = write_publish(
            &l,
            &PublishRequest {
                anim: &bad,
                ..req.clone()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("has 2 samples"), "{e}");
        // Nothing was left behind by the refused publishes.
        assert_eq!(l.versions("livelink", "cap1", "arkit").unwrap(), [1]);
    }
}
