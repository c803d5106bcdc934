//! The character config (TOML): name, frame rate, emotion names and the face parts, each a list of
//! channel patterns. A channel belongs to the first part whose patterns match it. A config with a
//! `[cast]` table is a cast: characters that share controllers, trained into one model that takes
//! the character as a condition beside the emotions (docs/character.md, "Casts").

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The six emotions a character gets when its config names none.
pub const DEFAULT_EMOTIONS: [&str; 6] =
    ["neutral", "happy", "sad", "angry", "fearful", "surprised"];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Character {
    pub name: String,
    #[serde(default = "default_fps")]
    pub fps: f64,
    #[serde(default = "default_emotions")]
    pub emotions: Vec<String>,
    #[serde(default = "default_parts", rename = "part")]
    pub parts: Vec<Part>,
    /// Present when this config is a cast: the characters it trains together.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cast: Option<Cast>,
}

/// Characters that share controllers, trained into one model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cast {
    /// The members, as publishes name them (`publish.json`'s `character`).
    pub members: Vec<String>,
    /// Whether the networks are told which member speaks (one one-hot column per member beside
    /// the emotion weights). `false` trains one shared model that does not know: the "diluted"
    /// baseline the cast is measured against.
    #[serde(default = "yes")]
    pub condition: bool,
}

fn yes() -> bool {
    true
}

/// A face part: the channels one set of networks animates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub name: String,
    /// Glob patterns (`*` any run, `?` one character), matched case-insensitively against the whole
    /// `node.attribute` channel name.
    pub patterns: Vec<String>,
    /// Gaussian smoothing of the part's curves, sigma in frames (0 = none).
    #[serde(default)]
    pub smooth: f64,
}

/// A character's emotions and face parts (a bundle header carries the character: a hostile one
/// must not size the networks' condition vector).
const MAX_EMOTIONS: usize = 256;
const MAX_PARTS: usize = 256;
const MAX_MEMBERS: usize = 256;

fn default_fps() -> f64 {
    24.0
}

fn default_emotions() -> Vec<String> {
    DEFAULT_EMOTIONS.iter().map(|s| s.to_string()).collect()
}

/// The default parts (docs/design.md, "The learning core"); teeth, lips and cheeks move with the
/// mouth.
fn default_parts() -> Vec<Part> {
    let part = |name: &str, patterns: &[&str]| Part {
        name: name.into(),
        patterns: patterns.iter().map(|s| s.to_string()).collect(),
        smooth: 0.0,
    };
    vec![
        part(
            "mouth",
            &[
                "*mouth*", "*jaw*", "*lip*", "*tooth*", "*teeth*", "*cheek*", "*chin*",
            ],
        ),
        part("tongue", &["*tongue*"]),
        part("upper", &["*brow*", "*eye*", "*nose*", "*lid*"]),
    ]
}

impl Character {
    /// A character with the default emotions and parts.
    pub fn new(name: impl Into<String>, fps: f64) -> Self {
        Character {
            name: name.into(),
            fps,
            emotions: default_emotions(),
            parts: default_parts(),
            cast: None,
        }
    }

    /// The members the networks are conditioned on, in the condition's order (empty: not a cast,
    /// or a cast trained without the condition).
    pub fn conditioned_members(&self) -> &[String] {
        match &self.cast {
            Some(cast) if cast.condition => &cast.members,
            _ => &[],
        }
    }

    /// Whether publishes of character `name` belong to this config: its own name, or one of the
    /// cast's members.
    pub fn accepts(&self, name: &str) -> bool {
        match &self.cast {
            Some(cast) => cast.members.iter().any(|m| m == name),
            None => self.name == name,
        }
    }

    /// The width of the networks' condition: one weight per emotion, then one column per
    /// conditioned member.
    pub fn condition_len(&self) -> usize {
        self.emotions.len() + self.conditioned_members().len()
    }

