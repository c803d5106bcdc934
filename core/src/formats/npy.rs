//! NumPy `.npy` reader: format versions 1.0, 2.0 and 3.0; `f4`/`f8` in either byte order; C or
//! Fortran order; fixed-width strings (`U` as UTF-32, `S` as bytes), as the FACEGOOD data ships
//! (its headers written by Python 2: `(3295L, 116L)`). Object arrays (pickles) are refused: loading
//! one would mean running Python.

use std::path::Path;

use crate::{Error, Result};

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// An array as stored: its shape and its elements in C (row-major) order, whatever the file's.
#[derive(Debug, Clone, PartialEq)]
pub struct Npy {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `f4` or `f8` elements, widened to f64.
    Float(Vec<f64>),
    /// `U<n>` or `S<n>` elements with their padding NULs removed.
    Str(Vec<String>),
}

/// A 2-D array of numbers in row-major order: `data[row * cols + col]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Matrix {
    pub fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Column `c` as its own vector.
    pub fn column(&self, c: usize) -> Vec<f64> {
        (0..self.rows)
            .map(|r| self.data[r * self.cols + c])
            .collect()
    }
}

pub fn read(path: &Path) -> Result<Npy> {
    from_slice(&super::read_bytes(path)?, path)
}

/// A 2-D float array (frames × channels, say); a 1-D one reads as a single column.
pub fn read_matrix(path: &Path) -> Result<Matrix> {
    read(path)?.into_matrix(path)
}

/// A 1-D (or any-D, flattened) array of strings, such as a list of channel names.
pub fn read_strings(path: &Path) -> Result<Vec<String>> {
    read(path)?.into_strings(path)
}

impl Npy {
    pub fn into_matrix(self, name: impl AsRef<Path>) -> Result<Matrix> {
        let name = name.as_ref();
        let data = match self.data {
            NpyData::Float(d) => d,
            NpyData::Str(_) => return Err(Error::format(name, "holds strings, expected numbers")),
        };
        let (rows, cols) = match self.shape.as_slice() {
            [n] => (*n, 1),
            [r, c] => (*r, *c),
            other => {
                return Err(Error::format(
                    name,
                    format!("has shape {other:?}, expected a 2-D array"),
                ));
            }
        };
        Ok(Matrix { rows, cols, data })
    }

