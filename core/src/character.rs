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

/// Characters that share controllers, trained into one model; or one character's manners (the
/// ways its animators shape the same sounds), trained into one model that keys in the manner a
/// shot names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cast {
    /// The members, as publishes name them: `publish.json`'s `character`, or its `manner` for a
    /// cast by manner.
    pub members: Vec<String>,
    /// What a member is: a character (the default), or a manner of this config's character.
    #[serde(default, skip_serializing_if = "CastBy::is_character")]
    pub by: CastBy,
    /// A cast by manner: the manner of the shots and drops that name none (required there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub default: Option<String>,
    /// Whether the networks are told which member speaks (one one-hot column per member beside
    /// the emotion weights). `false` trains one shared model that does not know: the "diluted"
    /// baseline the cast is measured against.
    #[serde(default = "yes")]
    pub condition: bool,
}

fn yes() -> bool {
    true
}

impl Cast {
    /// A conditioned cast of the characters `members`.
    pub fn of_characters(members: Vec<String>) -> Cast {
        Cast {
            members,
            by: CastBy::Character,
            default: None,
            condition: true,
        }
    }

    /// A conditioned cast of one character's `manners`, keying in `default` where none is named.
    pub fn of_manners(manners: Vec<String>, default: &str) -> Cast {
        Cast {
            by: CastBy::Manner,
            default: Some(default.to_string()),
            ..Cast::of_characters(manners)
        }
    }
}

/// What a cast's members are (`[cast] by = "character" | "manner"`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CastBy {
    /// Characters that share controllers (publishes name them by `character`).
    #[default]
    Character,
    /// Manners of one character (publishes name them by `manner`).
    Manner,
}

impl CastBy {
    fn is_character(&self) -> bool {
        *self == CastBy::Character
    }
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
    /// cast's members (a cast by manner is of its own name).
    pub fn accepts(&self, name: &str) -> bool {
        self.speakers().any(|s| s == name)
    }

    /// The characters whose publishes train this config and whose drops it keys: a cast's
    /// members, else (a cast by manner too) its own name.
    pub fn speakers(&self) -> impl Iterator<Item = &str> {
        let members = match &self.cast {
            Some(cast) if cast.by == CastBy::Character => cast.members.as_slice(),
            _ => std::slice::from_ref(&self.name),
        };
        members.iter().map(String::as_str)
    }

    /// The cast by manner this config is, if it is one.
    pub fn manners(&self) -> Option<&Cast> {
        self.cast.as_ref().filter(|c| c.by == CastBy::Manner)
    }

    /// The member a take (or a drop) of `character` in `manner` belongs to: for a cast by
    /// manner, the manner it names, else the cast's default; otherwise the character.
    pub fn member_of<'a>(&'a self, character: &'a str, manner: Option<&'a str>) -> &'a str {
        match self.manners() {
            Some(cast) => manner.or(cast.default.as_deref()).unwrap_or_default(),
            None => character,
        }
    }

    /// Why a publish in `manner` cannot be trained on, if so: a cast by manner knows only the
    /// manners it lists (a character without manners ignores the label).
    pub fn manner_problem(&self, manner: Option<&str>) -> Option<String> {
        let cast = self.manners()?;
        let m = manner?;
        (!cast.members.iter().any(|x| x == m)).then(|| {
            format!(
                "its manner {m:?} is not one of {:?}'s manners ({}): publish it in one of them, \
                 or add it to `cast.members`",
                self.name,
                cast.members.join(", ")
            )
        })
    }

    /// [`Self::member_of`] a take.
    pub fn member<'a>(&'a self, take: &'a crate::dataset::Take) -> &'a str {
        self.member_of(&take.character, take.manner.as_deref())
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
    match (cast.by, &cast.default) {
        (CastBy::Manner, None) => Err(
            "`cast.default` is missing: a cast by manner names the manner of the shots and drops \
             that name none"
                .into(),
        ),
        (CastBy::Manner, Some(d)) if !seen.contains(d.as_str()) => {
            Err(format!("`cast.default` {d:?} is not one of `cast.members`"))
        }
        (CastBy::Character, Some(_)) => Err(
            "`cast.default` is for a cast by manner: a cast of characters is told who speaks"
                .into(),
        ),
        _ => Ok(()),
    }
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

    #[test]
    fn a_cast_by_manner_is_one_character_whose_takes_name_their_manner() {
        let text = r#"
            name = "shirley"
            [cast]
            by = "manner"
            members = ["pucker", "funnel"]
            default = "pucker"
        "#;
        let c = Character::from_toml(text, Path::new("shirley.toml")).unwrap();
        // Its publishes and drops are the character's own; the members are manners.
        assert!(c.accepts("shirley") && !c.accepts("pucker"));
        assert_eq!(c.speakers().collect::<Vec<_>>(), ["shirley"]);
        assert_eq!(c.conditioned_members(), ["pucker", "funnel"]);
        assert_eq!(c.member_of("shirley", Some("funnel")), "funnel");
        assert_eq!(c.member_of("shirley", None), "pucker");
        assert_eq!(c.manner_problem(Some("funnel")), c.manner_problem(None));
        let problem = c.manner_problem(Some("round")).unwrap();
        assert!(
            problem.contains("\"round\" is not one of \"shirley\"'s manners (pucker, funnel)"),
            "{problem}"
        );
        assert_eq!(
            Character::new("ann", 24.0).manner_problem(Some("round")),
            None
        );
        let sad: BTreeMap<String, f64> = [("sad".to_string(), 1.0)].into();
        let cond = c.condition(&sad, c.member_of("shirley", Some("funnel")));
        assert_eq!(cond[DEFAULT_EMOTIONS.len()..], [0.0, 1.0]);
        // A cast of characters ignores a take's manner.
        let duo = Character::from_toml(
            "name = \"duo\"\n[cast]\nmembers = [\"ann\", \"bob\"]\n",
            Path::new("duo.toml"),
        )
        .unwrap();
        assert_eq!(duo.member_of("bob", Some("funnel")), "bob");
        assert!(duo.manners().is_none() && c.manners().is_some());
        for (bad, says) in [
            (
                "by = \"manner\"\nmembers = [\"a\"]",
                "`cast.default` is missing",
            ),
            (
                "by = \"manner\"\nmembers = [\"a\"]\ndefault = \"b\"",
                "\"b\" is not one of",
            ),
            (
                "members = [\"a\"]\ndefault = \"a\"",
                "is for a cast by manner",
            ),
            ("by = \"mood\"\nmembers = [\"a\"]", "unknown variant `mood`"),
        ] {
            let text = format!("name = \"shirley\"\n[cast]\n{bad}\n");
            let e = Character::from_toml(&text, Path::new("s.toml")).unwrap_err();
            assert!(e.to_string().contains(says), "{bad}: {e}");
        }
    }
}
