//! Whether each take of a cast by manner moves its channels like the other takes of the manner it
//! trains as (docs/character.md, "Manners"). A publish labelled with the wrong manner, or with
//! none where the default is not its manner, teaches its member the other member's style, and
//! nothing else would say so: the held-out scores only fall.
//!
//! A manner shows in which controllers an animator moves and how far (FACEGOOD's `oh` takes hold
//! `mouth_pucker_l/r` still, std 0.000, where the `pucker` takes move them by 0.10-0.14). So a
//! take's motion is its standard deviation per channel, in units of that channel's mean over the
//! takes; a manner's profile is the mean motion of its other takes; and a take is in doubt when
//! another manner's profile is [`RATIO`] times nearer than its own, and its own at least
//! [`MIN_DISTANCE`] away. A difference of amplitude alone (a jaw that opens 1.3 times as far) is
//! too small to flag: the check is for a label that is plainly wrong.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use crate::character::Character;
use crate::dataset::Take;

/// How many times nearer another manner's takes must be than the take's own for a doubt. On
/// FACEGOOD (labels by which channels move) the nearest other manner is 3.5 to 10 times
/// further than the take's own for every take.
pub const RATIO: f64 = 2.0;
/// The distance to the take's own manner below which no doubt is raised: its takes move alike
/// (on FACEGOOD each take is 0.13-0.25 from its own manner, 0.88-1.29 from the other).
pub const MIN_DISTANCE: f64 = 0.3;
/// Added to both motions before their ratio, in units of the channel's mean motion: a channel
/// still in one take and barely moving in another is not a difference of manner.
const FLOOR: f64 = 0.3;
/// Channels named in a doubt: those that set the take apart from its own manner the most.
const NAMED_CHANNELS: usize = 3;

/// One take's motion: per channel, its standard deviation over the take.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    pub take: String,
    /// The manner its publish names (none: it trains as the cast's default).
    pub manner: Option<String>,
    pub std: BTreeMap<String, f64>,
}

impl Motion {
    pub fn new<'a>(
        take: impl Into<String>,
        manner: Option<&str>,
        channels: impl IntoIterator<Item = (&'a str, &'a [f64])>,
    ) -> Motion {
        Motion {
            take: take.into(),
            manner: manner.map(str::to_string),
            std: channels
                .into_iter()
                .filter(|(_, v)| v.len() >= 2)
                .map(|(name, v)| (name.to_string(), std_dev(v)))
                .collect(),
        }
    }

    pub fn of(take: &Take) -> Motion {
        Motion::new(
            take.name.clone(),
            take.manner.as_deref(),
            (take.channels.iter().map(String::as_str)).zip(take.values.iter().map(Vec::as_slice)),
        )
    }
}

/// A take whose motion is nearer another manner's takes than its own's (the daemon keeps it in
/// the model's manifest, and `GET /status` carries it: the field names are a stored format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MannerDoubt {
    pub take: String,
    /// The manner it trains as.
    pub manner: String,
    /// Whether its publish names that manner (else it is the cast's default).
    pub named: bool,
    /// The manner whose takes it moves like.
    pub like: String,
    /// Its distance from its own manner's other takes, and from `like`'s.
    pub distance: f64,
    pub like_distance: f64,
    /// The channels that set it apart from its own manner the most.
    pub channels: Vec<ChannelContrast>,
}

/// A channel's standard deviation in the take, and its mean over each manner's other takes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelContrast {
    pub name: String,
    pub std: f64,
    pub manner_std: f64,
    /// None where no take of that manner has the channel.
    pub like_std: Option<f64>,
}

impl fmt::Display for MannerDoubt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let label = if self.named {
            format!("is published in manner {:?}", self.manner)
        } else {
            format!(
                "names no manner (so trains as the default, {:?})",
                self.manner
            )
        };
        write!(
            f,
            "{} {label} but moves like the {:?} takes (distance {:.2} from them, {:.2} from the \
             other {:?} takes)",
            self.take, self.like, self.like_distance, self.distance, self.manner
        )?;
        for (i, c) in self.channels.iter().enumerate() {
            let like = c.like_std.map_or("-".to_string(), |s| format!("{s:.3}"));
            write!(
                f,
                "{} {} std {:.3} ({:?} {:.3}, {:?} {like})",
                if i == 0 { ":" } else { ";" },
                c.name,
                c.std,
                self.manner,
                c.manner_std,
                self.like,
            )?;
        }
        write!(f, "; check its publish's manner")
    }
}

