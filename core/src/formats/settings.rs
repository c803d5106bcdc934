//! The settings sidecar `<name>.json` (format `audio2rig-settings`, version 1) dropped beside a WAV,
//! and the same settings echoed inside a key file. Every field is optional; absent means "the
//! character's default". docs/formats.md documents each field.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};

use super::{check_finite, check_weights, json};
use crate::limits::{
    MAX_EMOTION_KEYS, MAX_FRAME_NUMBER, MAX_KEY_DENSITY, MAX_SMOOTH_SIGMA, MAX_STEP_FRAMES,
};
use crate::{Error, Result};

pub const FORMAT: &str = "audio2rig-settings";
pub const VERSION: u64 = 1;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Animate for this character instead of the one the folder implies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub character: Option<String>,
    /// Key in this manner (a model of a cast by manner, docs/character.md "Manners"); absent:
    /// the cast's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manner: Option<String>,
    /// The emotion conditioning: constant weights or weights keyed over time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub emotion: Option<EmotionSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub filters: Option<Filters>,
    /// Gaussian smoothing sigma in frames by part name (`{"mouth": 1.0}`), overriding the
    /// character config's; 0 turns it off.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub smooth: BTreeMap<String, f64>,
    /// Multiplies the number of keys KeyNet places (0.5 half as many, 2 twice); > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key_density: Option<f64>,
    /// Stepped keys for 2D shows: every key holds its value (step tangents) for at least this many
    /// frames before the next; >= 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stepped: Option<u32>,
    /// The shot frame at which the WAV's first sample plays (the sound's offset): the key file's
    /// frames start there. Absent: the shot's published `audio_start_frame`, else 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_frame: Option<i64>,
}

/// Emotion weights, either for the whole take or keyed over time (linear between keys, held
/// before the first and after the last).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum EmotionSpec {
    /// `{"happy": 0.7, "sad": 0.3}`
    Constant(BTreeMap<String, f64>),
    /// `[{"frame": 0, "weights": {"happy": 1.0}}, {"frame": 48, "weights": {"sad": 1.0}}]`
    Keys(Vec<EmotionKey>),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmotionKey {
    pub frame: f64,
    pub weights: BTreeMap<String, f64>,
}

// By hand rather than `untagged`, whose error ("did not match any variant") says nothing useful.
impl<'de> Deserialize<'de> for EmotionSpec {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        let value = serde_json::Value::deserialize(deserializer)?;
        match value {
            serde_json::Value::Object(_) => serde_json::from_value(value)
                .map(EmotionSpec::Constant)
                .map_err(|e| D::Error::custom(format!("emotion weights: {e}"))),
            serde_json::Value::Array(_) => serde_json::from_value(value)
                .map(EmotionSpec::Keys)
                .map_err(|e| D::Error::custom(format!("emotion keys: {e}"))),
            other => Err(D::Error::custom(format!(
                "emotion must be weights ({{\"happy\": 1.0}}) or keys ([{{\"frame\": 0, \"weights\": {{...}}}}]), got {other}"
            ))),
        }
    }
}

impl EmotionSpec {
    /// The weights at `frame`: linear between keys, held outside them. Names missing from one
    /// side of a segment count as 0 there.
    pub fn at(&self, frame: f64) -> BTreeMap<String, f64> {
        let keys = match self {
            EmotionSpec::Constant(w) => return w.clone(),
            EmotionSpec::Keys(keys) => keys,
        };
        match keys.as_slice() {
            [] => BTreeMap::new(),
            [first, ..] if frame <= first.frame => first.weights.clone(),
            [.., last] if frame >= last.frame => last.weights.clone(),
            _ => {
                let next = keys.partition_point(|k| k.frame <= frame);
                let (a, b) = (&keys[next - 1], &keys[next]);
                let t = (frame - a.frame) / (b.frame - a.frame);
                let mut out = BTreeMap::new();
                for name in a.weights.keys().chain(b.weights.keys()) {
                    let wa = a.weights.get(name).copied().unwrap_or(0.0);
                    let wb = b.weights.get(name).copied().unwrap_or(0.0);
                    out.insert(name.clone(), wa + (wb - wa) * t);
                }
                out
            }
        }
    }
}

/// Emotion weights as the command line spells them (`audio2rig infer --emotion` and
/// `--emotion-key FRAME:...`, `audio2rig publish --emotion`); docs/character.md, "Emotions",
/// documents the grammar. Each item of `items` (one flag value each) is a comma-separated list of
/// entries `name` or `name=weight`: blanks around an entry, its name and its weight are ignored,
/// empty entries are skipped, a bare name weighs 1, a weight is a finite number >= 0 (the
/// decoder clamps its inputs to 1), and a name given again takes its last weight. `flag` names
/// the flag in errors, which quote the bad entry.
pub fn parse_emotion_weights<'a>(
    items: impl IntoIterator<Item = &'a str>,
    flag: &str,
) -> Result<BTreeMap<String, f64>> {
    let mut out = BTreeMap::new();
    let entries = items
        .into_iter()
        .flat_map(|item| item.split(','))
        .map(str::trim)
        .filter(|e| !e.is_empty());
    for entry in entries {
        let (name, weight) = match entry.split_once('=') {
            Some((name, w)) => {
                let w = w.trim();
                let weight: f64 = w.parse().map_err(|_| {
                    Error::Invalid(format!(
                        "{flag} {entry:?}: the weight {w:?} is not a number"
                    ))
                })?;
                (name.trim(), weight)
            }
            None => (entry, 1.0),
        };
        if name.is_empty() {
            return Err(Error::Invalid(format!("{flag} {entry:?}: no emotion name")));
        }
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(Error::Invalid(format!(
                "{flag} {entry:?}: weights are numbers >= 0, got {weight}"
            )));
        }
        out.insert(name.to_string(), weight);
    }
    Ok(out)
}