    pub fn into_strings(self, name: impl AsRef<Path>) -> Result<Vec<String>> {
        match self.data {
            NpyData::Str(s) => Ok(s),
            NpyData::Float(_) => Err(Error::format(
                name.as_ref(),
                "holds numbers, expected strings",
            )),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    F32,
    F64,
    /// UTF-32 code units, this many per element.
    Unicode(usize),
    /// Bytes, this many per element.
    Bytes(usize),
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Dtype {
    kind: Kind,
    big_endian: bool,
}

impl Dtype {
    fn item_size(&self) -> usize {
        match self.kind {
            Kind::F32 => 4,
            Kind::F64 => 8,
            Kind::Unicode(n) => 4 * n,
            Kind::Bytes(n) => n,
        }
    }
}

pub fn from_slice(bytes: &[u8], name: impl AsRef<Path>) -> Result<Npy> {
    let name = name.as_ref();
    let fail = |reason: String| Error::format(name, reason);
    let (header, header_end) = read_header(bytes, name)?;
    let (dtype, fortran_order, shape) =
        parse_header(&header).map_err(|e| fail(format!("bad header: {e}")))?;

    let count = shape
        .iter()
        .try_fold(1usize, |acc, &n| acc.checked_mul(n))
        .ok_or_else(|| fail(format!("shape {shape:?} is too large")))?;
    let needed = count
        .checked_mul(dtype.item_size())
        .ok_or_else(|| fail(format!("shape {shape:?} is too large")))?;
    let body = &bytes[header_end..];
    if body.len() < needed {
        return Err(fail(format!(
            "truncated: shape {shape:?} needs {needed} bytes of data, the file has {}",
            body.len()
        )));
    }
    if body.len() > needed {
        tracing::warn!(file = %name.display(), extra = body.len() - needed, "trailing bytes after the .npy data ignored");
    }
    let data = decode_body(&body[..needed], dtype, count).map_err(fail)?;
    // Zero-width strings ('<U0') have no chunks to iterate; give them their empty elements.
    let data = match data {
        NpyData::Str(s) if s.len() < count => NpyData::Str(vec![String::new(); count]),
        other => other,
    };
    let data = if fortran_order && shape.len() > 1 {
        to_c_order(data, &shape)
    } else {
        data
    };
    Ok(Npy { shape, data })
}

/// The magic, the format version and the header: the header's text, and where the data starts.
fn read_header(bytes: &[u8], name: &Path) -> Result<(String, usize)> {
    let fail = |reason: String| Error::format(name, reason);
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(fail(
            "not a NumPy .npy file (bad magic; expected \\x93NUMPY)".into(),
        ));
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, header_start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 => {
            let len = bytes
                .get(8..12)
                .ok_or_else(|| fail("truncated: the header length is cut off".into()))?;
            (
                u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize,
                12,
            )
        }
        _ => {
            return Err(fail(format!(
                "unsupported .npy format version {major}.{minor} (reads 1.0, 2.0, 3.0)"
            )));
        }
    };
    let header_end = header_start
        .checked_add(header_len)
        .filter(|&end| end <= bytes.len())
        .ok_or_else(|| {
            fail(format!(
                "truncated: the header says {header_len} bytes, the file ends first"
            ))
        })?;
    let header_bytes = &bytes[header_start..header_end];
    // 1.0 and 2.0 headers are latin-1 (in practice ASCII), 3.0 headers UTF-8.
    let header: String = if major == 3 {
        String::from_utf8(header_bytes.to_vec())
            .map_err(|_| fail("the header is not valid UTF-8".into()))?
    } else {
        header_bytes.iter().map(|&b| b as char).collect()
    };
    Ok((header, header_end))
}

/// The `count` elements of `body` (exactly their bytes), in the file's order.
fn decode_body(body: &[u8], dtype: Dtype, count: usize) -> std::result::Result<NpyData, String> {
    let size = dtype.item_size();
    Ok(match dtype.kind {
        Kind::F32 => NpyData::Float(
            body.chunks_exact(4)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    f64::from(if dtype.big_endian {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    })
                })
                .collect(),
        ),
        Kind::F64 => NpyData::Float(
            body.chunks_exact(8)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
                    if dtype.big_endian {
                        f64::from_be_bytes(b)
                    } else {
                        f64::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        Kind::Unicode(_) => NpyData::Str(
            body.chunks_exact(size.max(1))
                .take(count)
                .enumerate()
                .map(|(i, c)| {
                    decode_utf32(c, dtype.big_endian).map_err(|e| format!("string [{i}]: {e}"))
                })
                .collect::<std::result::Result<_, _>>()?,
        ),
        Kind::Bytes(_) => NpyData::Str(
            body.chunks_exact(size.max(1))
                .take(count)
                .enumerate()
                .map(|(i, c)| {
                    let end = c.iter().rposition(|&b| b != 0).map_or(0, |p| p + 1);
                    String::from_utf8(c[..end].to_vec())
                        .map_err(|_| format!("byte string [{i}] is not valid UTF-8"))
                })
                .collect::<std::result::Result<_, _>>()?,
        ),
    })
}

fn decode_utf32(chunk: &[u8], big_endian: bool) -> std::result::Result<String, String> {
    let mut out = String::new();
    for c in chunk.chunks_exact(4) {
        let b = [c[0], c[1], c[2], c[3]];
        let unit = if big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        };
        if unit == 0 {
            // NumPy pads with NULs; the first one ends the string.
            break;
        }
        out.push(char::from_u32(unit).ok_or_else(|| format!("invalid code point U+{unit:X}"))?);
    }
    Ok(out)
}

/// Fortran order stores the first index fastest; reorder to C order (last index fastest).
fn to_c_order(data: NpyData, shape: &[usize]) -> NpyData {
    fn reorder<T: Clone>(src: &[T], shape: &[usize]) -> Vec<T> {
        let n = src.len();
        let mut out = Vec::with_capacity(n);
        let mut index = vec![0usize; shape.len()];
        for _ in 0..n {
            // Fortran offset of the current C-order index.
            let mut offset = 0;
            let mut stride = 1;
            for (i, &dim) in index.iter().zip(shape) {
                offset += i * stride;
                stride *= dim;
            }
            out.push(src[offset].clone());
            for d in (0..shape.len()).rev() {
                index[d] += 1;
                if index[d] < shape[d] {
                    break;
                }
                index[d] = 0;
            }
        }
        out
    }
    match data {
        NpyData::Float(v) => NpyData::Float(reorder(&v, shape)),
        NpyData::Str(v) => NpyData::Str(reorder(&v, shape)),
    }
}

/// The header is a Python dict literal: `{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }`.
fn parse_header(header: &str) -> std::result::Result<(Dtype, bool, Vec<usize>), String> {
    let mut p = Parser {
        s: header.trim_end_matches(['\n', ' ', '\0']).as_bytes(),
        pos: 0,
    };
    let value = p.value()?;
    p.skip_ws();
    if p.pos != p.s.len() {
        return Err(format!("unexpected text after the dict at byte {}", p.pos));
    }
    let Py::Dict(entries) = value else {
        return Err("not a dict".into());
    };
    let get = |key: &str| entries.iter().find(|(k, _)| k == key).map(|(_, v)| v);
    let descr = match get("descr") {
        Some(Py::Str(s)) => parse_descr(s)?,
        Some(Py::List(_)) | Some(Py::Tuple(_)) => {
            return Err(
                "structured (record) dtypes are not supported; save a plain float array".into(),
            );
        }
        Some(other) => return Err(format!("'descr' is {other:?}, expected a dtype string")),
        None => return Err("no 'descr'".into()),
    };
    let fortran = match get("fortran_order") {
        Some(Py::Bool(b)) => *b,
        Some(other) => {
            return Err(format!(
                "'fortran_order' is {other:?}, expected True or False"
            ));
        }
        None => return Err("no 'fortran_order'".into()),
    };
    let shape = match get("shape") {
        Some(Py::Tuple(items)) => items
            .iter()
            .map(|v| match v {
                Py::Int(n) => {
                    usize::try_from(*n).map_err(|_| format!("shape has a bad dimension {n}"))
                }
                other => Err(format!("shape has a non-integer dimension {other:?}")),
            })
            .collect::<std::result::Result<Vec<_>, _>>()?,
        Some(other) => return Err(format!("'shape' is {other:?}, expected a tuple")),
        None => return Err("no 'shape'".into()),
    };
    Ok((descr, fortran, shape))
}

fn parse_descr(descr: &str) -> std::result::Result<Dtype, String> {
    let (order, rest) = match descr.as_bytes().first() {
        Some(b'<' | b'>' | b'|' | b'=') => (descr.as_bytes()[0], &descr[1..]),
        _ => (b'=', descr),
    };
    let big_endian = match order {
        b'>' => true,
        b'<' | b'|' => false,
        _ => cfg!(target_endian = "big"),
    };
    let unsupported = || {
        Err(format!(
            "unsupported dtype {descr:?} (reads f4, f8, U<n> and S<n>{})",
            if rest.starts_with('O') {
                "; object arrays hold pickled Python objects and are refused"
            } else {
                ""
            }
        ))
    };
    let width = |digits: &str| {
        digits
            .parse::<usize>()
            .map_err(|_| format!("bad dtype width in {descr:?}"))
    };
    let kind = match rest {
        "f4" => Kind::F32,
        "f8" => Kind::F64,
        r if r.starts_with('U') => Kind::Unicode(width(&r[1..])?),
        r if r.starts_with('S') || r.starts_with('a') => Kind::Bytes(width(&r[1..])?),
        _ => return unsupported(),
    };
    Ok(Dtype { kind, big_endian })
}

/// The few Python literals an .npy header uses.
#[derive(Debug, Clone, PartialEq)]
enum Py {
    Str(String),
    Int(i64),
    Bool(bool),
    None,
    Tuple(Vec<Py>),
    List(Vec<Py>),
    Dict(Vec<(String, Py)>),
}

struct Parser<'a> {
    s: &'a [u8],
    pos: usize,
}

