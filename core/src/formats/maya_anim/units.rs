//! The header's units: Maya's time units and frame rates, and its names of linear and angular
//! units.

use crate::{Error, Result};

/// Maya's named time units and their rates.
const TIME_UNITS: [(&str, f64); 7] = [
    ("game", 15.0),
    ("film", 24.0),
    ("pal", 25.0),
    ("ntsc", 30.0),
    ("show", 48.0),
    ("palf", 50.0),
    ("ntscf", 60.0),
];

/// The `timeUnit` for a frame rate: a named unit where Maya has one, else `<fps>fps` (which Maya
/// has for whole rates and the NTSC-style 23.976, 29.97, 47.952, 59.94).
pub fn time_unit_for(fps: f64) -> Result<String> {
    if let Some((name, _)) = TIME_UNITS.iter().find(|(_, r)| (r - fps).abs() < 1e-9) {
        return Ok(name.to_string());
    }
    let fractional = [23.976, 29.97, 47.952, 59.94];
    if fps.is_finite()
        && fps > 0.0
        && (fps.fract() == 0.0 || fractional.iter().any(|r| (r - fps).abs() < 1e-9))
    {
        return Ok(format!("{fps}fps"));
    }
    Err(Error::Invalid(format!(
        "Maya has no time unit for {fps} fps"
    )))
}

/// The frame rate of a `timeUnit`; wall-clock units (`sec`, `min`, ...) have none.
pub fn fps_for(unit: &str) -> Option<f64> {
    if let Some((_, r)) = TIME_UNITS.iter().find(|(n, _)| *n == unit) {
        return Some(*r);
    }
    let number = unit
        .strip_suffix("fps")
        .or_else(|| unit.strip_suffix("df"))?;
    number
        .parse::<f64>()
        .ok()
        .filter(|r| r.is_finite() && *r > 0.0)
}

/// The short name of a Maya linear unit (`centimeter` -> `cm`), as `currentUnit` prints it.
pub(super) fn short_linear_unit(unit: &str) -> &str {
    match unit {
        "millimeter" => "mm",
        "centimeter" => "cm",
        "meter" => "m",
        "kilometer" => "km",
        "inch" => "in",
        "foot" => "ft",
        "yard" => "yd",
        "mile" => "mi",
        other => other,
    }
}

pub(super) fn short_angular_unit(unit: &str) -> &str {
    match unit {
        "degree" => "deg",
        "radian" => "rad",
        other => other,
    }
}

/// Degrees per unit of a Maya angular unit.
pub(super) fn degrees_per(unit: &str) -> Option<f64> {
    match unit {
        "deg" | "degree" => Some(1.0),
        "rad" | "radian" => Some(180.0 / std::f64::consts::PI),
        "min" | "minute" => Some(1.0 / 60.0),
        "sec" | "second" => Some(1.0 / 3600.0),
        _ => None,
    }
}
