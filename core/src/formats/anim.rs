//! `anim.json` (format `audio2rig-anim`, version 1): the animation of one shot, as a list of
//! channels each with the animator's keys, dense per-frame samples, or both.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::units::{CurveType, Units, check_described, curve_type_of};
use super::{
    check_channel_name, check_finite, check_fps, check_keys, check_range, check_unique_names, json,
};
use crate::curve::Key;
use crate::{Error, Result};

pub const FORMAT: &str = "audio2rig-anim";
pub const VERSION: u64 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Anim {
    pub fps: f64,
    /// First frame of the shot (inclusive); `samples[0]` is at this frame.
    pub start_frame: i64,
    /// Last frame of the shot (inclusive).
    pub end_frame: i64,
    pub channels: Vec<AnimChannel>,
    /// The DCC's UI units the values are in (optional; absent in older files: `cm`, `deg`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<Units>,
    /// Each channel's Maya curve type by channel name (optional; a channel without one is
    /// guessed from its attribute name).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub curve_types: BTreeMap<String, CurveType>,
}

/// One controller curve. At least one of `keys` and `samples` is present; an empty list is written
/// as an absent field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnimChannel {
    /// `node.attribute`, without namespace.
    pub name: String,
    /// The animator's keys, in frame order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub keys: Vec<Key>,
    /// The value at every frame from `start_frame` to `end_frame`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<f64>,
}

impl Anim {
    /// Number of frames from `start_frame` to `end_frame` inclusive (0 for a reversed range).
    pub fn frame_count(&self) -> usize {
        usize::try_from(
            self.end_frame
                .saturating_sub(self.start_frame)
                .saturating_add(1),
        )
        .unwrap_or(0)
    }

    /// The channel of that name, if any.
    pub fn channel(&self, name: &str) -> Option<&AnimChannel> {
        self.channels.iter().find(|c| c.name == name)
    }

    /// Everything the format requires that serde's types do not: finite numbers, keys in frame
    /// order, sample counts, unique names.
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::Invalid)
    }

    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        check_fps(self.fps)?;
        check_range(self.start_frame, self.end_frame, self.fps)?;
        if self.channels.is_empty() {
            return Err("no channels".into());
        }
        let frames = self.frame_count();
        for channel in &self.channels {
            check_channel_name(&channel.name)?;
            let owner = format!("channel {:?}", channel.name);
            if channel.keys.is_empty() && channel.samples.is_empty() {
                return Err(format!("{owner} has neither keys nor samples"));
            }
            check_keys(&channel.keys, &owner)?;
            if !channel.samples.is_empty() && channel.samples.len() != frames {
                return Err(format!(
                    "{owner} has {} samples, but frames {}..={} are {frames} (end_frame - start_frame + 1)",
                    channel.samples.len(),
                    self.start_frame,
                    self.end_frame
                ));
            }
            for (i, &v) in channel.samples.iter().enumerate() {
                check_finite(v, || format!("{owner}: samples[{i}]"))?;
            }
        }
        check_unique_names(self.channels.iter().map(|c| c.name.as_str()))?;
        check_described(
            self.units.as_ref(),
            &self.curve_types,
            self.channels.iter().map(|c| c.name.as_str()),
        )
    }

    /// The channel's curve type: recorded, else guessed from its name.
    pub fn curve_type(&self, channel: &str) -> CurveType {
        curve_type_of(&self.curve_types, channel)
    }
}

impl json::JsonFormat for Anim {
    const FORMAT: &'static str = FORMAT;
    const VERSION: u64 = VERSION;
    const PRETTY: bool = false;

    fn check_content(&self) -> std::result::Result<(), String> {
        self.check()
    }
}

pub fn read(path: &Path) -> Result<Anim> {
    json::read(path)
}

pub fn from_str(text: &str, name: impl AsRef<Path>) -> Result<Anim> {
    from_slice(text.as_bytes(), name)
}

pub fn from_slice(bytes: &[u8], name: impl AsRef<Path>) -> Result<Anim> {
    json::from_slice(bytes, name.as_ref())
}

/// The file's bytes (compact JSON: an anim holds thousands of samples).
pub fn to_vec(anim: &Anim) -> Result<Vec<u8>> {
    json::encode(anim)
}

pub fn write(path: &Path, anim: &Anim) -> Result<()> {
    json::write(path, anim)
}
