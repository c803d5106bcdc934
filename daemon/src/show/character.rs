//! Which character a WAV is keyed for, and which trained model keys it: the one resolver that
//! the drops (`service/drops/`), the preview API (`service/api/preview.rs`), the publishes'
//! validation and the training scheduler share.
//!
//! A configured character's model serves its own publishes and drops; a cast's model (a
//! `[cast]` config, docs/character.md "Casts") serves those of each of its members, with the
//! member as the condition ([`serving`]). The names a WAV can be keyed for are the speakers
//! ([`speakers`]): the characters that are not casts, and every cast's members.
//!
//! In order: the speaker the WAV names (its sidecar's `character`, or the request's), else the
//! only speaker with a complete publish in the WAV's shot, else the config's
//! `default_character`. Where the two callers have always differed, [`Rules`] says how
//! ([`Rules::DROPS`], [`Rules::PREVIEW`]).

use std::collections::{BTreeMap, BTreeSet};

use audio2rig_core::character::Character;

/// The configured character (its config key, and its config) whose model serves `speaker`:
/// itself, or the cast it is a member of. `None` for a name the config does not know, and for
/// a cast's own name (its model needs to be told which member speaks).
pub fn serving<'a>(
    characters: &'a BTreeMap<String, Character>,
    speaker: &str,
) -> Option<(&'a str, &'a Character)> {
    // The config's checks give every speaker one config at most (config/toml.rs).
    characters
        .iter()
        .find(|(_, c)| c.accepts(speaker))
        .map(|(name, c)| (name.as_str(), c))
}

/// The names whose publishes the model of the configured character `model` trains on (the
/// inverse of [`serving`]): a cast's members, else the character itself.
pub fn publishers<'a>(characters: &'a BTreeMap<String, Character>, model: &'a str) -> Vec<&'a str> {
    match characters.get(model) {
        Some(c) if c.cast.is_some() => c.speakers().collect(),
        _ => vec![model],
    }
}

/// Every name a WAV can be keyed for, sorted: the characters that are not casts, and the
/// members of the casts.
pub fn speakers(characters: &BTreeMap<String, Character>) -> Vec<&str> {
    let mut names: Vec<&str> = characters
        .iter()
        .flat_map(|(name, c)| match &c.cast {
            Some(_) => c.speakers().collect(),
            None => vec![name.as_str()],
        })
        .collect();
    names.sort_unstable();
    names
}

/// Who speaks in a WAV, and the configured character whose model keys it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resolved {
    /// The config key of the model's character (a cast's name for its members).
    pub model: String,
    /// Who speaks: the character itself, or the cast's member (the model's condition).
    pub speaker: String,
}

impl Resolved {
    /// `speaker` and the model that serves it; an unconfigured name serves itself (the caller
    /// then finds no config for it).
    pub fn of(characters: &BTreeMap<String, Character>, speaker: &str) -> Resolved {
        Resolved {
            model: serving(characters, speaker)
                .map_or(speaker, |(m, _)| m)
                .to_string(),
            speaker: speaker.to_string(),
        }
    }

    /// The member the model is conditioned on, for a cast (`None` for a character alone).
    pub fn member(&self) -> Option<&str> {
        (self.model != self.speaker).then_some(self.speaker.as_str())
    }
}

/// What a caller knows about the WAV.
#[derive(Debug, Clone, Default)]
pub struct Clues<'a> {
    /// The character the WAV's sidecar (or the request) names.
    pub named: Option<&'a str>,
    /// The WAV's shot, `(seq, shot)`, and the characters with a complete publish there; `None`
    /// when the WAV is in no shot.
    pub shot: Option<(&'a str, &'a str, BTreeSet<String>)>,
}

/// Where the drops and the preview API resolve differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rules {
    /// A named character without a config is refused here (the drops' error file); otherwise it
    /// is returned as named and the caller refuses it (the API's 404).
    pub named_must_be_configured: bool,
    /// A shot's published characters without a config count: a shot of only such a character is
    /// refused, and with a configured one beside it the shot is ambiguous (the drops). Otherwise
    /// they are ignored (the API).
    pub count_unconfigured: bool,
    /// With no `default_character`, the only configured character is used (the API).
    pub only_configured_fallback: bool,
}

