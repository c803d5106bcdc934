//! `publish.json` (format `audio2rig-publish`, version 1): what a published version of a shot's
//! animation holds, with the sha256 of each file. It is written last, so its presence means the
//! version is complete.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::anim::Anim;
use super::{check_finite, check_weights, json};
use crate::{Error, Result};

pub const FORMAT: &str = "audio2rig-publish";
pub const VERSION: u64 = 1;

/// How many frames the animation may run past the audio (either end) before
/// [`check_audio_range`] calls it a mismatch: WAV lengths and frame counts round differently
/// (FACEGOOD take 1114_2_01 has 3295 frames for 109.9 s at 30 fps, i.e. 3297 frames of audio).
pub const AUDIO_TOLERANCE_FRAMES: f64 = 2.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Publish {
    pub character: String,
    pub seq: String,
    pub shot: String,
    /// The `NNN` of the `vNNN` folder, from 1.
    pub publish_version: u32,
    /// File name of the anim, beside publish.json (normally `anim.json`).
    pub anim: String,
    /// File name of the WAV beside publish.json (normally `audio.wav`); `null` for animation
    /// without audio (Live Link captures), which trains the C-VAE only.
    pub audio: Option<String>,
    /// The shot frame at which the WAV's first sample plays.
    pub audio_start_frame: f64,
    /// Emotion weights by name, e.g. `{"happy": 1.0}`; empty when unlabelled.
    #[serde(default)]
    pub emotion: BTreeMap<String, f64>,
    /// How the shot was animated, where the character's animators differ (e.g. `"pucker"` for
    /// rounded vowels shaped with the pucker, `"funnel"` with the funnels): a cast by manner
    /// learns each as a member (docs/character.md, "Manners"). Absent: the cast's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manner: Option<String>,
    /// sha256 (lower-case hex) of each file by file name; covers `anim` and `audio`.
    pub files: BTreeMap<String, String>,
    /// RFC 3339 time of publishing, e.g. `2026-03-01T14:05:09Z`.
    pub published_at: String,
}

