//! Tangents: Maya's tangent angles as our slopes and back, and the slopes of the tangent types a
//! file may hold.

use crate::curve::Key;

/// A slope (value units per frame) as Maya's tangent angle in a unit of `deg_per_unit` degrees:
/// `atan(slope)`, time in frames and the value in its UI unit.
pub fn slope_to_angle(slope: f64, deg_per_unit: f64) -> f64 {
    slope.atan().to_degrees() / deg_per_unit
}

/// Maya's tangent angle (in a unit of `deg_per_unit` degrees) as a slope per frame: `tan(angle)`.
pub fn angle_to_slope(angle: f64, deg_per_unit: f64) -> f64 {
    (angle * deg_per_unit).to_radians().tan()
}

/// A key's tangent type, Maya's names grouped by the slope rule they get.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Tangent {
    Fixed,
    Linear,
    Flat,
    Step,
    Spline,
    Clamped,
    Plateau,
}

impl Tangent {
    pub(super) fn parse(word: &str) -> Option<Self> {
        Some(match word {
            "fixed" => Tangent::Fixed,
            "linear" => Tangent::Linear,
            "flat" => Tangent::Flat,
            "step" | "stepnext" => Tangent::Step,
            "spline" | "smooth" | "global" | "slow" | "fast" => Tangent::Spline,
            "clamped" => Tangent::Clamped,
            "auto" | "plateau" => Tangent::Plateau,
            _ => return None,
        })
    }
}

/// A key line as read: its tangents' types, and their angles where `fixed`.
pub(super) struct RawKey {
    pub(super) frame: f64,
    pub(super) value: f64,
    pub(super) tangent_in: (Tangent, Option<f64>),
    pub(super) tangent_out: (Tangent, Option<f64>),
}

/// Slopes (value per frame) for each key from its tangent types:
/// - `fixed`: `tan(angle)`, exact (the angle is in UI units: frames and the header's units);
/// - `linear`: the secant to the neighbouring key on that side;
/// - `flat`, `step`, `stepnext`: 0 (a step's hold is not representable as Hermite; it eases);
/// - `spline` (and `global`, `slow`, `fast`): Catmull-Rom, the secant between the neighbours;
/// - `clamped`, `auto`, `plateau`: as spline but 0 at a local extremum or a flat neighbour (no
///   overshoot), which is close to Maya's rules.
pub(super) fn slopes_for(raw: &[RawKey], deg_per_unit: f64) -> Vec<Key> {
    let n = raw.len();
    let secant = |a: usize, b: usize| {
        let dt = raw[b].frame - raw[a].frame;
        if dt > 0.0 {
            (raw[b].value - raw[a].value) / dt
        } else {
            0.0
        }
    };
    let auto = |i: usize, clamp: bool| -> f64 {
        let (prev, next) = (i.checked_sub(1), (i + 1 < n).then_some(i + 1));
        match (prev, next) {
            (Some(a), Some(b)) => {
                let (s0, s1) = (secant(a, i), secant(i, b));
                if clamp && (s0 * s1 <= 0.0) {
                    0.0
                } else {
                    secant(a, b)
                }
            }
            (None, Some(b)) if !clamp => secant(i, b),
            (Some(a), None) if !clamp => secant(a, i),
            _ => 0.0,
        }
    };
    (0..n)
        .map(|i| {
            let slope = |(t, angle): (Tangent, Option<f64>), incoming: bool| match t {
                Tangent::Fixed => angle_to_slope(angle.unwrap_or(0.0), deg_per_unit),
                Tangent::Linear => match (incoming, i.checked_sub(1), (i + 1 < n).then_some(i + 1))
                {
                    (true, Some(a), _) => secant(a, i),
                    (false, _, Some(b)) => secant(i, b),
                    (true, None, Some(b)) => secant(i, b),
                    (false, Some(a), None) => secant(a, i),
                    _ => 0.0,
                },
                Tangent::Flat | Tangent::Step => 0.0,
                Tangent::Spline => auto(i, false),
                Tangent::Clamped | Tangent::Plateau => auto(i, true),
            };
            Key {
                frame: raw[i].frame,
                value: raw[i].value,
                in_slope: slope(raw[i].tangent_in, true),
                out_slope: slope(raw[i].tangent_out, false),
            }
        })
        .collect()
}