/// Post-processing of the predicted curves, applied in this order: value, rate, tangent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Filters {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<ValueFilter>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tangent: Option<TangentFilter>,
    /// Animate on Ns: key frames snap to every `rate`-th frame from the start frame (2 = on 2s);
    /// >= 1, 1 = on 1s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate: Option<u32>,
}

/// `v' = clamp(gain * v + offset, min, max)`, then `|v'| < threshold` becomes 0 (kills the
/// flutter of a mouth that should rest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueFilter {
    #[serde(default = "one")]
    pub gain: f64,
    #[serde(default)]
    pub offset: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    #[serde(default)]
    pub threshold: f64,
}

fn one() -> f64 {
    1.0
}

impl Default for ValueFilter {
    fn default() -> Self {
        ValueFilter {
            gain: 1.0,
            offset: 0.0,
            min: None,
            max: None,
            threshold: 0.0,
        }
    }
}

impl ValueFilter {
    pub fn apply(&self, v: f64) -> f64 {
        let mut v = self.gain * v + self.offset;
        if let Some(min) = self.min {
            v = v.max(min);
        }
        if let Some(max) = self.max {
            v = v.min(max);
        }
        if v.abs() < self.threshold { 0.0 } else { v }
    }
}

/// Which slopes the keys get.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum TangentFilter {
    /// KeyNet's predicted slopes.
    #[default]
    Model,
    /// Fritsch-Carlson slopes from the key values (no overshoot), as the reduction rule makes.
    Clamped,
    /// Every slope 0: ease in and out of every key.
    Flat,
    /// Secants to the neighbouring keys.
    Linear,
}

impl Settings {
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::Invalid)
    }

    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        if let Some(c) = &self.character
            && c.trim().is_empty()
        {
            return Err("character is empty".into());
        }
        if let Some(m) = &self.manner
            && m.trim().is_empty()
        {
            return Err("manner is empty".into());
        }
        match &self.emotion {
            None => {}
            Some(EmotionSpec::Constant(w)) => check_weights(w, "emotion")?,
            Some(EmotionSpec::Keys(keys)) => {
                if keys.is_empty() {
                    return Err("emotion: the list of keys is empty".into());
                }
                if keys.len() > MAX_EMOTION_KEYS {
                    return Err(format!(
                        "emotion: {} keys, more than the {MAX_EMOTION_KEYS} allowed",
                        keys.len()
                    ));
                }
                for (i, k) in keys.iter().enumerate() {
                    check_finite(k.frame, || format!("emotion[{i}].frame"))?;
                    if k.frame.abs() > MAX_FRAME_NUMBER {
                        return Err(format!(
                            "emotion[{i}].frame {} is beyond +-{MAX_FRAME_NUMBER:e}",
                            k.frame
                        ));
                    }
                    check_weights(&k.weights, &format!("emotion[{i}]"))?;
                }
                for (i, pair) in keys.windows(2).enumerate() {
                    if pair[1].frame <= pair[0].frame {
                        return Err(format!(
                            "emotion keys out of frame order or duplicate: emotion[{}] at frame {} follows \
                             emotion[{i}] at frame {}",
                            i + 1,
                            pair[1].frame,
                            pair[0].frame
                        ));
                    }
                }
            }
        }
        if let Some(filters) = &self.filters {
            if let Some(v) = &filters.value {
                check_finite(v.gain, || "filters.value.gain".into())?;
                check_finite(v.offset, || "filters.value.offset".into())?;
                check_finite(v.threshold, || "filters.value.threshold".into())?;
                if v.threshold < 0.0 {
                    return Err(format!(
                        "filters.value.threshold is negative ({})",
                        v.threshold
                    ));
                }
                for (name, bound) in [("min", v.min), ("max", v.max)] {
                    if let Some(b) = bound {
                        check_finite(b, || format!("filters.value.{name}"))?;
                    }
                }
                if let (Some(min), Some(max)) = (v.min, v.max)
                    && min > max
                {
                    return Err(format!(
                        "filters.value.min {min} is above filters.value.max {max}"
                    ));
                }
            }
            if let Some(rate) = filters.rate
                && !(1..=MAX_STEP_FRAMES).contains(&rate)
            {
                return Err(format!(
                    "filters.rate is {rate}; it must be 1 to {MAX_STEP_FRAMES} (frames per key step)"
                ));
            }
        }
        for (part, &sigma) in &self.smooth {
            check_finite(sigma, || format!("smooth[{part:?}]"))?;
            if sigma < 0.0 {
                return Err(format!("smooth[{part:?}] is negative ({sigma})"));
            }
            if sigma > MAX_SMOOTH_SIGMA {
                return Err(format!(
                    "smooth[{part:?}] is {sigma} frames; the sigma may be at most \
                     {MAX_SMOOTH_SIGMA} frames"
                ));
            }
        }
        if let Some(d) = self.key_density {
            check_finite(d, || "key_density".into())?;
            if d <= 0.0 || d > MAX_KEY_DENSITY {
                return Err(format!(
                    "key_density is {d}; it must be above 0 and at most {MAX_KEY_DENSITY}"
                ));
            }
        }
        if let Some(hold) = self.stepped
            && !(1..=MAX_STEP_FRAMES).contains(&hold)
        {
            return Err(format!(
                "stepped is {hold}; it must be 1 to {MAX_STEP_FRAMES} (the minimum hold in frames)"
            ));
        }
        Ok(())
    }
}