    /// The condition of a take or a drop: one weight per emotion of the character, in its order
    /// (labels the character does not know are ignored; no labels is all zeros, i.e. neutral),
    /// then, for a conditioned cast, the one-hot of `member` (all zeros for a name the cast does
    /// not have: the cast's average).
    pub fn condition(&self, emotion: &BTreeMap<String, f64>, member: &str) -> Vec<f32> {
        let members = self.conditioned_members();
        self.emotions
            .iter()
            .map(|e| emotion.get(e).copied().unwrap_or(0.0) as f32)
            .chain(members.iter().map(|m| f32::from(u8::from(m == member))))
            .collect()
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let character: Character = toml::from_str(text)
            .map_err(|e| Error::format(path, format!("bad character config: {e}")))?;
        character
            .validate()
            .map_err(|reason| Error::format(path, reason))?;
        Ok(character)
    }

    pub(crate) fn validate(&self) -> std::result::Result<(), String> {
        if self.name.trim().is_empty() {
            return Err("`name` is empty".into());
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(format!("`fps` must be a positive number, got {}", self.fps));
        }
        crate::limits::check_fps(self.fps, "`fps`")?;
        if self.emotions.is_empty() {
            return Err("`emotions` is empty: give at least one emotion name".into());
        }
        if self.emotions.len() > MAX_EMOTIONS || self.parts.len() > MAX_PARTS {
            return Err(format!(
                "{} emotions and {} parts: at most {MAX_EMOTIONS} and {MAX_PARTS}",
                self.emotions.len(),
                self.parts.len()
            ));
        }
        if let Some(cast) = &self.cast {
            validate_cast(cast)?;
        }
        let mut seen = std::collections::HashSet::new();
        for part in &self.parts {
            if !seen.insert(part.name.as_str()) {
                return Err(format!("part `{}` is defined twice", part.name));
            }
            if part.patterns.is_empty() {
                return Err(format!("part `{}` has no patterns", part.name));
            }
            if !(part.smooth.is_finite()
                && (0.0..=crate::limits::MAX_SMOOTH_SIGMA).contains(&part.smooth))
            {
                return Err(format!(
                    "part `{}`: `smooth` must be 0 to {} frames, got {}",
                    part.name,
                    crate::limits::MAX_SMOOTH_SIGMA,
                    part.smooth
                ));
            }
        }
        Ok(())
    }

    /// The part a channel belongs to: the first whose patterns match, if any.
    pub fn part_of(&self, channel: &str) -> Option<&Part> {
        self.parts
            .iter()
            .find(|p| p.patterns.iter().any(|pat| glob_match(pat, channel)))
    }
}