impl Publish {
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::Invalid)
    }

    fn check(&self) -> std::result::Result<(), String> {
        check_component(&self.character, "character")?;
        check_component(&self.seq, "seq")?;
        check_component(&self.shot, "shot")?;
        if self.publish_version == 0 {
            return Err("publish_version must be 1 or more".into());
        }
        check_component(&self.anim, "anim")?;
        if let Some(audio) = &self.audio {
            check_component(audio, "audio")?;
        }
        check_finite(self.audio_start_frame, || "audio_start_frame".into())?;
        check_weights(&self.emotion, "emotion")?;
        if let Some(manner) = &self.manner {
            check_component(manner, "manner")?;
        }
        for (file, hash) in &self.files {
            check_component(file, "a file name in files")?;
            if hash.len() != 64
                || !hash
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
            {
                return Err(format!(
                    "files[{file:?}] is not a sha256 in lower-case hex: {hash:?}"
                ));
            }
        }
        for (what, file) in [("anim", Some(&self.anim)), ("audio", self.audio.as_ref())] {
            if let Some(file) = file
                && !self.files.contains_key(file)
            {
                return Err(format!("files has no sha256 for the {what} file {file:?}"));
            }
        }
        check_rfc3339(&self.published_at)
    }

    /// Hashes the files in `dir` (the version folder) and compares them with `files`.
    pub fn verify_files(&self, dir: &Path) -> Result<()> {
        for (file, expected) in &self.files {
            let path = dir.join(file);
            let actual = super::sha256_file(&path)?;
            if &actual != expected {
                return Err(Error::format(
                    &path,
                    format!(
                        "sha256 is {actual} but publish.json says {expected} (changed after publishing?)"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A name that becomes one folder or file name: not empty, no separators, not `.`/`..`.
fn check_component(value: &str, field: &str) -> std::result::Result<(), String> {
    if value.trim().is_empty() {
        return Err(format!("{field} is empty"));
    }
    if value == "."
        || value == ".."
        || value.contains(['/', '\\'])
        || value.chars().any(char::is_control)
    {
        return Err(format!(
            "{field} {value:?} must be a plain name (no path separators)"
        ));
    }
    Ok(())
}

/// `YYYY-MM-DDTHH:MM:SS[.frac](Z|±HH:MM)`, the subset of RFC 3339 we write and accept.
fn check_rfc3339(s: &str) -> std::result::Result<(), String> {
    let bad = || {
        Err(format!(
            "published_at {s:?} is not an RFC 3339 time like 2026-03-01T14:05:09Z"
        ))
    };
    let b = s.as_bytes();
    let digits =
        |r: std::ops::Range<usize>| b.get(r).is_some_and(|d| d.iter().all(u8::is_ascii_digit));
    let num = |r: std::ops::Range<usize>| s[r].parse::<u32>().unwrap_or(u32::MAX);
    if b.len() < 20
        || !(digits(0..4)
            && digits(5..7)
            && digits(8..10)
            && digits(11..13)
            && digits(14..16)
            && digits(17..19))
        || b[4] != b'-'
        || b[7] != b'-'
        || !matches!(b[10], b'T' | b't')
        || b[13] != b':'
        || b[16] != b':'
    {
        return bad();
    }
    if !(1..=12).contains(&num(5..7))
        || !(1..=31).contains(&num(8..10))
        || num(11..13) > 23
        || num(14..16) > 59
    {
        return bad();
    }
    if num(17..19) > 60 {
        return bad();
    }
    let mut rest = &s[19..];
    if let Some(frac) = rest.strip_prefix('.') {
        let n = frac.bytes().take_while(u8::is_ascii_digit).count();
        if n == 0 {
            return bad();
        }
        rest = &frac[n..];
    }
    let zone_ok = matches!(rest, "Z" | "z")
        || (rest.len() == 6
            && matches!(rest.as_bytes()[0], b'+' | b'-')
            && rest.as_bytes()[3] == b':'
            && rest[1..3]
                .bytes()
                .chain(rest[4..6].bytes())
                .all(|d| d.is_ascii_digit()));
    if zone_ok { Ok(()) } else { bad() }
}

/// `t` as RFC 3339 in UTC with whole seconds (`2026-03-01T14:05:09Z`), for `published_at`.
pub fn rfc3339_utc(t: SystemTime) -> String {
    let secs = match t.duration_since(UNIX_EPOCH) {
        Ok(d) => d.as_secs() as i64,
        Err(e) => -(e.duration().as_secs() as i64),
    };
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Days to civil date (H. Hinnant's algorithm, proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Checks that the animation's frames are covered by the audio: the WAV plays frames
/// `[audio_start_frame, audio_start_frame + audio_seconds * fps)`, and the anim's
/// `start_frame..=end_frame` must lie inside that, give or take [`AUDIO_TOLERANCE_FRAMES`] at
/// either end. Audio that runs on past the animation is allowed (training uses the overlap) but
/// logged, as it often means a wrong fps. `name` (the anim or publish file) labels the error.
pub fn check_audio_range(
    anim: &Anim,
    audio_start_frame: f64,
    audio_seconds: f64,
    name: &Path,
) -> Result<()> {
    let fail = |reason: String| Error::format(name, reason);
    check_finite(audio_start_frame, || "audio_start_frame".into()).map_err(fail)?;
    check_finite(audio_seconds, || "the audio duration".into()).map_err(fail)?;
    if audio_seconds <= 0.0 {
        return Err(fail(format!("the audio is empty ({audio_seconds} s)")));
    }
    let audio_end = audio_start_frame + audio_seconds * anim.fps;
    // The anim's last frame covers [end_frame, end_frame + 1).
    let (start, end) = (anim.start_frame as f64, anim.end_frame as f64 + 1.0);
    let tol = AUDIO_TOLERANCE_FRAMES + 1e-6;
    let describe = || {
        format!(
            "frames {}..={} at {} fps ({} frames) do not match the audio: {audio_seconds} s from frame \
             {audio_start_frame} is {:.1} frames, up to frame {audio_end:.1}",
            anim.start_frame,
            anim.end_frame,
            anim.fps,
            anim.frame_count(),
            audio_seconds * anim.fps
        )
    };
    if start < audio_start_frame - tol {
        return Err(fail(format!(
            "{}; the animation starts before the audio",
            describe()
        )));
    }
    if end > audio_end + tol {
        return Err(fail(format!(
            "{}; the animation runs past the end of the audio",
            describe()
        )));
    }
    if end < audio_end - tol {
        tracing::info!(file = %name.display(), "audio runs on past the animation: {}", describe());
    }
    Ok(())
}

impl json::JsonFormat for Publish {
    const FORMAT: &'static str = FORMAT;
    const VERSION: u64 = VERSION;
    const PRETTY: bool = true;

    fn check_content(&self) -> std::result::Result<(), String> {
        self.check()
    }
}

pub fn read(path: &Path) -> Result<Publish> {
    json::read(path)
}

pub fn from_str(text: &str, name: impl AsRef<Path>) -> Result<Publish> {
    from_slice(text.as_bytes(), name)
}

pub fn from_slice(bytes: &[u8], name: impl AsRef<Path>) -> Result<Publish> {
    json::from_slice(bytes, name.as_ref())
}

pub fn to_vec(publish: &Publish) -> Result<Vec<u8>> {
    json::encode(publish)
}

pub fn write(path: &Path, publish: &Publish) -> Result<()> {
    json::write(path, publish)
}