impl Parser<'_> {
    fn skip_ws(&mut self) {
        while self.pos < self.s.len() && self.s[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_ws();
        self.s.get(self.pos).copied()
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        if self.peek() == Some(c) {
            self.pos += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", c as char, self.pos))
        }
    }

    fn value(&mut self) -> std::result::Result<Py, String> {
        match self.peek() {
            Some(b'{') => {
                self.pos += 1;
                let mut entries = Vec::new();
                loop {
                    if self.peek() == Some(b'}') {
                        self.pos += 1;
                        return Ok(Py::Dict(entries));
                    }
                    let key = match self.value()? {
                        Py::Str(k) => k,
                        other => return Err(format!("dict key {other:?} is not a string")),
                    };
                    self.expect(b':')?;
                    let v = self.value()?;
                    entries.push((key, v));
                    match self.peek() {
                        Some(b',') => self.pos += 1,
                        Some(b'}') => {}
                        _ => return Err(format!("expected ',' or '}}' at byte {}", self.pos)),
                    }
                }
            }
            Some(open @ (b'(' | b'[')) => {
                self.pos += 1;
                let close = if open == b'(' { b')' } else { b']' };
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(close) {
                        self.pos += 1;
                        return Ok(if open == b'(' {
                            Py::Tuple(items)
                        } else {
                            Py::List(items)
                        });
                    }
                    items.push(self.value()?);
                    match self.peek() {
                        Some(b',') => self.pos += 1,
                        Some(c) if c == close => {}
                        _ => {
                            return Err(format!(
                                "expected ',' or '{}' at byte {}",
                                close as char, self.pos
                            ));
                        }
                    }
                }
            }
            Some(b'\'' | b'"') => self.string(),
            // Python 2 may prefix u'..' or b'..'.
            Some(b'u' | b'b') if matches!(self.s.get(self.pos + 1), Some(b'\'' | b'"')) => {
                self.pos += 1;
                self.string()
            }
            Some(c) if c.is_ascii_digit() || c == b'-' || c == b'+' => {
                let start = self.pos;
                self.pos += 1;
                while self.pos < self.s.len() && self.s[self.pos].is_ascii_digit() {
                    self.pos += 1;
                }
                let text = std::str::from_utf8(&self.s[start..self.pos]).unwrap_or_default();
                let n = text
                    .parse::<i64>()
                    .map_err(|_| format!("bad integer {text:?}"))?;
                // Python 2 writes longs as 3295L.
                if matches!(self.s.get(self.pos), Some(b'L' | b'l')) {
                    self.pos += 1;
                }
                Ok(Py::Int(n))
            }
            Some(_) => {
                let rest = &self.s[self.pos..];
                for (word, value) in [
                    ("True", Py::Bool(true)),
                    ("False", Py::Bool(false)),
                    ("None", Py::None),
                ] {
                    if rest.starts_with(word.as_bytes()) {
                        self.pos += word.len();
                        return Ok(value);
                    }
                }
                Err(format!("unexpected character at byte {}", self.pos))
            }
            None => Err("the header ends early".into()),
        }
    }

    fn string(&mut self) -> std::result::Result<Py, String> {
        let quote = self.s[self.pos];
        self.pos += 1;
        let mut out = Vec::new();
        while let Some(&c) = self.s.get(self.pos) {
            self.pos += 1;
            match c {
                b'\\' => {
                    let escaped = *self
                        .s
                        .get(self.pos)
                        .ok_or("the header ends inside a string")?;
                    self.pos += 1;
                    out.push(escaped);
                }
                c if c == quote => {
                    return String::from_utf8(out)
                        .map(Py::Str)
                        .map_err(|_| "bad string".into());
                }
                c => out.push(c),
            }
        }
        Err("unterminated string in the header".into())
    }
}