fn validate_cast(cast: &Cast) -> std::result::Result<(), String> {
    if cast.members.is_empty() || cast.members.len() > MAX_MEMBERS {
        return Err(format!(
            "`cast.members` has {} names: give 1 to {MAX_MEMBERS}",
            cast.members.len()
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for m in &cast.members {
        if m.trim().is_empty() {
            return Err("`cast.members` has an empty name".into());
        }
        if !seen.insert(m.as_str()) {
            return Err(format!("`cast.members` names {m:?} twice"));
        }
    }
    Ok(())
}

/// Case-insensitive glob match of the whole text: `*` any run (also empty), `?` one character.
pub fn glob_match(pattern: &str, text: &str) -> bool {
    let p: Vec<char> = pattern.to_lowercase().chars().collect();
    let t: Vec<char> = text.to_lowercase().chars().collect();
    // Iterative matcher with backtracking to the last star: linear in practice, no recursion.
    let (mut pi, mut ti) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while ti < t.len() {
        if pi < p.len() && (p[pi] == '?' || p[pi] == t[ti]) {
            pi += 1;
            ti += 1;
        } else if pi < p.len() && p[pi] == '*' {
            star = Some((pi, ti));
            pi += 1;
        } else if let Some((sp, st)) = star {
            pi = sp + 1;
            ti = st + 1;
            star = Some((sp, st + 1));
        } else {
            return false;
        }
    }
    p[pi..].iter().all(|&c| c == '*')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs() {
        assert!(glob_match("*mouth*", "FgBlendShape.mouth_funnel_dl"));
        assert!(glob_match("*JAW*", "jaw_ctrl.translateY"));
        assert!(glob_match("jaw_ctrl.translate?", "jaw_ctrl.translateY"));
        assert!(!glob_match("*tongue", "tongue_ctrl.rx"));
        assert!(glob_match("*", ""));
        assert!(!glob_match("a*b", "acbd"));
    }

    #[test]
    fn first_matching_part_wins() {
        let c = Character::new("shirley", 30.0);
        assert_eq!(
            c.part_of("FgBlendShape.mouth_funnel_dl").unwrap().name,
            "mouth"
        );
        assert_eq!(c.part_of("FgBlendShape.tongue_d").unwrap().name, "tongue");
        assert_eq!(
            c.part_of("FgBlendShape.brow_raise_l").unwrap().name,
            "upper"
        );
        assert!(c.part_of("head_ctrl.rotateY").is_none());
    }

    #[test]
    fn reads_toml_and_names_bad_keys() {
        let text = r#"
            name = "shirley"
            fps = 30
            emotions = ["happy", "sad"]
            [[part]]
            name = "mouth"
            patterns = ["*mouth*"]
            smooth = 1.5
        "#;
        let c = Character::from_toml(text, Path::new("shirley.toml")).unwrap();
        assert_eq!(c.parts.len(), 1);
        assert_eq!(c.emotions, ["happy", "sad"]);
        let bad =
            Character::from_toml("name = \"x\"\nfsp = 30\n", Path::new("x.toml")).unwrap_err();
        let msg = bad.to_string();
        assert!(msg.contains("x.toml") && msg.contains("fsp"), "{msg}");
        let bad =
            Character::from_toml("name = \"x\"\nfps = -1\n", Path::new("x.toml")).unwrap_err();
        assert!(bad.to_string().contains("fps"));
    }

    #[test]
    fn a_cast_conditions_on_its_members_after_the_emotions() {
        let text = r#"
            name = "duo"
            emotions = ["happy", "sad"]
            [cast]
            members = ["ann", "bob"]
        "#;
        let c = Character::from_toml(text, Path::new("duo.toml")).unwrap();
        assert!(c.accepts("ann") && c.accepts("bob") && !c.accepts("duo"));
        assert_eq!(c.condition_len(), 4);
        let sad: BTreeMap<String, f64> = [("sad".to_string(), 0.5)].into();
        assert_eq!(c.condition(&sad, "bob"), [0.0, 0.5, 0.0, 1.0]);
        // Not a member: the cast's average (no member column set).
        assert_eq!(c.condition(&sad, "carl"), [0.0, 0.5, 0.0, 0.0]);
        // Without the condition (the shared baseline), the emotions alone.
        let mut shared = c.clone();
        shared.cast.as_mut().unwrap().condition = false;
        assert_eq!(shared.condition(&sad, "bob"), [0.0, 0.5]);
        assert!(shared.conditioned_members().is_empty() && shared.accepts("ann"));
        // A single character: its own name, emotions alone.
        let one = Character::new("ann", 24.0);
        assert!(one.accepts("ann") && !one.accepts("bob"));
        assert_eq!(one.condition_len(), DEFAULT_EMOTIONS.len());
        for (bad, says) in [
            ("members = []", "1 to"),
            ("members = [\"a\", \"a\"]", "twice"),
            ("members = [\" \"]", "empty name"),
            ("members = [\"a\"]\nconditon = true", "conditon"),
        ] {
            let text = format!("name = \"duo\"\n[cast]\n{bad}\n");
            let e = Character::from_toml(&text, Path::new("duo.toml")).unwrap_err();
            assert!(e.to_string().contains(says), "{bad}: {e}");
        }
    }
}