/// The takes of a cast by manner whose motion says another manner (none for any other config).
/// Each take is compared with the other takes of each manner, over the channels of the
/// character's parts that move somewhere; a manner needs one other take to be compared with.
pub fn doubts(character: &Character, takes: &[Motion]) -> Vec<MannerDoubt> {
    let Some(cast) = character.manners() else {
        return Vec::new();
    };
    // Each channel's mean motion over the takes that have it: the unit of its motions, and its
    // weight (a channel that moves more says more about the manner).
    let mut sums: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
    for t in takes {
        for (name, &s) in &t.std {
            if character.part_of(name).is_some() {
                let e = sums.entry(name).or_default();
                *e = (e.0 + s, e.1 + 1);
            }
        }
    }
    let scale: BTreeMap<&str, f64> = sums
        .into_iter()
        .map(|(name, (sum, n))| (name, sum / n as f64))
        .filter(|&(_, mean)| mean > 0.0)
        .collect();
    let members: Vec<&str> = takes
        .iter()
        .map(|t| character.member_of("", t.manner.as_deref()))
        .collect();
    // Each manner's motions summed over its takes, once: a take's own manner leaves it out.
    let sums: Vec<(&str, Sums)> = (cast.members.iter())
        .map(|m| {
            let own = takes.iter().zip(&members).filter(|(_, x)| *x == m);
            (m.as_str(), Sums::of(own.map(|(t, _)| t), &scale))
        })
        .collect();
    let mut out = Vec::new();
    for (i, take) in takes.iter().enumerate() {
        // Per manner with other takes: its profile and the take's distance from it.
        let profiles: Vec<(&str, Profile)> = (sums.iter())
            .filter_map(|(m, sums)| {
                let leave_out = (*m == members[i]).then_some(take);
                sums.profile(leave_out, &scale).map(|p| (*m, p))
            })
            .collect();
        let own = members[i];
        let Some((_, own_profile)) = profiles.iter().find(|(m, _)| *m == own) else {
            continue;
        };
        let distance = own_profile.distance(take, &scale);
        let nearest = (profiles.iter())
            .filter(|(m, _)| *m != own)
            .map(|(m, p)| (*m, p, p.distance(take, &scale)))
            .min_by(|a, b| a.2.total_cmp(&b.2));
        let Some((like, like_profile, like_distance)) = nearest else {
            continue;
        };
        if distance < MIN_DISTANCE || distance < RATIO * like_distance {
            continue;
        }
        out.push(MannerDoubt {
            take: take.take.clone(),
            manner: own.to_string(),
            named: take.manner.is_some(),
            like: like.to_string(),
            distance,
            like_distance,
            channels: contrasts(take, own_profile, like_profile, &scale),
        });
    }
    out
}

/// [`doubts`] of the takes themselves.
pub fn doubts_of_takes(character: &Character, takes: &[Take]) -> Vec<MannerDoubt> {
    doubts(character, &takes.iter().map(Motion::of).collect::<Vec<_>>())
}

/// A manner's motions per channel, in units of the channel's scale: their sum and count.
struct Sums(BTreeMap<String, (f64, usize)>);

impl Sums {
    fn of<'a>(takes: impl Iterator<Item = &'a Motion>, scale: &BTreeMap<&str, f64>) -> Self {
        let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
        for t in takes {
            for (name, s) in &t.std {
                if let Some(unit) = scale.get(name.as_str()) {
                    let e = sums.entry(name.clone()).or_default();
                    *e = (e.0 + s / unit, e.1 + 1);
                }
            }
        }
        Sums(sums)
    }

    /// The mean per channel, without `leave_out` (one of the summed takes); none where no
    /// other take has a channel.
    fn profile(&self, leave_out: Option<&Motion>, scale: &BTreeMap<&str, f64>) -> Option<Profile> {
        let means: BTreeMap<String, f64> = (self.0.iter())
            .filter_map(|(name, &(sum, n))| {
                let own =
                    leave_out.and_then(|t| Some(t.std.get(name)? / scale.get(name.as_str())?));
                let (sum, n) = match own {
                    Some(s) => (sum - s, n - 1),
                    None => (sum, n),
                };
                (n > 0).then(|| (name.clone(), sum / n as f64))
            })
            .collect();
        (!means.is_empty()).then_some(Profile(means))
    }
}

/// A manner's mean motion per channel, in units of the channel's scale.
struct Profile(BTreeMap<String, f64>);

impl Profile {
    /// Per shared channel: its weight and the squared log ratio of the take's motion to this.
    fn terms<'a>(
        &'a self,
        take: &'a Motion,
        scale: &'a BTreeMap<&str, f64>,
    ) -> impl Iterator<Item = (&'a str, f64, f64)> + 'a {
        self.0.iter().filter_map(move |(name, &p)| {
            let (s, unit) = (take.std.get(name)?, scale.get(name.as_str())?);
            let ratio = (s / unit + FLOOR) / (p + FLOOR);
            Some((name.as_str(), *unit, ratio.ln().powi(2)))
        })
    }

    /// The weighted mean of [`Self::terms`] (0 with no channel in common).
    fn distance(&self, take: &Motion, scale: &BTreeMap<&str, f64>) -> f64 {
        let (sum, weight) = self
            .terms(take, scale)
            .fold((0.0, 0.0), |(s, w), (_, unit, d)| (s + unit * d, w + unit));
        if weight > 0.0 { sum / weight } else { 0.0 }
    }
}

