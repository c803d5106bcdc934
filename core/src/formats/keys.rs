//! `<name>.keys.json` (format `audio2rig-keys`, version 1): the keys inference produced for one
//! dropped WAV. Only the channels the model animates appear.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::anim::Anim;
use super::settings::Settings;
use super::units::{CurveType, Units, check_described, curve_type_of};
use super::{check_channel_name, check_fps, check_keys, check_range, check_unique_names, json};
use crate::curve::Key;
use crate::{Error, Result};

pub const FORMAT: &str = "audio2rig-keys";
pub const VERSION: u64 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyFile {
    pub fps: f64,
    pub start_frame: i64,
    pub end_frame: i64,
    pub character: String,
    /// The model version that made the keys.
    pub model: ModelRef,
    /// The WAV the keys were made from.
    pub audio: AudioRef,
    /// The settings in effect (the sidecar's, without its envelope).
    #[serde(default)]
    pub settings: Settings,
    pub channels: Vec<KeyChannel>,
    /// The UI units of the character's published curves (optional): the `.anim` export's header.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<Units>,
    /// Each channel's Maya curve type, from the character's publishes (optional; else guessed).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub curve_types: BTreeMap<String, CurveType>,
    /// The emotion names the model was trained with, in its order (optional): what the settings'
    /// `emotion` may name.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub emotions: Vec<String>,
    /// The `NNN` of `<name>.vNNN.keys.json` this result was written as (optional; results the
    /// daemon writes have it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result_version: Option<u32>,
    /// What the animator should know about these keys before using them (optional): a manner
    /// the drop left to the cast's default, say. The hooks' pull summary shows them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

/// At most this many notes, each at most this many characters: a key file is read from disk.
pub const MAX_NOTES: usize = 32;
pub const MAX_NOTE_CHARS: usize = 1000;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelRef {
    pub id: String,
    pub version: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AudioRef {
    /// sha256 of the WAV file, lower-case hex.
    pub sha256: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyChannel {
    /// `node.attribute`, without namespace.
    pub name: String,
    /// The face part (character config) whose networks animated it.
    pub part: String,
    /// At least one key, in frame order.
    pub keys: Vec<Key>,
}

impl KeyFile {
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::Invalid)
    }

    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        check_fps(self.fps)?;
        check_range(self.start_frame, self.end_frame, self.fps)?;
        if self.character.trim().is_empty() {
            return Err("character is empty".into());
        }
        if self.model.id.trim().is_empty() {
            return Err("model.id is empty".into());
        }
        let hash = &self.audio.sha256;
        if hash.len() != 64
            || !hash
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Err(format!(
                "audio.sha256 is not a sha256 in lower-case hex: {hash:?}"
            ));
        }
        self.settings
            .check()
            .map_err(|e| format!("settings: {e}"))?;
        for channel in &self.channels {
            check_channel_name(&channel.name)?;
            let owner = format!("channel {:?}", channel.name);
            if channel.part.trim().is_empty() {
                return Err(format!("{owner} has an empty part"));
            }
            if channel.keys.is_empty() {
                return Err(format!("{owner} has no keys"));
            }
            check_keys(&channel.keys, &owner)?;
        }
        check_unique_names(self.channels.iter().map(|c| c.name.as_str()))?;
        if self.result_version == Some(0) {
            return Err("result_version must be 1 or more".into());
        }
        if self.notes.len() > MAX_NOTES {
            return Err(format!(
                "{} notes, more than the {MAX_NOTES} allowed",
                self.notes.len()
            ));
        }
        if let Some(n) = self
            .notes
            .iter()
            .position(|n| n.trim().is_empty() || n.chars().count() > MAX_NOTE_CHARS)
        {
            return Err(format!(
                "notes[{n}] is empty or longer than {MAX_NOTE_CHARS} characters"
            ));
        }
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

    /// Takes the units and the curve types of this file's channels from a publish of the
    /// character (the values it learnt from are in those units).
    pub fn describe_from(&mut self, anim: &Anim) {
        if anim.units.is_some() {
            self.units = anim.units.clone();
        }
        for c in &self.channels {
            if let Some(&t) = anim.curve_types.get(&c.name) {
                self.curve_types.insert(c.name.clone(), t);
            }
        }
    }
}

impl json::JsonFormat for KeyFile {
    const FORMAT: &'static str = FORMAT;
    const VERSION: u64 = VERSION;
    const PRETTY: bool = true;

    fn check_content(&self) -> std::result::Result<(), String> {
        self.check()
    }
}

pub fn read(path: &Path) -> Result<KeyFile> {
    json::read(path)
}

pub fn from_str(text: &str, name: impl AsRef<Path>) -> Result<KeyFile> {
    from_slice(text.as_bytes(), name)
}

pub fn from_slice(bytes: &[u8], name: impl AsRef<Path>) -> Result<KeyFile> {
    json::from_slice(bytes, name.as_ref())
}

pub fn to_vec(keys: &KeyFile) -> Result<Vec<u8>> {
    json::encode(keys)
}

pub fn write(path: &Path, keys: &KeyFile) -> Result<()> {
    json::write(path, keys)
}
