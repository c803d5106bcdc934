//! Curve math: keys, the Hermite evaluation of DESIGN.md, the reduction rule, resampling.

use serde::{Deserialize, Serialize};

/// One key of a channel: a value at a frame with the slopes (value units per frame) on each side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Key {
    pub frame: f64,
    pub value: f64,
    pub in_slope: f64,
    pub out_slope: f64,
}
