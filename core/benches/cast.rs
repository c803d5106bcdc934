//! A SYNTHETIC cast, cross-validated (docs/networks.md, "Casts"): two characters on one rig with
//! different habits (ann: small jaw, on 1s; bob: big jaw, on 2s, lip corners that widen with the
//! jaw), each take held out in turn, for three ways to train: one model per character, one shared
//! model that does not know who speaks, and the cast's model conditioned on the member. Then the
//! one-shot case: bob with a single shot of his own, in the cast or alone.
//!
//! `cargo bench -p audio2rig-core --bench cast [-- --seeds 1,2 --takes 3 --seconds 15]`. Prints a
//! table per member: key-file skill, corr, key_f1, and the style statistics amplitude_ratio and
//! key_count_ratio (1 is the member's own truth). Synthetic figures: they say the cast keeps
//! styles apart, nothing about real animation.

use std::collections::BTreeMap;

use audio2rig_core::character::{Cast, Character};
use audio2rig_core::cv::{self, CvOptions, MODEL};
use audio2rig_core::dataset::Take;
use audio2rig_core::eval::{BaselineSet, Judge, baselines};
use audio2rig_core::infer::{InferOptions, Model};
use audio2rig_core::metrics::{Scores, mean_scores};
use audio2rig_core::nets::testing::styled_take;
use audio2rig_core::nets::{Silent, TrainConfig, TrainInput, train};
use audio2rig_core::synthetic::{ANN, BOB, Style};
use tch::Device;

const MEMBERS: [(&str, Style); 2] = [ANN, BOB];

struct Args {
    seeds: Vec<u64>,
    takes: usize,
    seconds: f64,
}

fn args() -> Args {
    let mut a = Args {
        seeds: vec![1],
        takes: 3,
        seconds: 15.0,
    };
    let argv: Vec<String> = std::env::args().collect();
    for w in argv.windows(2) {
        match w[0].as_str() {
            "--seeds" => a.seeds = w[1].split(',').filter_map(|s| s.parse().ok()).collect(),
            "--takes" => a.takes = w[1].parse().expect("--takes N"),
            "--seconds" => a.seconds = w[1].parse().expect("--seconds S"),
            _ => {}
        }
    }
    a
}

fn cast(condition: bool) -> Character {
    let mut c = Character::new("duo", 24.0);
    c.cast = Some(Cast {
        members: MEMBERS.iter().map(|(m, _)| m.to_string()).collect(),
        condition,
    });
    c
}

/// `n` takes of each member, of different audio (seeds 10k + i per member k).
fn takes(n: usize, seconds: f64) -> Vec<Take> {
    MEMBERS
        .iter()
        .enumerate()
        .flat_map(|(k, (who, style))| {
            (0..n).map(move |i| {
                styled_take(
                    (10 * k + i) as u64 + 1,
                    seconds,
                    (24.0, 1001),
                    0.0,
                    (who, style),
                )
                .expect("synthetic take")
            })
        })
        .collect()
}

/// The networks' key-file scores per member, over every fold and seed of `report`.
fn per_member(report: &cv::CvReport) -> BTreeMap<String, Scores> {
    let mut by: BTreeMap<String, Vec<Scores>> = BTreeMap::new();
    for r in report.runs.iter().filter(|r| r.candidate == MODEL) {
        let member = r.fold.split('/').nth(1).unwrap_or("").to_string();
        by.entry(member).or_default().push(r.scores);
    }
    by.into_iter().map(|(m, s)| (m, mean_scores(&s))).collect()
}

fn cross_validate(character: &Character, takes: &[Take], seeds: &[u64]) -> cv::CvReport {
    let opts = CvOptions {
        character,
        takes,
        config: TrainConfig::default(),
        seeds: seeds.to_vec(),
        model: true,
        gru: None,
        folds: Vec::new(),
        device: Device::Cpu,
        done: Vec::new(),
    };
    cv::run(&opts, &mut Silent, &mut |_| {}).expect("cross-validation")
}

