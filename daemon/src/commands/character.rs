//! `audio2rig character check`: what a character config does with a show's publishes, before any
//! training: which channel goes to which face part, which of them move (and are learnt), which are
//! still (written back as their constant) and which no part takes (ignored), and which emotion
//! labels of the publishes the config knows. docs/character.md documents the config.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use audio2rig_core::character::Character;
use audio2rig_core::curve;
use audio2rig_core::dataset::STILL_RANGE;
use audio2rig_core::formats::anim;
use audio2rig_core::formats::units::CurveType;
use audio2rig_core::manner_check::{self, MannerDoubt, Motion};
use audio2rig_core::nets::TrainConfig;
use audio2rig_core::{Error, Result};
use serde::Serialize;

use crate::show::takes;

#[derive(Debug, clap::Args)]
pub struct CharacterArgs {
    #[command(subcommand)]
    command: CharacterCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CharacterCommand {
    /// Which channel of the publishes goes to which face part, what moves, what is ignored.
    Check {
        /// Publish folders: version folders, or folders above them (the newest version of each
        /// shot is used).
        #[arg(long, required = true, num_args = 1..)]
        publishes: Vec<PathBuf>,
        /// The character config (TOML); default: the default config for the publishes'
        /// character.
        #[arg(long)]
        character: Option<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

/// What the config does with the publishes.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    pub character: String,
    /// Where the config came from: its file, or `default`.
    pub config: String,
    pub publishes: usize,
    pub frames: usize,
    pub fps: f64,
    pub emotions: Vec<String>,
    pub parts: Vec<PartReport>,
    /// Channels no part's patterns match: never learnt, never keyed.
    pub ignored: Vec<ChannelReport>,
    /// Emotion labels of the publishes, with how many publishes carry each.
    pub labels: BTreeMap<String, usize>,
    /// Labels the config does not name: training ignores them.
    pub unknown_labels: Vec<String>,
    /// A cast by manner's publishes whose curves move like another manner's
    /// ([`audio2rig_core::manner_check`]).
    pub manner_doubts: Vec<MannerDoubt>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PartReport {
    pub name: String,
    pub patterns: Vec<String>,
    pub smooth: f64,
    pub channels: Vec<ChannelReport>,
    /// Why the part gets no networks, when it does not.
    pub skipped: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelReport {
    pub name: String,
    /// Its range over every publish (max - min) moves it above the still threshold.
    pub moves: bool,
    pub min: f64,
    pub max: f64,
    /// Standard deviation over every frame of every publish.
    pub std: f64,
    pub curve_type: CurveType,
}

pub fn run(args: CharacterArgs) -> anyhow::Result<()> {
    match args.command {
        CharacterCommand::Check {
            publishes,
            character,
            json,
        } => {
            let report = check(&publishes, character.as_deref())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", table(&report));
            }
        }
    }
    Ok(())
}

/// Reads the publishes (their anim.json) and sorts their channels by the config's parts.
pub fn check(publishes: &[PathBuf], config: Option<&Path>) -> Result<CheckReport> {
    let found = find_all(publishes)?;
    let names: std::collections::BTreeSet<&str> =
        found.iter().map(|f| f.publish.character.as_str()).collect();
    if names.len() > 1 {
        return Err(Error::Invalid(format!(
            "the publishes are for several characters ({}): check one character at a time",
            names.into_iter().collect::<Vec<_>>().join(", ")
        )));
    }
    let name = names.into_iter().next().unwrap_or("character").to_string();
    let g = gather(&found)?;
    let fps = g.fps.unwrap_or(24.0);
    let (character, source) = match config {
        Some(path) => {
            let c = Character::read(path)?;
            if c.name != name {
                return Err(Error::Invalid(format!(
                    "the publishes are for character {name:?} but {} names {:?}",
                    path.display(),
                    c.name
                )));
            }
            (c, path.display().to_string())
        }
        None => (Character::new(name.clone(), fps), "default".to_string()),
    };
    let min_part_std = TrainConfig::default().min_part_std;
    let parts = character
        .parts
        .iter()
        .map(|part| part_report(&character, part, &g.values, min_part_std))
        .collect();
    let ignored = g
        .values
        .iter()
        .filter(|v| character.part_of(&v.0).is_none())
        .map(channel_report)
        .collect();
    let unknown_labels = g
        .labels
        .keys()
        .filter(|l| !character.emotions.contains(l))
        .cloned()
        .collect();
    Ok(CheckReport {
        character: character.name.clone(),
        config: source,
        publishes: found.len(),
        frames: g.frames,
        fps,
        emotions: character.emotions.clone(),
        parts,
        ignored,
        labels: g.labels,
        unknown_labels,
        manner_doubts: manner_check::doubts(&character, &g.motions),
    })
}

/// The publishes under each path (each path must hold one at least).
fn find_all(publishes: &[PathBuf]) -> Result<Vec<takes::Found>> {
    let mut found = Vec::new();
    for path in publishes {
        let f = takes::find_publishes(path)?;
        if f.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no publish.json found under it",
                path.display()
            )));
        }
        found.extend(f);
    }
    Ok(found)
}

