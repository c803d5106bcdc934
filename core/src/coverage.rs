//! How much of a character's data there is: shots, minutes of audio, and per part how far each
//! channel moves; and the warnings `audio2rig train` and the daemon's status give where it is too
//! little to learn from (the thresholds and the figures behind them: docs/networks.md, "How much
//! data"). A cast is counted per member, and as a whole.

use serde::{Deserialize, Serialize};

use crate::character::Character;
use crate::dataset::{STILL_RANGE, Take};

/// Fewer shots with audio than this: the AudioNets' held-out scores rest on one or two takes,
/// and each member trains on what is left (at least two are needed to train at all).
pub const MIN_SHOTS: usize = 3;
/// Less audio than this, in minutes: held-out skill is well below what more data gives.
pub const MIN_AUDIO_MINUTES: f64 = 4.0;
/// A moving channel whose range over every take stays below this barely moves: its held-out
/// curve is mostly noise against the truth.
pub const MIN_CHANNEL_RANGE: f64 = 0.05;

/// The data of one character (or of a whole cast).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    pub character: String,
    /// Shots with audio.
    pub shots: usize,
    pub audio_minutes: f64,
    pub parts: Vec<PartCoverage>,
}

/// A part's channels that move, each with its range (max - min over the takes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartCoverage {
    pub part: String,
    pub ranges: Vec<(String, f64)>,
}

/// The coverage of `takes` for `character`: one entry for a single character; for a cast, one
/// per member (its own takes), then the cast's whole.
pub fn coverage(character: &Character, takes: &[Take]) -> Vec<Coverage> {
    let mut out = Vec::new();
    if let Some(cast) = &character.cast {
        for member in &cast.members {
            let own: Vec<&Take> = takes.iter().filter(|t| &t.character == member).collect();
            out.push(count(member, character, &own));
        }
    }
    out.push(count(
        &character.name,
        character,
        &takes.iter().collect::<Vec<_>>(),
    ));
    out
}

fn count(name: &str, character: &Character, takes: &[&Take]) -> Coverage {
    let with_audio: Vec<&&Take> = takes.iter().filter(|t| !t.audio.is_empty()).collect();
    let seconds: f64 = with_audio
        .iter()
        .map(|t| t.audio.len() as f64 / f64::from(crate::audio::TARGET_RATE))
        .sum();
    let parts = character
        .parts
        .iter()
        .map(|part| {
            let mut ranges: Vec<(String, f64, f64)> = Vec::new();
            for t in takes {
                for (name, values) in t.channels.iter().zip(&t.values) {
                    if character.part_of(name).is_none_or(|p| p.name != part.name) {
                        continue;
                    }
                    let (lo, hi) = values
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                            (l.min(v), h.max(v))
                        });
                    match ranges.iter_mut().find(|r| &r.0 == name) {
                        Some(r) => (r.1, r.2) = (r.1.min(lo), r.2.max(hi)),
                        None => ranges.push((name.clone(), lo, hi)),
                    }
                }
            }
            PartCoverage {
                part: part.name.clone(),
                ranges: ranges
                    .into_iter()
                    .map(|(n, lo, hi)| (n, hi - lo))
                    .filter(|(_, r)| *r > STILL_RANGE)
                    .collect(),
            }
        })
        .collect();
    Coverage {
        character: name.to_string(),
        shots: with_audio.len(),
        audio_minutes: seconds / 60.0,
        parts,
    }
}

impl Coverage {
    /// What is too little, one line each (empty: enough by every threshold).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let who = &self.character;
        if self.shots < MIN_SHOTS {
            out.push(format!(
                "{who}: {} shot(s) with audio, fewer than {MIN_SHOTS}: the held-out scores rest \
                 on too few takes (in a cast, the member borrows the others' data)",
                self.shots
            ));
        }
        if self.audio_minutes < MIN_AUDIO_MINUTES {
            out.push(format!(
                "{who}: {:.1} minutes of audio, less than {MIN_AUDIO_MINUTES}: expect a weaker \
                 model than more shots would give",
                self.audio_minutes
            ));
        }
        for part in &self.parts {
            let small: Vec<String> = part
                .ranges
                .iter()
                .filter(|(_, r)| *r < MIN_CHANNEL_RANGE)
                .map(|(n, r)| format!("{n} ({r:.3})"))
                .collect();
            if !small.is_empty() {
                out.push(format!(
                    "{who}: part {}: {} barely move (range below {MIN_CHANNEL_RANGE}): their \
                     keys will be mostly noise",
                    part.part,
                    small.join(", ")
                ));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::character::Cast;
    use crate::nets::testing::styled_take;
    use crate::synthetic::Style;

    #[test]
    fn too_little_data_is_named_with_its_figures() {
        let take = |seed, who: &str| {
            styled_take(seed, 20.0, (24.0, 1001), 0.0, (who, &Style::default())).unwrap()
        };
        let mut c = Character::new("duo", 24.0);
        c.cast = Some(Cast {
            members: vec!["ann".into(), "bob".into()],
            condition: true,
        });
        let mut takes: Vec<Take> = (1..=12).map(|s| take(s, "ann")).collect();
        takes.push(take(20, "bob"));
        let covered = coverage(&c, &takes);
        assert_eq!(
            covered
                .iter()
                .map(|c| c.character.as_str())
                .collect::<Vec<_>>(),
            ["ann", "bob", "duo"]
        );
        let (ann, bob, duo) = (&covered[0], &covered[1], &covered[2]);
        assert_eq!((ann.shots, bob.shots, duo.shots), (12, 1, 13));
        assert!((ann.audio_minutes - 4.0).abs() < 1e-9);
        assert!(ann.warnings().is_empty(), "{:?}", ann.warnings());
        let w = bob.warnings();
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].contains("bob: 1 shot(s)") && w[1].contains("0.3 minutes"),
            "{w:?}"
        );
        // The head never moves: not listed at all; the jaw moves far: no warning.
        let upper = ann.parts.iter().find(|p| p.part == "upper").unwrap();
        assert!(upper.ranges.iter().all(|(n, _)| !n.starts_with("head")));
        // A jaw that barely moves in every take is named, with its range.
        for t in &mut takes {
            let i = t.channel_index("jaw_ctrl.translateY").unwrap();
            t.values[i].iter_mut().for_each(|v| *v *= 0.02);
        }
        let w = coverage(&c, &takes)[0].warnings();
        assert!(
            w.len() == 1 && w[0].contains("part mouth: jaw_ctrl.translateY"),
            "{w:?}"
        );
    }
}