impl json::JsonFormat for Settings {
    const FORMAT: &'static str = FORMAT;
    const VERSION: u64 = VERSION;
    const PRETTY: bool = true;

    fn check_content(&self) -> std::result::Result<(), String> {
        self.check()
    }
}

pub fn read(path: &Path) -> Result<Settings> {
    json::read(path)
}

pub fn from_str(text: &str, name: impl AsRef<Path>) -> Result<Settings> {
    from_slice(text.as_bytes(), name)
}

pub fn from_slice(bytes: &[u8], name: impl AsRef<Path>) -> Result<Settings> {
    json::from_slice(bytes, name.as_ref())
}

pub fn to_vec(settings: &Settings) -> Result<Vec<u8>> {
    json::encode(settings)
}

pub fn write(path: &Path, settings: &Settings) -> Result<()> {
    json::write(path, settings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(items: &[&str]) -> Result<BTreeMap<String, f64>> {
        parse_emotion_weights(items.iter().copied(), "--emotion")
    }

    fn weights(pairs: &[(&str, f64)]) -> BTreeMap<String, f64> {
        pairs.iter().map(|&(n, w)| (n.to_string(), w)).collect()
    }

    #[test]
    fn emotion_weights_parse_in_every_spelling() {
        let mix = weights(&[("happy", 0.3), ("sad", 0.7)]);
        // infer's one value, comma-separated, with blanks and empty entries anywhere
        assert_eq!(parse(&["sad=0.7,happy=0.3"]).unwrap(), mix);
        assert_eq!(parse(&[" sad = 0.7 , happy=0.3, ,"]).unwrap(), mix);
        // publish's repeated flag, and both at once
        assert_eq!(parse(&["sad=0.7", "happy=0.3"]).unwrap(), mix);
        assert_eq!(parse(&["sad=0.7,happy=0.3", ""]).unwrap(), mix);
        // a bare name weighs 1; weights are any finite number >= 0
        assert_eq!(
            parse(&["happy", "sad=0.5"]).unwrap(),
            weights(&[("happy", 1.0), ("sad", 0.5)])
        );
        assert_eq!(
            parse(&["angry,sad=2,happy=1e-3,fearful=0"]).unwrap(),
            weights(&[
                ("angry", 1.0),
                ("fearful", 0.0),
                ("happy", 1e-3),
                ("sad", 2.0)
            ])
        );
        // a name with blanks inside stays one name; a name given again keeps its last weight
        assert_eq!(
            parse(&["very sad=0.5"]).unwrap(),
            weights(&[("very sad", 0.5)])
        );
        assert_eq!(
            parse(&["sad=0.2,sad=0.9"]).unwrap(),
            weights(&[("sad", 0.9)])
        );
        assert!(parse(&[]).unwrap().is_empty());
        assert!(parse(&[" , "]).unwrap().is_empty());
    }

    #[test]
    fn bad_emotion_entries_are_named() {
        for (bad, entry, why) in [
            (
                "happy=1,sad=lots",
                "\"sad=lots\"",
                "the weight \"lots\" is not a number",
            ),
            ("sad=", "\"sad=\"", "is not a number"),
            ("sad=0.5=1", "\"sad=0.5=1\"", "is not a number"),
            ("=1", "\"=1\"", "no emotion name"),
            ("happy, =0.5", "\"=0.5\"", "no emotion name"),
            ("sad=-1", "\"sad=-1\"", ">= 0"),
            ("sad=inf", "\"sad=inf\"", ">= 0"),
            ("sad=NaN", "\"sad=NaN\"", ">= 0"),
        ] {
            let err = parse(&[bad]).unwrap_err().to_string();
            assert!(err.contains("--emotion"), "{bad}: {err}");
            assert!(err.contains(entry), "{bad}: {err}");
            assert!(err.contains(why), "{bad}: {err}");
        }
    }
}