/// The channels that put the take furthest from `own` and nearest `like`, most first.
fn contrasts(
    take: &Motion,
    own: &Profile,
    like: &Profile,
    scale: &BTreeMap<&str, f64>,
) -> Vec<ChannelContrast> {
    let like_terms: BTreeMap<&str, f64> = like
        .terms(take, scale)
        .map(|(name, _, d)| (name, d))
        .collect();
    let mut ranked: Vec<(f64, ChannelContrast)> = own
        .terms(take, scale)
        .map(|(name, unit, d)| {
            let gain = unit * (d - like_terms.get(name).copied().unwrap_or(d));
            let contrast = ChannelContrast {
                name: name.to_string(),
                std: take.std[name],
                manner_std: own.0[name] * unit,
                like_std: like.0.get(name).map(|p| p * unit),
            };
            (gain, contrast)
        })
        .filter(|(gain, _)| *gain > 0.0)
        .collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    ranked
        .into_iter()
        .take(NAMED_CHANNELS)
        .map(|(_, c)| c)
        .collect()
}

fn std_dev(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::character::Cast;

    /// A SYNTHETIC take: `wide` moves the lip corners, `round` the pucker; both move the jaw.
    fn motion(seed: u64, take: &str, style: &str, manner: Option<&str>) -> Motion {
        let frames = 300;
        let wave = |f: usize, period: f64, phase: f64| {
            0.5 + 0.4 * ((f as f64 + phase + seed as f64 * 7.0) / period).sin()
        };
        let jaw: Vec<f64> = (0..frames).map(|f| wave(f, 5.0, 0.0)).collect();
        let moving: Vec<f64> = (0..frames).map(|f| wave(f, 9.0, 3.0)).collect();
        let still = vec![0.0; frames];
        let (corner, pucker) = match style {
            "wide" => (&moving, &still),
            _ => (&still, &moving),
        };
        Motion::new(
            take,
            manner,
            [
                ("jaw_open", jaw.as_slice()),
                ("mouth_corner", corner.as_slice()),
                ("mouth_pucker", pucker.as_slice()),
                ("prop_hat", jaw.as_slice()),
            ],
        )
    }

    fn cast() -> Character {
        let mut c = Character::new("kim", 24.0);
        c.cast = Some(Cast::of_manners(
            vec!["wide".into(), "round".into()],
            "wide",
        ));
        c
    }

    #[test]
    fn a_take_labelled_with_the_other_manner_is_named_with_its_channels() {
        let c = cast();
        let mut takes: Vec<Motion> = (0..3)
            .map(|i| motion(i, &format!("w{i}"), "wide", Some("wide")))
            .chain((0..3).map(|i| motion(10 + i, &format!("r{i}"), "round", Some("round"))))
            .collect();
        assert_eq!(doubts(&c, &takes), [], "every label is right");

        // r1 published as wide.
        takes[4].manner = Some("wide".into());
        let d = doubts(&c, &takes);
        assert_eq!(d.len(), 1, "{d:?}");
        let d = &d[0];
        assert_eq!((d.take.as_str(), d.manner.as_str()), ("r1", "wide"));
        assert_eq!(d.like, "round");
        assert!(d.named);
        assert!(d.distance >= RATIO * d.like_distance, "{d:?}");
        let names: Vec<&str> = d.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            names,
            ["mouth_corner", "mouth_pucker"],
            "the jaw moves alike in both"
        );
        assert_eq!(d.channels[0].std, 0.0);
        assert!(d.channels[0].manner_std > 0.2 && d.channels[0].like_std == Some(0.0));
        let line = d.to_string();
        assert!(
            line.starts_with("r1 is published in manner \"wide\" but moves like the \"round\"")
                && line.contains(": mouth_corner std 0.000 (\"wide\" 0.2")
                && line.ends_with("check its publish's manner"),
            "{line}"
        );

        // Unlabelled, it trains as the default (wide), and says so.
        takes[4].manner = None;
        let d = doubts(&c, &takes);
        assert_eq!((d.len(), d[0].named), (1, false), "{d:?}");
        assert!(
            d[0].to_string()
                .contains("names no manner (so trains as the default, \"wide\")")
        );
    }

    #[test]
    fn no_doubt_without_a_cast_by_manner_or_another_take_to_compare() {
        let takes = [
            motion(0, "w0", "wide", Some("wide")),
            motion(1, "r0", "round", Some("wide")),
        ];
        // One take per manner: r0's own manner has only w0, the other manner none.
        assert_eq!(doubts(&cast(), &takes), []);
        let mut plain = cast();
        plain.cast = None;
        let three = [
            motion(0, "w0", "wide", Some("wide")),
            motion(1, "w1", "wide", Some("wide")),
            motion(2, "r0", "round", Some("wide")),
        ];
        assert_eq!(doubts(&plain, &three), []);
    }
}