/// A channel of the publishes: its name, every value of every publish, and its curve type.
type ChannelValues = (String, Vec<f64>, CurveType);

/// What the publishes hold, together.
struct Gathered {
    /// The first publish's.
    fps: Option<f64>,
    values: Vec<ChannelValues>,
    /// Emotion label -> publishes with it.
    labels: BTreeMap<String, usize>,
    frames: usize,
    /// Each publish's motion, with its manner.
    motions: Vec<Motion>,
}

fn gather(found: &[takes::Found]) -> Result<Gathered> {
    let mut g = Gathered {
        fps: None,
        values: Vec::new(),
        labels: BTreeMap::new(),
        frames: 0,
        motions: Vec::new(),
    };
    for f in found {
        let a = anim::read(&f.dir.join(&f.publish.anim))?;
        g.fps.get_or_insert(a.fps);
        g.frames += a.frame_count();
        for label in f.publish.emotion.keys() {
            *g.labels.entry(label.clone()).or_default() += 1;
        }
        let mut own = Vec::with_capacity(a.channels.len());
        for c in &a.channels {
            let v = if c.samples.is_empty() {
                curve::sample(&c.keys, a.start_frame as f64, a.frame_count())
            } else {
                c.samples.clone()
            };
            own.push((c.name.as_str(), v));
        }
        let channels = own.iter().map(|(n, v)| (*n, v.as_slice()));
        let motion = Motion::new(
            takes::take_name(&f.publish),
            f.publish.manner.as_deref(),
            channels,
        );
        g.motions.push(motion);
        for (name, v) in own {
            match g.values.iter_mut().find(|(n, _, _)| n == name) {
                Some(entry) => entry.1.extend(v),
                None => g.values.push((name.to_string(), v, a.curve_type(name))),
            }
        }
    }
    Ok(g)
}

fn channel_report((n, v, t): &ChannelValues) -> ChannelReport {
    let (min, max) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64;
    ChannelReport {
        name: n.clone(),
        moves: max - min > STILL_RANGE,
        min,
        max,
        std: var.sqrt(),
        curve_type: *t,
    }
}

/// A part's channels, and why it is skipped (held at its mean), if it is.
fn part_report(
    character: &Character,
    part: &audio2rig_core::character::Part,
    values: &[ChannelValues],
    min_part_std: f64,
) -> PartReport {
    let channels: Vec<ChannelReport> = values
        .iter()
        .filter(|v| character.part_of(&v.0).is_some_and(|p| p.name == part.name))
        .map(channel_report)
        .collect();
    let moving: Vec<&ChannelReport> = channels.iter().filter(|c| c.moves).collect();
    let largest = moving.iter().map(|c| c.std).fold(0.0, f64::max);
    let skipped = if channels.is_empty() {
        Some("no channel of the publishes belongs to it".to_string())
    } else if moving.is_empty() {
        Some(format!("none of its {} channels moves", channels.len()))
    } else if largest < min_part_std {
        Some(format!(
            "its moving channels barely move (largest std {largest:.4} < \
             min_part_std {min_part_std}): held at their mean"
        ))
    } else {
        None
    };
    PartReport {
        name: part.name.clone(),
        patterns: part.patterns.clone(),
        smooth: part.smooth,
        channels,
        skipped,
    }
}

