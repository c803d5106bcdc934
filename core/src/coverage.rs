//! How much of a character's data there is: shots, minutes of audio, and per part how far each
//! channel moves; and the warnings `audio2rig train` and the daemon's status give where it is too
//! little to learn from (the thresholds and the figures behind them: docs/experiments.md, "How
//! much data"). A cast is counted per member, and as a whole.

use serde::{Deserialize, Serialize};

use crate::character::Character;
use crate::dataset::{STILL_RANGE, Take, value_range};

/// Fewer shots with audio than this: the AudioNets' held-out scores rest on one or two takes,
/// and each member trains on what is left (at least two are needed to train at all).
pub const MIN_SHOTS: usize = 3;
/// Less audio than this, in minutes, and the networks may not beat ridge. Measured on FACEGOOD
/// session 2 (leave-one-take-out, seed 1): trained on 2 takes (3.7 minutes) the key file scored
/// 0.173 against ridge's 0.189; on 3 takes (5.6 minutes) 0.269 against 0.193.
pub const MIN_AUDIO_MINUTES: f64 = 5.0;
/// A shot counts for a channel when the channel's range in it reaches this (5 % of a blend
/// shape's 0-1).
pub const SHOT_RANGE: f64 = 0.05;
/// A channel that moves in fewer shots than this cannot be checked on a held-out take: on
/// FACEGOOD `mouth_chinRaise_u` moves in 1 of the 5 takes and `mouth_lipStretch_l/r` in 2; the
/// held-out takes of a model trained on all five had them still (no correlation to measure,
/// skill -7.8 and -10.2 against their still truth).
pub const MIN_CHANNEL_SHOTS: usize = 2;

/// The data of one character (or of a whole cast).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    pub character: String,
    /// Shots with audio.
    pub shots: usize,
    pub audio_minutes: f64,
    pub parts: Vec<PartCoverage>,
}

/// A part's channels that move.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartCoverage {
    pub part: String,
    pub channels: Vec<ChannelCoverage>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelCoverage {
    pub name: String,
    /// max - min over every take.
    pub range: f64,
    /// The shots in which its range reaches [`SHOT_RANGE`].
    pub shots: usize,
}

/// The coverage of `takes` for `character`: one entry for a single character; for a cast, one
/// per member (its own takes), then the cast's whole.
pub fn coverage(character: &Character, takes: &[Take]) -> Vec<Coverage> {
    let mut out = Vec::new();
    if let Some(cast) = &character.cast {
        for member in &cast.members {
            let own: Vec<&Take> = (takes.iter())
                .filter(|t| character.member(t) == member)
                .collect();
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
        .map(|part| PartCoverage {
            part: part.name.clone(),
            channels: channel_coverage(character, &part.name, takes),
        })
        .collect();
    Coverage {
        character: name.to_string(),
        shots: with_audio.len(),
        audio_minutes: seconds / 60.0,
        parts,
    }
}

/// The channels of `part` that move anywhere in `takes`, in order of first appearance.
fn channel_coverage(character: &Character, part: &str, takes: &[&Take]) -> Vec<ChannelCoverage> {
    // Per channel: lowest, highest, shots where it moves.
    let mut seen: Vec<(String, f64, f64, usize)> = Vec::new();
    for t in takes {
        for (name, values) in t.channels.iter().zip(&t.values) {
            if character.part_of(name).is_none_or(|p| p.name != part) {
                continue;
            }
            let (lo, hi) = value_range(values);
            let moves = usize::from(hi - lo >= SHOT_RANGE);
            match seen.iter_mut().find(|c| &c.0 == name) {
                Some(c) => (c.1, c.2, c.3) = (c.1.min(lo), c.2.max(hi), c.3 + moves),
                None => seen.push((name.clone(), lo, hi, moves)),
            }
        }
    }
    seen.into_iter()
        .filter(|(_, lo, hi, _)| hi - lo > STILL_RANGE)
        .map(|(name, lo, hi, shots)| ChannelCoverage {
            name,
            range: hi - lo,
            shots,
        })
        .collect()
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
        // With fewer shots than that, the line above says it for every channel.
        let checked = if self.shots >= MIN_CHANNEL_SHOTS {
            &self.parts[..]
        } else {
            &[]
        };
        for part in checked {
            let few: Vec<String> = part
                .channels
                .iter()
                .filter(|c| c.shots < MIN_CHANNEL_SHOTS)
                .map(|c| format!("{} ({} shot(s), range {:.3})", c.name, c.shots, c.range))
                .collect();
            if !few.is_empty() {
                out.push(format!(
                    "{who}: part {}: {} move(s) by {SHOT_RANGE} or more in fewer than \
                     {MIN_CHANNEL_SHOTS} shots: no held-out take can check them, and their keys \
                     may be noise",
                    part.part,
                    few.join(", ")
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
        c.cast = Some(Cast::of_characters(vec!["ann".into(), "bob".into()]));
        let mut takes: Vec<Take> = (1..=15).map(|s| take(s, "ann")).collect();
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
        assert_eq!((ann.shots, bob.shots, duo.shots), (15, 1, 16));
        assert!((ann.audio_minutes - 5.0).abs() < 1e-9);
        assert!(ann.warnings().is_empty(), "{:?}", ann.warnings());
        let w = bob.warnings();
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].contains("bob: 1 shot(s)") && w[1].contains("0.3 minutes"),
            "{w:?}"
        );
        // The head never moves: not listed at all; the jaw moves in every shot.
        let upper = ann.parts.iter().find(|p| p.part == "upper").unwrap();
        assert!(upper.channels.iter().all(|c| !c.name.starts_with("head")));
        let mouth = &ann.parts[0].channels[0];
        assert_eq!(
            (mouth.name.as_str(), mouth.shots),
            ("jaw_ctrl.translateY", 15)
        );
        // A jaw that moves in one shot only is named, with its figures.
        for t in &mut takes[1..] {
            let i = t.channel_index("jaw_ctrl.translateY").unwrap();
            t.values[i].iter_mut().for_each(|v| *v *= 0.02);
        }
        let w = coverage(&c, &takes)[0].warnings();
        assert!(
            w.len() == 1 && w[0].contains("part mouth: jaw_ctrl.translateY (1 shot(s), range"),
            "{w:?}"
        );
    }
}
