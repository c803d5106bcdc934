//! The reader: tokens, statements, the header, and each curve's `animData` block.

use std::path::Path;

use super::tangents::{RawKey, Tangent, slopes_for};
use super::units::{degrees_per, fps_for};
use super::{MayaAnim, MayaCurve, Output};
use crate::formats::units::CurveType;
use crate::formats::{check_finite, check_keys, read_bytes};
use crate::{Error, Result};

pub fn read(path: &Path) -> Result<MayaAnim> {
    let bytes = read_bytes(path)?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| Error::format(path, format!("not UTF-8 text: {e}")))?;
    from_str(text, path)
}

struct Token<'a> {
    text: &'a str,
    line: usize,
}

/// Words, with `;`, `{` and `}` as tokens of their own; `//` and `#` start comments.
fn tokenize(text: &str) -> Vec<Token<'_>> {
    let mut tokens = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let code = match (line.find("//"), line.find('#')) {
            (Some(a), Some(b)) => &line[..a.min(b)],
            (Some(a), None) | (None, Some(a)) => &line[..a],
            (None, None) => line,
        };
        let mut start = None;
        for (pos, c) in code.char_indices() {
            let special = matches!(c, ';' | '{' | '}');
            if c.is_whitespace() || special {
                if let Some(s) = start.take() {
                    tokens.push(Token {
                        text: &code[s..pos],
                        line: line_no,
                    });
                }
                if special {
                    tokens.push(Token {
                        text: &code[pos..pos + 1],
                        line: line_no,
                    });
                }
            } else if start.is_none() {
                start = Some(pos);
            }
        }
        if let Some(s) = start {
            tokens.push(Token {
                text: &code[s..],
                line: line_no,
            });
        }
    }
    tokens
}

/// One statement: its words, the line it starts on, and what ends it (`;`, or `{`/`}` for a
/// block's opening and end).
type Statement<'a> = (Vec<&'a str>, usize, &'a str);

/// The tokens of a file and the position in them, with the file's name for the errors.
struct Parser<'a> {
    tokens: Vec<Token<'a>>,
    pos: usize,
    name: &'a Path,
    /// Warn about a non-constant pre/post infinity once per file, not once per curve.
    warned_infinity: bool,
}

/// The header lines read so far (`linearUnit` and `angularUnit` default to Maya's `cm`, `deg`).
struct Header {
    anim_version: Option<f64>,
    maya_version: String,
    time_unit: Option<String>,
    linear_unit: String,
    angular_unit: String,
    start_time: Option<f64>,
    end_time: Option<f64>,
}

/// An `anim` line's names for the curve of the `animData` block after it.
struct CurveName {
    attribute: String,
    leaf: String,
    node: String,
}

impl<'a> Parser<'a> {
    fn fail(&self, line: usize, reason: String) -> Error {
        Error::format(self.name, format!("line {line}: {reason}"))
    }

    fn at_end(&self) -> bool {
        self.pos >= self.tokens.len()
    }