impl Rules {
    /// A dropped WAV: an error file is better than keys for the wrong character.
    pub const DROPS: Rules = Rules {
        named_must_be_configured: true,
        count_unconfigured: true,
        only_configured_fallback: false,
    };
    /// A preview request: answers whenever one character is plausible.
    pub const PREVIEW: Rules = Rules {
        named_must_be_configured: false,
        count_unconfigured: false,
        only_configured_fallback: true,
    };
}

/// Why no character was chosen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unresolved {
    /// The sidecar names a character the daemon has no config for (nor a cast that has it).
    NamedUnconfigured(String),
    /// The shot's only published character has no config.
    PublishedUnconfigured {
        seq: String,
        shot: String,
        character: String,
    },
    /// The shot has several published characters: which one speaks is not guessed.
    Ambiguous {
        seq: String,
        shot: String,
        characters: Vec<String>,
    },
    /// Nothing names one, and no default is configured.
    Nothing { shot: Option<(String, String)> },
}

/// The speaker of a WAV and the model that keys it (see the module docs).
pub fn resolve(
    clues: &Clues<'_>,
    characters: &BTreeMap<String, Character>,
    default: Option<&str>,
    rules: Rules,
) -> Result<Resolved, Unresolved> {
    let configured = |name: &str| serving(characters, name).is_some();
    let resolved = |name: &str| Ok(Resolved::of(characters, name));
    if let Some(named) = clues.named {
        if rules.named_must_be_configured && !configured(named) {
            return Err(Unresolved::NamedUnconfigured(named.to_string()));
        }
        return resolved(named);
    }
    if let Some((seq, shot, published)) = &clues.shot {
        let candidates: Vec<&String> = published
            .iter()
            .filter(|c| rules.count_unconfigured || configured(c))
            .collect();
        match candidates.as_slice() {
            [] => {}
            [one] if configured(one) => return resolved(one),
            [one] => {
                return Err(Unresolved::PublishedUnconfigured {
                    seq: seq.to_string(),
                    shot: shot.to_string(),
                    character: (*one).clone(),
                });
            }
            many => {
                return Err(Unresolved::Ambiguous {
                    seq: seq.to_string(),
                    shot: shot.to_string(),
                    characters: many.iter().map(|c| (*c).clone()).collect(),
                });
            }
        }
    }
    if let Some(d) = default {
        return resolved(d);
    }
    match speakers(characters).as_slice() {
        [one] if rules.only_configured_fallback => resolved(one),
        _ => Err(Unresolved::Nothing {
            shot: clues
                .shot
                .as_ref()
                .map(|(seq, shot, _)| (seq.to_string(), shot.to_string())),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configured(names: &[&str]) -> BTreeMap<String, Character> {
        names
            .iter()
            .map(|n| (n.to_string(), Character::new(*n, 30.0)))
            .collect()
    }

    fn shot(published: &[&str]) -> Clues<'static> {
        Clues {
            named: None,
            shot: Some((
                "sq010",
                "sh0010",
                published.iter().map(|s| s.to_string()).collect(),
            )),
        }
    }

    #[test]
    fn a_named_character_wins() {
        let chars = configured(&["ann", "bob"]);
        let clues = Clues {
            named: Some("bob"),
            ..shot(&["ann"])
        };
        for rules in [Rules::DROPS, Rules::PREVIEW] {
            assert_eq!(
                resolve(&clues, &chars, Some("ann"), rules).unwrap().speaker,
                "bob"
            );
        }
        let unknown = Clues {
            named: Some("cat"),
            ..Default::default()
        };
        assert_eq!(
            resolve(&unknown, &chars, None, Rules::DROPS),
            Err(Unresolved::NamedUnconfigured("cat".into()))
        );
        // The API answers 404 for it itself.
        assert_eq!(
            resolve(&unknown, &chars, None, Rules::PREVIEW)
                .unwrap()
                .speaker,
            "cat"
        );
    }

    #[test]
    fn the_shots_only_character_then_the_default() {
        let chars = configured(&["ann", "bob"]);
        for rules in [Rules::DROPS, Rules::PREVIEW] {
            assert_eq!(
                resolve(&shot(&["ann"]), &chars, None, rules)
                    .unwrap()
                    .speaker,
                "ann"
            );
            assert_eq!(
                resolve(&shot(&[]), &chars, Some("bob"), rules)
                    .unwrap()
                    .speaker,
                "bob"
            );
            assert!(matches!(
                resolve(&shot(&["ann", "bob"]), &chars, Some("bob"), rules),
                Err(Unresolved::Ambiguous { .. })
            ));
            assert!(matches!(
                resolve(&shot(&[]), &chars, None, rules),
                Err(Unresolved::Nothing { shot: Some(_) })
            ));
        }
    }

    #[test]
    fn where_drops_and_previews_differ() {
        let one = configured(&["ann"]);
        // Unconfigured published characters: the drops refuse, the API ignores them.
        assert!(matches!(
            resolve(&shot(&["zed"]), &one, Some("ann"), Rules::DROPS),
            Err(Unresolved::PublishedUnconfigured { .. })
        ));
        assert_eq!(
            resolve(&shot(&["zed"]), &one, Some("ann"), Rules::PREVIEW)
                .unwrap()
                .speaker,
            "ann"
        );
        assert!(matches!(
            resolve(&shot(&["ann", "zed"]), &one, None, Rules::DROPS),
            Err(Unresolved::Ambiguous { .. })
        ));
        assert_eq!(
            resolve(&shot(&["ann", "zed"]), &one, None, Rules::PREVIEW)
                .unwrap()
                .speaker,
            "ann"
        );
        // No default: only the API falls back to the only configured character.
        assert!(resolve(&shot(&[]), &one, None, Rules::DROPS).is_err());
        assert_eq!(
            resolve(&Clues::default(), &one, None, Rules::PREVIEW)
                .unwrap()
                .speaker,
            "ann"
        );
    }

    /// A cast's members resolve to the cast's model, each with itself as the condition; the
    /// cast's own name is no speaker.
    #[test]
    fn a_casts_members_resolve_to_its_model() {
        let mut chars = configured(&["sam"]);
        let mut duo = Character::new("duo", 24.0);
        duo.cast = Some(audio2rig_core::character::Cast::of_characters(vec![
            "ann".into(),
            "bob".into(),
        ]));
        chars.insert("duo".into(), duo);
        assert_eq!(speakers(&chars), ["ann", "bob", "sam"]);
        assert_eq!(serving(&chars, "bob").map(|(m, _)| m), Some("duo"));
        assert_eq!(serving(&chars, "sam").map(|(m, _)| m), Some("sam"));
        assert!(serving(&chars, "duo").is_none() && serving(&chars, "cat").is_none());
        assert_eq!(publishers(&chars, "duo"), ["ann", "bob"]);
        assert_eq!(publishers(&chars, "sam"), ["sam"]);
        let bob = Resolved {
            model: "duo".into(),
            speaker: "bob".into(),
        };
        assert_eq!(bob.member(), Some("bob"));
        assert_eq!(Resolved::of(&chars, "sam").member(), None);
        for rules in [Rules::DROPS, Rules::PREVIEW] {
            assert_eq!(
                resolve(&shot(&["bob"]), &chars, None, rules),
                Ok(bob.clone())
            );
            let named = Clues {
                named: Some("ann"),
                ..shot(&["bob"])
            };
            assert_eq!(resolve(&named, &chars, None, rules).unwrap().model, "duo");
            assert_eq!(
                resolve(&shot(&[]), &chars, Some("bob"), rules),
                Ok(bob.clone())
            );
            // Two members in one shot: which one speaks is not guessed either.
            assert!(matches!(
                resolve(&shot(&["ann", "bob"]), &chars, None, rules),
                Err(Unresolved::Ambiguous { .. })
            ));
        }
        let cast_name = Clues {
            named: Some("duo"),
            ..Default::default()
        };
        assert_eq!(
            resolve(&cast_name, &chars, None, Rules::DROPS),
            Err(Unresolved::NamedUnconfigured("duo".into()))
        );
        // The only speaker (a one-member cast) is the API's fallback.
        let mut solo = BTreeMap::new();
        let mut cast = Character::new("trio", 24.0);
        cast.cast = Some(audio2rig_core::character::Cast::of_characters(vec![
            "ann".into(),
        ]));
        solo.insert("trio".to_string(), cast);
        assert_eq!(
            resolve(&Clues::default(), &solo, None, Rules::PREVIEW)
                .unwrap()
                .model,
            "trio"
        );
    }
}