fn row(label: &str, s: &Scores) -> String {
    format!(
        "  {label:<26} skill {:.3}  corr {:.3}  key_f1 {:.3}  amplitude {:.2}  key_ratio {:.2}",
        s.skill, s.corr, s.key_f1, s.amplitude_ratio, s.key_count_ratio
    )
}

fn main() {
    let a = args();
    let all = takes(a.takes, a.seconds);
    println!(
        "SYNTHETIC cast: {} members x {} takes of {} s, seeds {:?}, leave-one-take-out",
        MEMBERS.len(),
        a.takes,
        a.seconds,
        a.seeds
    );
    let mut alone = BTreeMap::new();
    for (who, _) in MEMBERS {
        let own: Vec<Take> = all.iter().filter(|t| t.character == who).cloned().collect();
        let report = cross_validate(&Character::new(who, 24.0), &own, &a.seeds);
        alone.extend(per_member(&report));
    }
    let shared = per_member(&cross_validate(&cast(false), &all, &a.seeds));
    let conditioned = per_member(&cross_validate(&cast(true), &all, &a.seeds));
    for (who, _) in MEMBERS {
        println!("{who}:");
        println!("{}", row("own model", &alone[who]));
        println!("{}", row("shared, no condition", &shared[who]));
        println!("{}", row("cast, conditioned", &conditioned[who]));
    }
    one_shot(&all, &a.seeds);
}

/// Bob with one shot of his own (his first) beside all of ann's, keyed on his other takes; alone,
/// one shot trains no networks (each AudioNet holds a take out), so ridge on it stands in.
fn one_shot(all: &[Take], seeds: &[u64]) {
    let bob: Vec<&Take> = all.iter().filter(|t| t.character == "bob").collect();
    let mut train_takes: Vec<Take> = all
        .iter()
        .filter(|t| t.character == "ann")
        .cloned()
        .collect();
    train_takes.push(bob[0].clone());
    let (mut cast_scores, mut ridge_scores) = (Vec::new(), Vec::new());
    for &seed in seeds {
        let character = cast(true);
        let config = TrainConfig {
            seed,
            ..TrainConfig::default()
        };
        let bundle = train(
            &TrainInput {
                character: &character,
                takes: &train_takes,
                publish_sha256: Vec::new(),
                validation: None,
                config,
                parent: None,
                device: Device::Cpu,
            },
            &mut Silent,
        )
        .expect("training");
        let model = Model::new(&bundle, Device::Cpu).expect("model");
        for test in &bob[1..] {
            let judge = Judge::new(&train_takes, test, &character).expect("judge");
            let keys = model
                .infer(
                    &test.audio,
                    &InferOptions {
                        start_frame: test.audio_start_frame.round() as i64,
                        character: Some("bob".into()),
                        ..InferOptions::default()
                    },
                )
                .expect("inference");
            let candidate = audio2rig_core::eval::Candidate {
                name: MODEL.into(),
                channels: keys.into_iter().map(|c| (c.name, c.keys)).collect(),
            };
            cast_scores.push(judge.score(&candidate).overall);
        }
    }
    let character = cast(true);
    for test in &bob[1..] {
        let own = [bob[0].clone()];
        let judge = Judge::new(&own, test, &character).expect("judge");
        // Ridge picks its penalty on a validation take: the one shot itself (in-sample).
        let (candidates, _) =
            baselines(&own, bob[0], &judge, &BaselineSet::default()).expect("ridge");
        let ridge = candidates
            .iter()
            .find(|c| c.name == "ridge")
            .expect("ridge");
        ridge_scores.push(judge.score(ridge).overall);
    }
    println!(
        "bob with one shot of his own, keyed on his {} others:",
        bob.len() - 1
    );
    println!(
        "{}",
        row("cast (ann's takes + 1)", &mean_scores(&cast_scores))
    );
    println!(
        "{}",
        row("alone: ridge on the shot", &mean_scores(&ridge_scores))
    );
}
