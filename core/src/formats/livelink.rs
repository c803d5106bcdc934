//! Live Link Face CSV reader (Epic's iPhone app): `Timecode,BlendshapeCount,EyeBlinkLeft,...`, one
//! row per captured frame, timecodes `HH:MM:SS:FF.mmm` at 60 fps.
//!
//! The `.mmm` part is a fraction of a frame, not milliseconds: the phone's clock drifts against the
//! timecode, so it creeps up by about 0.0015 a frame and wraps, and at the wrap the `FF` count skips
//! one (`…:35.999` then `…:37.001`). Consecutive rows are therefore about one frame apart when
//! `FF + .mmm` is read as a fractional frame number, and a dropped frame is a gap of about two.

use std::path::Path;

use crate::{Error, Result};

/// The rate Live Link Face records at.
pub const DEFAULT_FPS: f64 = 60.0;

#[derive(Debug, Clone, PartialEq)]
pub struct LiveLinkCsv {
    /// The value columns after `BlendshapeCount`, as named in the header (`EyeBlinkLeft`, ...,
    /// `HeadYaw`, ...).
    pub names: Vec<String>,
    /// One row of values per captured frame, each `names.len()` long.
    pub frames: Vec<Vec<f64>>,
    pub fps: f64,
    pub timecodes: Vec<Timecode>,
    /// Gaps in the timecodes, in row order.
    pub dropped: Vec<Dropped>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timecode {
    pub hours: u32,
    pub minutes: u32,
    pub seconds: u32,
    pub frames: u32,
    /// The `.mmm` fraction of a frame, in [0, 1).
    pub subframe: f64,
}

impl Timecode {
    /// Parses `HH:MM:SS:FF` with an optional `.fraction`.
    pub fn parse(s: &str) -> std::result::Result<Self, String> {
        let bad = || format!("bad timecode {s:?} (expected HH:MM:SS:FF.mmm)");
        let parts: Vec<&str> = s.trim().split(':').collect();
        let [h, m, sec, rest] = parts.as_slice() else {
            return Err(bad());
        };
        let (ff, sub) = match rest.split_once('.') {
            Some((ff, sub)) => (ff, Some(sub)),
            None => (*rest, None),
        };
        let int = |t: &str| -> std::result::Result<u32, String> {
            if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad());
            }
            t.parse().map_err(|_| bad())
        };
        let subframe = match sub {
            None => 0.0,
            Some(digits) => {
                int(digits)?;
                format!("0.{digits}").parse::<f64>().map_err(|_| bad())?
            }
        };
        let tc = Timecode {
            hours: int(h)?,
            minutes: int(m)?,
            seconds: int(sec)?,
            frames: int(ff)?,
            subframe,
        };
        if tc.minutes > 59 || tc.seconds > 59 {
            return Err(bad());
        }
        Ok(tc)
    }

    /// The position in frames since midnight at `fps`, fraction included.
    pub fn frame_number(&self, fps: f64) -> f64 {
        let secs = (f64::from(self.hours) * 60.0 + f64::from(self.minutes)) * 60.0
            + f64::from(self.seconds);
        secs * fps.round() + f64::from(self.frames) + self.subframe
    }
}

/// `missing` frames are absent between row `after_row` and the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dropped {
    pub after_row: usize,
    pub missing: usize,
}

impl LiveLinkCsv {
    /// Total frames dropped.
    pub fn dropped_frames(&self) -> usize {
        self.dropped.iter().map(|d| d.missing).sum()
    }

    /// The values of column `index` at every frame of the capture, dropped frames filled in by
    /// linear interpolation (so the result is `frames.len() + dropped_frames()` long).
    pub fn dense_column(&self, index: usize) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.frames.len() + self.dropped_frames());
        let mut gaps = self.dropped.iter().peekable();
        for (row, values) in self.frames.iter().enumerate() {
            let v = values[index];
            out.push(v);
            while let Some(gap) = gaps.next_if(|g| g.after_row == row) {
                let next = self.frames.get(row + 1).map_or(v, |r| r[index]);
                for k in 1..=gap.missing {
                    let t = k as f64 / (gap.missing + 1) as f64;
                    out.push(v + (next - v) * t);
                }
            }
        }
        out
    }
}

pub fn read(path: &Path) -> Result<LiveLinkCsv> {
    read_at(path, DEFAULT_FPS)
}

/// As [`read`], for a capture at another rate.
pub fn read_at(path: &Path, fps: f64) -> Result<LiveLinkCsv> {
    let bytes = super::read_bytes(path)?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| Error::format(path, format!("not UTF-8 text: {e}")))?;
    from_str(text, path, fps)
}

