//! Maya `.anim` files, laid out as Maya's animImportExport plug-in writes them:
//!
//! ```text
//! animVersion 1.1;
//! mayaVersion 2024;
//! timeUnit ntsc;
//! linearUnit cm;
//! angularUnit deg;
//! startTime 0;
//! endTime 100;
//! anim mouth_funnel_dl mouth_funnel_dl FgBlendShape 0 0 0;
//! animData {
//!   input time;
//!   output unitless;
//!   weighted 0;
//!   preInfinity constant;
//!   postInfinity constant;
//!   keys {
//!     12 0.31 fixed fixed 1 0 0 1.1457628 1 1.1457628 1;
//!   }
//! }
//! ```
//!
//! A key line is `time value inType outType tanLocked weightLocked breakdown`, followed by
//! `angle weight` for a `fixed` in tangent and again for a `fixed` out tangent. We write every
//! tangent `fixed`. Maya measures a tangent's angle in its UI units: time in frames of the
//! file's `timeUnit`, values in the unit the header names (`linearUnit` for distances,
//! `angularUnit` for rotations, plain numbers otherwise). Our slopes are value units per frame,
//! so `angle = atan(slope)` (written in the file's angular unit) and back `slope = tan(angle)`:
//! no factor of fps, and none of pi/180 for rotations in degrees. (Maya's internal tangent vectors,
//! `kix/kiy`, are in seconds, which is where an fps factor belongs: `deg = atan(kiy / (kix *
//! fps))`; the file never holds them.) A linear tangent rising one unit per frame is 45° at any
//! frame rate. Curves are unweighted (`weighted 0`), where Maya ignores the weight; like Maya's
//! own export we write 1 there. Values pass through unconverted in the file's
//! linearUnit/angularUnit.
//!
//! Reading accepts the other tangent types too and turns them into slopes (an approximation of
//! Maya's own tangent rules, noted per type in `tangents::slopes_for`).
//!
//! The module: the types here, the header's units in `units`, tangent angles and slopes in
//! `tangents`, the reader in `parse`, the writers in `write`.

mod parse;
mod tangents;
mod units;
mod write;

use std::path::Path;

use super::anim::{Anim, AnimChannel};
use super::keys::KeyFile;
use super::units::{CurveType, Units};
use super::{check_channel_name, check_finite, check_fps, check_keys, check_unique_names};
use crate::curve::Key;
use crate::{Error, Result};

pub use parse::{from_str, read};
pub use tangents::{angle_to_slope, slope_to_angle};
pub use units::{fps_for, time_unit_for};
use units::{short_angular_unit, short_linear_unit};
pub use write::{
    rows, selection_mel, to_string, write, write_keys, write_selection_mel,
    write_with_selection_mel,
};

/// What a curve's values are, from the attribute (`output` in the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// Distances in the file's linearUnit (`translateX`).
    Linear,
    /// Angles in the file's angularUnit (`rotateX`).
    Angular,
    /// Plain numbers (blendshape weights, custom attributes).
    Unitless,
    Time,
}

impl Output {
    /// The `output` word of the file.
    fn word(self) -> &'static str {
        match self {
            Output::Linear => "linear",
            Output::Angular => "angular",
            Output::Unitless => "unitless",
            Output::Time => "time",
        }
    }

    /// The output a file's `output` word names.
    fn parse(word: &str) -> Option<Self> {
        Some(match word {
            "linear" => Output::Linear,
            "angular" => Output::Angular,
            "unitless" => Output::Unitless,
            "time" => Output::Time,
            _ => return None,
        })
    }

    /// The curve type of this output, if it is one of a time curve's.
    pub fn curve_type(self) -> Option<CurveType> {
        match self {
            Output::Linear => Some(CurveType::Linear),
            Output::Angular => Some(CurveType::Angular),
            Output::Unitless => Some(CurveType::Unitless),
            Output::Time => None,
        }
    }
}

impl From<CurveType> for Output {
    fn from(t: CurveType) -> Self {
        match t {
            CurveType::Linear => Output::Linear,
            CurveType::Angular => Output::Angular,
            CurveType::Unitless => Output::Unitless,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct MayaAnim {
    pub fps: f64,
    /// `timeUnit` as written (`ntsc`, `film`, `120fps`, ...).
    pub time_unit: String,
    pub linear_unit: String,
    pub angular_unit: String,
    pub maya_version: String,
    pub start_time: Option<f64>,
    pub end_time: Option<f64>,
    pub curves: Vec<MayaCurve>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MayaCurve {
    pub node: String,
    /// The full attribute name (`translate.translateY`, `mouth_funnel_dl`).
    pub attribute: String,
    /// The leaf attribute name (`translateY`).
    pub leaf: String,
    pub output: Output,
    pub weighted: bool,
    pub keys: Vec<Key>,
}

impl MayaCurve {
    /// Our `node.attribute` name for the curve.
    pub fn channel_name(&self) -> String {
        format!("{}.{}", self.node, self.leaf)
    }

    /// A curve for one of our channels (`jaw_ctrl.translateY`) of that curve type.
    pub fn for_channel(name: &str, keys: Vec<Key>, curve_type: CurveType) -> Result<Self> {
        check_channel_name(name).map_err(Error::Invalid)?;
        let (node, attr) = name.split_once('.').unwrap_or((name, name));
        let leaf = attr.rsplit('.').next().unwrap_or(attr).to_string();
        let attribute = if attr.contains('.') {
            attr.to_string()
        } else {
            full_attribute(&leaf)
        };
        Ok(MayaCurve {
            node: node.into(),
            output: curve_type.into(),
            attribute,
            leaf,
            weighted: false,
            keys,
        })
    }
}

/// `translateY` lives under the compound `translate`; animImportExport writes both names.
fn full_attribute(leaf: &str) -> String {
    for parent in ["translate", "rotate", "scale"] {
        if let Some(axis) = leaf.strip_prefix(parent)
            && matches!(axis, "X" | "Y" | "Z")
        {
            return format!("{parent}.{leaf}");
        }
    }
    leaf.to_string()
}

/// Options of the writer.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteOptions {
    /// The `mayaVersion` line; Maya reads files from other versions.
    pub maya_version: String,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            maya_version: "2024".into(),
        }
    }
}

impl MayaAnim {
    /// The curves of a key file, in its channel order, in the file's units and curve types
    /// (Maya's defaults and a guess from the attribute where the file records none).
    pub fn from_key_file(keys: &KeyFile, opts: &WriteOptions) -> Result<Self> {
        let curves = keys
            .channels
            .iter()
            .map(|c| MayaCurve::for_channel(&c.name, c.keys.clone(), keys.curve_type(&c.name)))
            .collect::<Result<Vec<_>>>()?;
        let units = keys.units.clone().unwrap_or_default();
        Self::new(
            keys.fps,
            keys.start_frame,
            keys.end_frame,
            curves,
            units,
            opts,
        )
    }

