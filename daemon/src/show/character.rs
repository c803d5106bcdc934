//! Which character a WAV is keyed for: the one resolver that the drops (`service/drops/`) and the
//! preview API (`service/api/preview.rs`) share.
//!
//! In order: the character the WAV names (its sidecar's `character`, or the request's), else the
//! only character with a complete publish in the WAV's shot, else the config's
//! `default_character`. Where the two callers have always differed, [`Rules`] says how
//! ([`Rules::DROPS`], [`Rules::PREVIEW`]).

use std::collections::{BTreeMap, BTreeSet};

use audio2rig_core::character::Character;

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
    /// The sidecar names a character the daemon has no config for.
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

/// The character for a WAV (see the module docs).
pub fn resolve(
    clues: &Clues<'_>,
    characters: &BTreeMap<String, Character>,
    default: Option<&str>,
    rules: Rules,
) -> Result<String, Unresolved> {
    if let Some(named) = clues.named {
        if rules.named_must_be_configured && !characters.contains_key(named) {
            return Err(Unresolved::NamedUnconfigured(named.to_string()));
        }
        return Ok(named.to_string());
    }
    if let Some((seq, shot, published)) = &clues.shot {
        let candidates: Vec<&String> = published
            .iter()
            .filter(|c| rules.count_unconfigured || characters.contains_key(*c))
            .collect();
        match candidates.as_slice() {
            [] => {}
            [one] if characters.contains_key(*one) => return Ok((*one).clone()),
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
        return Ok(d.to_string());
    }
    match characters.keys().collect::<Vec<_>>().as_slice() {
        [one] if rules.only_configured_fallback => Ok((*one).clone()),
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
            assert_eq!(resolve(&clues, &chars, Some("ann"), rules).unwrap(), "bob");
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
            resolve(&unknown, &chars, None, Rules::PREVIEW).unwrap(),
            "cat"
        );
    }

    #[test]
    fn the_shots_only_character_then_the_default() {
        let chars = configured(&["ann", "bob"]);
        for rules in [Rules::DROPS, Rules::PREVIEW] {
            assert_eq!(
                resolve(&shot(&["ann"]), &chars, None, rules).unwrap(),
                "ann"
            );
            assert_eq!(
                resolve(&shot(&[]), &chars, Some("bob"), rules).unwrap(),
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
            resolve(&shot(&["zed"]), &one, Some("ann"), Rules::PREVIEW).unwrap(),
            "ann"
        );
        assert!(matches!(
            resolve(&shot(&["ann", "zed"]), &one, None, Rules::DROPS),
            Err(Unresolved::Ambiguous { .. })
        ));
        assert_eq!(
            resolve(&shot(&["ann", "zed"]), &one, None, Rules::PREVIEW).unwrap(),
            "ann"
        );
        // No default: only the API falls back to the only configured character.
        assert!(resolve(&shot(&[]), &one, None, Rules::DROPS).is_err());
        assert_eq!(
            resolve(&Clues::default(), &one, None, Rules::PREVIEW).unwrap(),
            "ann"
        );
    }
}