pub fn from_str(text: &str, name: impl AsRef<Path>, fps: f64) -> Result<LiveLinkCsv> {
    let name = name.as_ref();
    let fail = |reason: String| Error::format(name, reason);
    super::check_fps(fps).map_err(fail)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| fail("empty file: no Live Link header".into()))?;
    let names = parse_header(header).map_err(fail)?;

    let mut rows = Rows {
        file: name,
        names: &names,
        fps,
        count_warned: false,
    };
    let mut frames = Vec::new();
    let mut timecodes = Vec::new();
    let mut line_nos = Vec::new();
    for (index, line) in lines {
        let line_no = index + 1;
        let (tc, values) = rows
            .row(line, line_no)
            .map_err(|e| fail(format!("line {line_no}: {e}")))?;
        frames.push(values);
        timecodes.push(tc);
        line_nos.push(line_no);
    }
    if frames.is_empty() {
        return Err(fail("no frames: the file has a header only".into()));
    }

    let dropped = find_dropped(&timecodes, &line_nos, fps).map_err(fail)?;
    if !dropped.is_empty() {
        let total: usize = dropped.iter().map(|d| d.missing).sum();
        tracing::warn!(file = %name.display(), frames = total, gaps = dropped.len(), "Live Link capture dropped frames");
    }
    Ok(LiveLinkCsv {
        names,
        frames,
        fps,
        timecodes,
        dropped,
    })
}

/// The header `Timecode,BlendshapeCount,<name>,...`: the blendshape names.
fn parse_header(header: &str) -> std::result::Result<Vec<String>, String> {
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    let looks_right = columns
        .first()
        .is_some_and(|c| c.eq_ignore_ascii_case("timecode"))
        && columns
            .get(1)
            .is_some_and(|c| c.eq_ignore_ascii_case("blendshapecount"));
    if !looks_right {
        return Err(format!(
            "not a Live Link Face CSV: the header starts {:?}, expected Timecode,BlendshapeCount,...",
            columns.iter().take(2).collect::<Vec<_>>()
        ));
    }
    let names: Vec<String> = columns[2..].iter().map(|s| s.to_string()).collect();
    if names.is_empty() {
        return Err("the header names no blendshape columns".into());
    }
    if names.iter().any(|n| n.is_empty()) {
        return Err("the header has an empty column name".into());
    }
    super::check_unique_names(names.iter().map(String::as_str))?;
    Ok(names)
}

/// Reads the frame lines after the header.
struct Rows<'a> {
    file: &'a Path,
    names: &'a [String],
    fps: f64,
    /// A BlendshapeCount that differs from the columns is warned about once per file.
    count_warned: bool,
}

impl Rows<'_> {
    /// One frame line: its timecode and its values (the error without the line number).
    fn row(
        &mut self,
        line: &str,
        line_no: usize,
    ) -> std::result::Result<(Timecode, Vec<f64>), String> {
        let (names, fps) = (self.names, self.fps);
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != names.len() + 2 {
            return Err(format!(
                "{} fields, the header has {}",
                fields.len(),
                names.len() + 2
            ));
        }
        let tc = Timecode::parse(fields[0])?;
        if f64::from(tc.frames) >= fps.round() {
            return Err(format!(
                "timecode {} has frame {} at {fps} fps",
                fields[0], tc.frames
            ));
        }
        match fields[1].parse::<usize>() {
            Ok(n) if n == names.len() => {}
            Ok(n) if !self.count_warned => {
                self.count_warned = true;
                tracing::warn!(file = %self.file.display(), line = line_no, count = n, columns = names.len(),
                    "BlendshapeCount differs from the number of value columns; reading the columns");
            }
            Ok(_) => {}
            Err(_) => {
                return Err(format!("BlendshapeCount {:?} is not a number", fields[1]));
            }
        }
        let mut values = Vec::with_capacity(names.len());
        for (col, field) in fields[2..].iter().enumerate() {
            let v: f64 = field
                .parse()
                .map_err(|_| format!("{} is {field:?}, not a number", names[col]))?;
            super::check_finite(v, || names[col].clone())?;
            values.push(v);
        }
        Ok((tc, values))
    }
}

/// The gaps between consecutive timecodes (`line_nos`: each frame's line, for the errors).
fn find_dropped(
    timecodes: &[Timecode],
    line_nos: &[usize],
    fps: f64,
) -> std::result::Result<Vec<Dropped>, String> {
    let mut dropped = Vec::new();
    let day = 86_400.0 * fps.round();
    for (row, pair) in timecodes.windows(2).enumerate() {
        let mut step = pair[1].frame_number(fps) - pair[0].frame_number(fps);
        if step < -day / 2.0 {
            // Recorded across midnight.
            step += day;
        }
        let line_no = line_nos[row + 1];
        if step < 0.5 {
            return Err(format!(
                "line {line_no}: timecodes not consecutive: the timecode goes back or repeats ({:.3} frames)",
                step
            ));
        }
        let missing = (step.round() as usize).saturating_sub(1);
        if missing > 0 {
            dropped.push(Dropped {
                after_row: row,
                missing,
            });
        }
    }
    Ok(dropped)
}