    /// The curves of an anim: each channel's keys, or for a channel with samples only a key on
    /// every frame (slopes from central differences), which Maya can edit and simplify.
    pub fn from_anim(anim: &Anim, opts: &WriteOptions) -> Result<Self> {
        let curves = anim
            .channels
            .iter()
            .map(|c| {
                let keys = if c.keys.is_empty() {
                    keys_from_samples(&c.samples, anim.start_frame)
                } else {
                    c.keys.clone()
                };
                MayaCurve::for_channel(&c.name, keys, anim.curve_type(&c.name))
            })
            .collect::<Result<Vec<_>>>()?;
        let units = anim.units.clone().unwrap_or_default();
        Self::new(
            anim.fps,
            anim.start_frame,
            anim.end_frame,
            curves,
            units,
            opts,
        )
    }

    fn new(
        fps: f64,
        start: i64,
        end: i64,
        curves: Vec<MayaCurve>,
        units: Units,
        opts: &WriteOptions,
    ) -> Result<Self> {
        Ok(MayaAnim {
            fps,
            time_unit: time_unit_for(fps)?,
            linear_unit: units.linear,
            angular_unit: units.angular,
            maya_version: opts.maya_version.clone(),
            start_time: Some(start as f64),
            end_time: Some(end as f64),
            curves,
        })
    }

    /// As an anim: one keyed channel per curve, frames from startTime/endTime (else the keys'),
    /// with the header's units (when Maya's names) and each curve's type from its `output`.
    pub fn to_anim(&self, name: impl AsRef<Path>) -> Result<Anim> {
        let name = name.as_ref();
        let fail = |reason: String| Error::format(name, reason);
        let frames = self
            .curves
            .iter()
            .flat_map(|c| c.keys.iter().map(|k| k.frame));
        let (lo, hi) = frames.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), f| {
            (lo.min(f), hi.max(f))
        });
        let start = self.start_time.unwrap_or(lo);
        let end = self.end_time.unwrap_or(hi);
        if !(start.is_finite() && end.is_finite()) {
            return Err(fail(
                "no keys and no startTime/endTime: the file animates nothing".into(),
            ));
        }
        let units = Units {
            linear: short_linear_unit(&self.linear_unit).to_string(),
            angular: short_angular_unit(&self.angular_unit).to_string(),
        };
        let anim = Anim {
            fps: self.fps,
            start_frame: start.floor() as i64,
            end_frame: end.ceil() as i64,
            channels: self
                .curves
                .iter()
                .map(|c| AnimChannel {
                    name: c.channel_name(),
                    keys: c.keys.clone(),
                    samples: Vec::new(),
                })
                .collect(),
            units: units.check().is_ok().then_some(units),
            curve_types: self
                .curves
                .iter()
                .filter_map(|c| Some((c.channel_name(), c.output.curve_type()?)))
                .collect(),
        };
        anim.check().map_err(fail)?;
        Ok(anim)
    }

    fn check(&self) -> std::result::Result<(), String> {
        check_fps(self.fps)?;
        for curve in &self.curves {
            let name = curve.channel_name();
            check_channel_name(&name)?;
            if curve.keys.is_empty() {
                return Err(format!("curve {name:?} has no keys"));
            }
            check_keys(&curve.keys, &format!("curve {name:?}"))?;
        }
        for (what, t) in [("startTime", self.start_time), ("endTime", self.end_time)] {
            if let Some(t) = t {
                check_finite(t, || what.into())?;
            }
        }
        let names: Vec<String> = self.curves.iter().map(MayaCurve::channel_name).collect();
        check_unique_names(names.iter().map(String::as_str))
    }
}

/// A key per sample with Catmull-Rom slopes (one-sided at the ends).
fn keys_from_samples(samples: &[f64], start_frame: i64) -> Vec<Key> {
    let n = samples.len();
    (0..n)
        .map(|i| {
            let slope = match (i.checked_sub(1), (i + 1 < n).then_some(i + 1)) {
                (Some(a), Some(b)) => (samples[b] - samples[a]) / 2.0,
                (None, Some(b)) => samples[b] - samples[i],
                (Some(a), None) => samples[i] - samples[a],
                (None, None) => 0.0,
            };
            Key::smooth(start_frame as f64 + i as f64, samples[i], slope)
        })
        .collect()
}