/// The report for a person.
pub fn table(r: &CheckReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "character {} (config: {}): {} publishes, {} frames at {} fps",
        r.character, r.config, r.publishes, r.frames, r.fps
    );
    let _ = writeln!(out, "emotions: {}", r.emotions.join(", "));
    let row = |out: &mut String, c: &ChannelReport| {
        let what = if c.moves {
            "moves"
        } else {
            "still (not learnt)"
        };
        let _ = writeln!(
            out,
            "  {:<40} {:<18} {:>9.4} .. {:<9.4} {}",
            c.name,
            what,
            c.min,
            c.max,
            c.curve_type.name()
        );
    };
    for p in &r.parts {
        let moving = p.channels.iter().filter(|c| c.moves).count();
        let _ = writeln!(
            out,
            "part {} ({}; smooth {}): {} channels, {} move{}",
            p.name,
            p.patterns.join(" "),
            p.smooth,
            p.channels.len(),
            moving,
            p.skipped
                .as_ref()
                .map_or_else(String::new, |s| format!(" -- not trained: {s}"))
        );
        for c in &p.channels {
            row(&mut out, c);
        }
    }
    let _ = writeln!(
        out,
        "ignored (no part's patterns match): {} channels{}",
        r.ignored.len(),
        if r.ignored.iter().any(|c| c.moves) {
            " -- some move: add a pattern to a part to animate them"
        } else {
            ""
        }
    );
    for c in &r.ignored {
        row(&mut out, c);
    }
    let labels: Vec<String> = r.labels.iter().map(|(l, n)| format!("{l} ({n})")).collect();
    let _ = writeln!(
        out,
        "emotion labels in the publishes: {}",
        if labels.is_empty() {
            "none".to_string()
        } else {
            labels.join(", ")
        }
    );
    if !r.unknown_labels.is_empty() {
        let _ = writeln!(
            out,
            "  not in the config's emotions (training ignores them): {}",
            r.unknown_labels.join(", ")
        );
    }
    for d in &r.manner_doubts {
        let _ = writeln!(out, "manner doubt: {d}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::show::layout::{Layout, PublishRequest, write_publish};
    use audio2rig_core::synthetic;

    fn show(root: &Path) -> PathBuf {
        let layout = Layout::new(root);
        for (i, shot) in ["sh010", "sh020"].iter().enumerate() {
            let s = synthetic::shot(10 + i as u64, 3.0, 24.0, 1001, 0.0);
            let mut anim = s.anim();
            // A controller no default part takes, and a still one.
            let n = anim.frame_count();
            anim.channels.push(anim::AnimChannel {
                name: "hat_ctrl.translateX".into(),
                keys: vec![],
                samples: (0..n).map(|f| f as f64 * 0.01).collect(),
            });
            anim.channels.push(anim::AnimChannel {
                name: "FgBlendShape.mouth_still".into(),
                keys: vec![],
                samples: vec![0.25; n],
            });
            let mut emotion = s.emotion.clone();
            emotion.insert("smug".into(), 1.0);
            write_publish(
                &layout,
                &PublishRequest {
                    seq: "sq010",
                    shot,
                    character: "sam",
                    version: None,
                    anim: &anim,
                    audio: None,
                    audio_start_frame: 1001.0,
                    emotion,
                    manner: None,
                },
            )
            .unwrap();
        }
        root.join("sq010")
    }

    #[test]
    fn sorts_channels_by_part_and_says_what_moves_and_what_is_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let publishes = show(dir.path());
        let r = check(std::slice::from_ref(&publishes), None).unwrap();
        assert_eq!((r.character.as_str(), r.publishes), ("sam", 2));
        let part = |n: &str| r.parts.iter().find(|p| p.name == n).unwrap();
        let mouth = part("mouth");
        let names: Vec<&str> = mouth.channels.iter().map(|c| c.name.as_str()).collect();
        assert!(names.contains(&"jaw_ctrl.translateY") && names.contains(&"mouth_ctrl.wide"));
        let still = mouth
            .channels
            .iter()
            .find(|c| c.name == "FgBlendShape.mouth_still")
            .unwrap();
        assert!(!still.moves && still.min == 0.25);
        assert_eq!(
            mouth
                .channels
                .iter()
                .find(|c| c.name == "jaw_ctrl.translateY")
                .unwrap()
                .curve_type,
            CurveType::Linear
        );
        assert!(
            part("tongue")
                .channels
                .iter()
                .any(|c| c.name == "tongue_ctrl.up")
        );
        let ignored: Vec<&str> = r.ignored.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(ignored, ["head_ctrl.rotateY", "hat_ctrl.translateX"]);
        assert!(r.ignored[1].moves, "the hat moves: {:?}", r.ignored[1]);
        assert_eq!(r.unknown_labels, ["smug"]);
        let text = table(&r);
        assert!(text.contains("part mouth ("), "{text}");
        assert!(text.contains("still (not learnt)"), "{text}");
        assert!(
            text.contains("ignored (no part's patterns match): 2 channels -- some move"),
            "{text}"
        );
        assert!(text.contains("training ignores them): smug"), "{text}");

        // A config that takes the head and the hat in a part of their own.
        let config = dir.path().join("sam.toml");
        std::fs::write(
            &config,
            "name = \"sam\"\nemotions = [\"smug\"]\n[[part]]\nname = \"mouth\"\npatterns = [\"*mouth*\", \"*jaw*\"]\n\
             [[part]]\nname = \"head\"\npatterns = [\"head_ctrl.*\", \"hat_*\"]\nsmooth = 2\n",
        )
        .unwrap();
        let r = check(&[publishes], Some(&config)).unwrap();
        assert_eq!(r.config, config.display().to_string());
        assert_eq!(r.parts.len(), 2);
        assert_eq!(r.parts[1].channels.len(), 2);
        let ignored: Vec<&str> = r.ignored.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            ignored,
            ["tongue_ctrl.up", "brow_ctrl.raise", "eye_ctrl.lid"]
        );
        assert!(r.unknown_labels.iter().all(|l| l != "smug"));
    }

    /// The examples of docs/character.md are configs that parse, with the parts they say.
    #[test]
    fn the_documented_examples_parse() {
        let doc = std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/character.md"),
        )
        .unwrap();
        let examples: Vec<&str> = doc
            .split("```toml\n")
            .skip(1)
            .map(|b| b.split("```").next().unwrap())
            .filter(|b| b.contains("name = \"shirley\""))
            .collect();
        assert_eq!(examples.len(), 3);
        // "Manners": shirley's two manners, one model.
        let manners = Character::from_toml(examples[0], Path::new("manners.toml")).unwrap();
        let cast = manners.manners().expect("a cast by manner");
        assert_eq!(cast.members, ["pucker", "oh"]);
        assert_eq!(manners.member_of("shirley", None), "pucker");
        assert!(manners.accepts("shirley") && !manners.accepts("oh"));
        let rig = Character::from_toml(examples[1], Path::new("rig.toml")).unwrap();
        let names: Vec<&str> = rig.parts.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["jaw", "tongue", "mouth", "upper"]);
        assert_eq!(rig.part_of("jaw_ctrl.translateY").unwrap().name, "jaw");
        assert_eq!(
            rig.part_of("lip_up_l_ctrl.translateY").unwrap().name,
            "mouth"
        );
        assert!(rig.part_of("head_ctrl.rotateY").is_none());
        assert!(rig.part_of("eye_aim_ctrl.translateX").is_none());
        let facegood = Character::from_toml(examples[2], Path::new("fg.toml")).unwrap();
        let defaults = Character::new("shirley", 30.0);
        assert_eq!(facegood, defaults);
    }

    /// FACEGOOD's takes in their manners (docs/character.md, "Manners"), then one published in
    /// the wrong one: only that one is doubted, by the pucker it never moves.
    #[test]
    fn a_facegood_take_published_in_the_wrong_manner_is_doubted() {
        use crate::commands::import::{FacegoodOptions, IfExists, import_facegood, shared_data};
        let Some(data) = shared_data("facegood") else {
            return;
        };
        let doc = std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/character.md"),
        )
        .unwrap();
        let manners = (doc.split("```toml\n").skip(1))
            .map(|b| b.split("```").next().unwrap())
            .find(|b| b.contains("by = \"manner\""));
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("shirley.toml");
        std::fs::write(&config, manners.unwrap()).unwrap();
        let publish = |root: &Path, labels: &[(&str, &str)]| {
            for (take, manner) in labels {
                let opts = FacegoodOptions {
                    takes: vec![take.to_string()],
                    manner: Some(manner.to_string()),
                    if_exists: IfExists::NewVersion,
                    ..Default::default()
                };
                import_facegood(&data, root, "shirley", &opts).unwrap();
            }
            root.join("facegood")
        };
        let mut labels = [
            ("1114_2_01", "pucker"),
            ("1114_2_02", "pucker"),
            ("1114_2_03", "oh"),
            ("1114_2_04", "pucker"),
            ("1114_3_15", "oh"),
        ];
        let right = publish(&dir.path().join("right"), &labels);
        let r = check(&[right], Some(&config)).unwrap();
        assert_eq!(r.publishes, 5);
        assert_eq!(r.manner_doubts, [], "every label is right");

        labels[4].1 = "pucker";
        let wrong = publish(&dir.path().join("wrong"), &labels);
        let r = check(&[wrong], Some(&config)).unwrap();
        assert_eq!(r.manner_doubts.len(), 1, "{:?}", r.manner_doubts);
        let d = &r.manner_doubts[0];
        assert_eq!(
            (d.take.as_str(), d.manner.as_str(), d.like.as_str()),
            ("facegood/1114_3_15/shirley/v001", "pucker", "oh")
        );
        let pucker = (d.channels.iter())
            .find(|c| c.name.starts_with("FgBlendShape.mouth_pucker_"))
            .unwrap_or_else(|| panic!("{d}"));
        assert!(pucker.std < 0.001 && pucker.manner_std > 0.1, "{d}");
        let text = table(&r);
        assert!(
            text.contains("manner doubt: facegood/1114_3_15/shirley/v001 is published in manner \"pucker\" but moves like the \"oh\" takes"),
            "{text}"
        );
    }

    #[test]
    fn refuses_another_characters_config() {
        let dir = tempfile::tempdir().unwrap();
        let publishes = show(dir.path());
        let config = dir.path().join("bob.toml");
        std::fs::write(&config, "name = \"bob\"\n").unwrap();
        let e = check(&[publishes], Some(&config)).unwrap_err().to_string();
        assert!(
            e.contains("for character \"sam\"") && e.contains("bob.toml"),
            "{e}"
        );
    }
}