    /// The tokens up to `;` (exclusive), or up to `{` for a block opener, or `}`.
    fn statement(&mut self) -> Result<Statement<'a>> {
        let line = self.tokens.get(self.pos).map_or(0, |t| t.line);
        let mut words = Vec::new();
        while let Some(t) = self.tokens.get(self.pos) {
            self.pos += 1;
            if t.text == ";" || t.text == "{" || t.text == "}" {
                return Ok((words, line, t.text));
            }
            words.push(t.text);
        }
        Err(self.fail(
            line,
            "the file ends inside a statement (missing ';' or '}')".into(),
        ))
    }

    fn number(&self, word: &str, line: usize, what: &str) -> Result<f64> {
        let v: f64 = word
            .parse()
            .map_err(|_| self.fail(line, format!("{what} {word:?} is not a number")))?;
        check_finite(v, || what.to_string()).map_err(|e| self.fail(line, e))?;
        Ok(v)
    }

    /// A header line (`keyword args;`) into `header`; false when `keyword` is not one.
    fn header_line(
        &self,
        header: &mut Header,
        keyword: &str,
        args: &[&str],
        line: usize,
    ) -> Result<bool> {
        let first = args.first().map(|s| s.to_string());
        match keyword {
            "animVersion" => {
                let v = args
                    .first()
                    .ok_or_else(|| self.fail(line, "animVersion has no value".into()))?;
                header.anim_version = Some(self.number(v, line, "animVersion")?);
            }
            "mayaVersion" => header.maya_version = args.join(" "),
            "timeUnit" => header.time_unit = first,
            // Without a value, the unit stays as it was.
            "linearUnit" => {
                if let Some(unit) = first {
                    header.linear_unit = unit;
                }
            }
            "angularUnit" => {
                if let Some(unit) = first {
                    header.angular_unit = unit;
                }
            }
            "startTime" | "endTime" => {
                let t = args
                    .first()
                    .map(|v| self.number(v, line, keyword))
                    .transpose()?;
                if keyword == "startTime" {
                    header.start_time = t;
                } else {
                    header.end_time = t;
                }
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// An `anim` line: the names of the curve that follows, or none for a node's place holder.
    fn anim_line(&self, words: &[&str], line: usize) -> Result<Option<CurveName>> {
        let name = |attribute: &str, leaf: &str, node: &str| {
            Some(CurveName {
                attribute: attribute.to_string(),
                leaf: leaf.to_string(),
                node: node.to_string(),
            })
        };
        Ok(match &words[1..] {
            [full, leaf, node, _row, _child, _attr] => name(full, leaf, node),
            [leaf, node, _row, _child, _attr] => name(leaf, leaf, node),
            // A place holder for a node without curves.
            [_row, _child, _attr] => None,
            _ => {
                return Err(self.fail(line, format!("bad anim line: {}", words.join(" "))));
            }
        })
    }

    /// The animVersion of a file whose header allows curves at `line`: angles are per frame of
    /// the time unit, so a file without frames cannot be read.
    fn curves_allowed(&self, header: &Header, line: usize) -> Result<f64> {
        let version = header
            .anim_version
            .ok_or_else(|| self.fail(line, "no animVersion line before the curves".into()))?;
        match &header.time_unit {
            None => Err(self.fail(line, "no timeUnit line before the curves".into())),
            Some(u) if fps_for(u).is_none() => Err(self.fail(
                line,
                format!("timeUnit {u:?} is not a frame rate; export with a frame-based time unit"),
            )),
            Some(_) => Ok(version),
        }
    }

    /// An `animData { ... }` block (its `{` at `line` already read) as the curve `name`.
    fn anim_data(&mut self, name: CurveName, header: &Header, line: usize) -> Result<MayaCurve> {
        let version = self.curves_allowed(header, line)?;
        let mut output = Output::from(CurveType::guess(&name.leaf));
        let mut weighted = false;
        let mut tangent_unit = header.angular_unit.clone();
        let mut raw = Vec::new();
        loop {
            let (words, line, end) = self.statement()?;
            match (words.as_slice(), end) {
                ([], "}") => break,
                (["input", kind], ";") if *kind != "time" => {
                    return Err(
                        self.fail(line, format!("input {kind}: driven keys are not supported"))
                    );
                }
                (["output", kind], ";") => {
                    output = Output::parse(kind)
                        .ok_or_else(|| self.fail(line, format!("unknown output type {kind:?}")))?;
                }
                (["weighted", w], ";") => weighted = *w == "1",
                (["tangentAngleUnit", u], ";") => tangent_unit = u.to_string(),
                ([kind @ ("preInfinity" | "postInfinity"), value], ";") => {
                    if *value != "constant" && !self.warned_infinity {
                        self.warned_infinity = true;
                        tracing::warn!(file = %self.name.display(), line, "{kind} {value} read as constant");
                    }
                }
                (["keys"], "{") => self.keys(version, &mut raw)?,
                (_, ";") => {
                    tracing::debug!(file = %self.name.display(), line, "ignored animData line: {}", words.join(" "));
                }
                (_, other) => {
                    return Err(self.fail(line, format!("unexpected '{other}' in animData")));
                }
            }
        }
        let deg_per_unit = degrees_per(&tangent_unit).ok_or_else(|| {
            self.fail(line, format!("unknown tangent angle unit {tangent_unit:?}"))
        })?;
        if weighted
            && raw
                .iter()
                .any(|k| k.tangent_in.1.is_some() || k.tangent_out.1.is_some())
        {
            tracing::warn!(file = %self.name.display(), attribute = %name.attribute,
                "weighted tangents read as unweighted: the curve shape between keys changes");
        }
        let curve = MayaCurve {
            node: name.node,
            attribute: name.attribute,
            leaf: name.leaf,
            output,
            weighted,
            keys: slopes_for(&raw, deg_per_unit),
        };
        check_keys(&curve.keys, &format!("curve {:?}", curve.channel_name()))
            .map_err(|e| self.fail(line, e))?;
        Ok(curve)
    }

    /// A `keys { ... }` block (its `{` already read): one key a line, onto `raw`.
    fn keys(&mut self, version: f64, raw: &mut Vec<RawKey>) -> Result<()> {
        loop {
            let (words, line, end) = self.statement()?;
            if words.is_empty() && end == "}" {
                return Ok(());
            }
            if end != ";" {
                return Err(self.fail(line, format!("unexpected '{end}' in keys")));
            }
            raw.push(parse_key(&words, version).map_err(|e| self.fail(line, e))?);
        }
    }
}

impl Header {
    /// The file's header, checked, with its curves.
    fn finish(self, name: &Path, curves: Vec<MayaCurve>) -> Result<MayaAnim> {
        let anim_version = self
            .anim_version
            .ok_or_else(|| Error::format(name, "not a Maya .anim file: no animVersion line"))?;
        if anim_version >= 2.0 {
            return Err(Error::format(
                name,
                format!("animVersion {anim_version} is newer than this reader (1.1)"),
            ));
        }
        let time_unit = self
            .time_unit
            .ok_or_else(|| Error::format(name, "no timeUnit line"))?;
        let fps = fps_for(&time_unit).ok_or_else(|| {
            Error::format(
                name,
                format!(
                    "timeUnit {time_unit:?} is not a frame rate; export with a frame-based time unit"
                ),
            )
        })?;
        Ok(MayaAnim {
            fps,
            time_unit,
            linear_unit: self.linear_unit,
            angular_unit: self.angular_unit,
            maya_version: self.maya_version,
            start_time: self.start_time,
            end_time: self.end_time,
            curves,
        })
    }
}

pub fn from_str(text: &str, name: impl AsRef<Path>) -> Result<MayaAnim> {
    let mut p = Parser {
        tokens: tokenize(text),
        pos: 0,
        name: name.as_ref(),
        warned_infinity: false,
    };
    let mut header = Header {
        anim_version: None,
        maya_version: String::new(),
        time_unit: None,
        linear_unit: "cm".to_string(),
        angular_unit: "deg".to_string(),
        start_time: None,
        end_time: None,
    };
    let mut curves: Vec<MayaCurve> = Vec::new();
    let mut pending: Option<CurveName> = None;
    while !p.at_end() {
        let (words, line, end) = p.statement()?;
        let Some((&keyword, args)) = words.split_first() else {
            if end == ";" {
                continue;
            }
            return Err(p.fail(line, format!("unexpected '{end}'")));
        };
        match (keyword, end) {
            ("atomVersion", _) => {
                return Err(p.fail(
                    line,
                    "this is an .atom file, not .anim (export with animExport)".into(),
                ));
            }
            ("anim", ";") => pending = p.anim_line(&words, line)?,
            ("animData", "{") => {
                let Some(name) = pending.take() else {
                    return Err(p.fail(
                        line,
                        "animData without an anim line naming its attribute".into(),
                    ));
                };
                let curve = p.anim_data(name, &header, line)?;
                let channel = curve.channel_name();
                if curves.iter().any(|c| c.channel_name() == channel) {
                    return Err(p.fail(
                        line,
                        format!("curve {channel:?} appears twice (duplicate channel name)"),
                    ));
                }
                curves.push(curve);
            }
            (_, ";") => {
                if !p.header_line(&mut header, keyword, args, line)? {
                    tracing::debug!(file = %p.name.display(), line, "ignored line: {}", words.join(" "))
                }
            }
            (_, other) => return Err(p.fail(line, format!("unexpected '{other}' after {keyword}"))),
        }
    }
    header.finish(p.name, curves)
}

fn parse_key(words: &[&str], anim_version: f64) -> std::result::Result<RawKey, String> {
    // animVersion 1.0 files have no breakdown flag.
    let fixed_fields = if anim_version < 1.1 { 6 } else { 7 };
    if words.len() < fixed_fields {
        return Err(format!(
            "a key has {} fields, expected at least {fixed_fields}: {}",
            words.len(),
            words.join(" ")
        ));
    }
    let num = |i: usize, what: &str| -> std::result::Result<f64, String> {
        let v: f64 = words[i]
            .parse()
            .map_err(|_| format!("key {what} {:?} is not a number", words[i]))?;
        check_finite(v, || format!("key {what}"))?;
        Ok(v)
    };
    let tangent = |i: usize| {
        Tangent::parse(words[i]).ok_or_else(|| format!("unknown tangent type {:?}", words[i]))
    };
    let (tin, tout) = (tangent(2)?, tangent(3)?);
    let expected = fixed_fields
        + 2 * usize::from(tin == Tangent::Fixed)
        + 2 * usize::from(tout == Tangent::Fixed);
    if words.len() != expected {
        return Err(format!(
            "a key with {} {} tangents has {} fields, expected {expected}: {}",
            words[2],
            words[3],
            words.len(),
            words.join(" ")
        ));
    }
    let mut next = fixed_fields;
    let mut angle = |t: Tangent| -> std::result::Result<Option<f64>, String> {
        if t != Tangent::Fixed {
            return Ok(None);
        }
        let a = num(next, "tangent angle")?;
        num(next + 1, "tangent weight")?;
        next += 2;
        Ok(Some(a))
    };
    let ain = angle(tin)?;
    let aout = angle(tout)?;
    Ok(RawKey {
        frame: num(0, "time")?,
        value: num(1, "value")?,
        tangent_in: (tin, ain),
        tangent_out: (tout, aout),
    })
}
