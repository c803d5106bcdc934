//! A SYNTHETIC cast, cross-validated (docs/character.md and docs/experiments.md, "Casts"): two characters on one rig with
//! different habits (ann: small jaw, on 1s; bob: big jaw, on 2s, lip corners that widen with the
//! jaw), each take held out in turn, for three ways to train: one model per character, one shared
//! model that does not know who speaks, and the cast's model conditioned on the member. Then the
//! one-shot case: bob with a single shot of his own, in the cast or alone.
//!
//! `cargo bench -p audio2rig-core --bench cast [-- --seeds 1,2 --takes 3 --seconds 15]`, with
//! `--one-shot` for that case alone (no cross-validation); `--no-own`, `--no-shared` and
//! `--no-cast` skip the per-member models, the shared one and the conditioned cast (with the
//! one-shot case; `--no-one-shot` skips that alone); `--no-member-head` and `--no-key-rate`
//! train without `audio.member_head` or `keys.fit_rate` (both on by default; `--member-head` is
//! accepted and changes nothing), `--no-ridge-cast` trains the conditioned cast without its ridge
//! head per member (`audio.ridge_cast`, on by default), `--member-input` trains it with
//! `audio.member_input` (off by default), and
//! `--member-head-rate K`, `--calibrate MODE`, `--calibrate-max-gain G` and `--fallback-z Z` set
//! `audio.member_head_rate`, `audio.calibrate`, `audio.calibrate_max_gain` and
//! `audio.fallback_z`. Prints a table per
//! member: key-file skill, corr, key_f1, and the style statistics amplitude_ratio,
//! amplitude_error and key_count_ratio (docs/design.md, "Metrics"), then the amplitude ratio
//! channel by channel. Synthetic figures: they say the cast keeps styles
//! apart, nothing about real animation.

use std::collections::BTreeMap;

use audio2rig_core::character::{Cast, Character};
use audio2rig_core::cv::{self, CvOptions, MODEL};
use audio2rig_core::dataset::Take;
use audio2rig_core::eval::{BaselineSet, Judge, baselines, ridge_split};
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
    /// The one-shot case alone (skips the three cross-validations).
    one_shot: bool,
    /// Skip the per-member models' cross-validation, the shared model's.
    no_own: bool,
    no_shared: bool,
    /// Skip the conditioned cast's cross-validation and the one-shot case after it.
    no_cast: bool,
    /// Skip the one-shot case after the conditioned cast's cross-validation.
    no_one_shot: bool,
    /// The config every model trains with (the defaults, less what `--no-member-head` and
    /// `--no-key-rate` switch off).
    config: TrainConfig,
}

fn args() -> Args {
    let mut a = Args {
        seeds: vec![1],
        takes: 3,
        seconds: 15.0,
        one_shot: argv_has("--one-shot"),
        no_own: argv_has("--no-own"),
        no_shared: argv_has("--no-shared"),
        no_cast: argv_has("--no-cast"),
        no_one_shot: argv_has("--no-one-shot"),
        config: TrainConfig::default(),
    };
    let argv: Vec<String> = std::env::args().collect();
    for w in argv.windows(2) {
        match w[0].as_str() {
            "--seeds" => a.seeds = w[1].split(',').filter_map(|s| s.parse().ok()).collect(),
            "--takes" => a.takes = w[1].parse().expect("--takes N"),
            "--seconds" => a.seconds = w[1].parse().expect("--seconds S"),
            "--calibrate" => {
                a.config.audio.calibrate =
                    serde_json::from_value(serde_json::Value::String(w[1].clone()))
                        .expect("--calibrate off|cast|always")
            }
            "--calibrate-max-gain" => {
                a.config.audio.calibrate_max_gain = w[1].parse().expect("--calibrate-max-gain G")
            }
            "--fallback-z" => a.config.audio.fallback_z = w[1].parse().expect("--fallback-z Z"),
            "--member-head-rate" => {
                a.config.audio.member_head_rate = w[1].parse().expect("--member-head-rate K")
            }
            _ => {}
        }
    }
    a.config.audio.member_head = !argv_has("--no-member-head");
    a.config.audio.member_input = argv_has("--member-input");
    a.config.keys.fit_rate = !argv_has("--no-key-rate");
    a.config.audio.ridge_cast = !argv_has("--no-ridge-cast");
    a
}

fn argv_has(flag: &str) -> bool {
    std::env::args().any(|a| a == flag)
}

fn cast(condition: bool) -> Character {
    let mut c = Character::new("duo", 24.0);
    c.cast = Some(Cast {
        condition,
        ..Cast::of_characters(MEMBERS.iter().map(|(m, _)| m.to_string()).collect())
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

/// The networks' key-file scores per member, over every fold and seed of `report`, and per
/// channel its mean amplitude ratio (over the folds where the truth moves).
fn per_member(report: &cv::CvReport) -> BTreeMap<String, (Scores, BTreeMap<String, f64>)> {
    let mut by: BTreeMap<String, Vec<&cv::CvRun>> = BTreeMap::new();
    for r in report.runs.iter().filter(|r| r.candidate == MODEL) {
        let member = r.fold.split('/').nth(1).unwrap_or("").to_string();
        by.entry(member).or_default().push(r);
    }
    by.into_iter()
        .map(|(m, runs)| {
            let overall = mean_scores(&runs.iter().map(|r| r.scores).collect::<Vec<_>>());
            let mut channels: BTreeMap<String, Vec<Scores>> = BTreeMap::new();
            for (c, s) in runs.iter().flat_map(|r| &r.channels) {
                channels.entry(c.clone()).or_default().push(*s);
            }
            let amplitude = (channels.into_iter())
                .map(|(c, s)| (c, mean_scores(&s).amplitude_ratio))
                .collect();
            (m, (overall, amplitude))
        })
        .collect()
}

fn cross_validate(character: &Character, takes: &[Take], a: &Args) -> cv::CvReport {
    let opts = CvOptions {
        character,
        takes,
        config: a.config.clone(),
        seeds: a.seeds.clone(),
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
        "  {label:<28} skill {:.3}  corr {:.3}  key_f1 {:.3}  amplitude {:.2} (error {:.2})  \
         key_ratio {:.2}",
        s.skill, s.corr, s.key_f1, s.amplitude_ratio, s.amplitude_error, s.key_count_ratio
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
    if a.one_shot {
        return one_shot(&all, &a);
    }
    // Each way's rows as soon as its cross-validation ends (a run takes the better part of an
    // hour).
    let print = |label: &str, rows: &BTreeMap<String, (Scores, BTreeMap<String, f64>)>| {
        for (who, _) in MEMBERS {
            if let Some((scores, amplitude)) = rows.get(who) {
                println!("{who}: {}", row(label, scores));
                let each: Vec<String> = (amplitude.iter())
                    .map(|(c, a)| format!("{c} {a:.2}"))
                    .collect();
                println!("{who}:     amplitude per channel: {}", each.join(", "));
            }
        }
    };
    for &(who, _) in MEMBERS.iter().filter(|_| !a.no_own) {
        let own: Vec<Take> = all.iter().filter(|t| t.character == who).cloned().collect();
        let report = cross_validate(&Character::new(who, 24.0), &own, &a);
        print("own model", &per_member(&report));
    }
    if !a.no_shared {
        print(
            "shared, no condition",
            &per_member(&cross_validate(&cast(false), &all, &a)),
        );
    }
    if !a.no_cast {
        print(
            "cast, conditioned",
            &per_member(&cross_validate(&cast(true), &all, &a)),
        );
        if !a.no_one_shot {
            one_shot(&all, &a);
        }
    }
}

/// Bob with one shot of his own (his first) beside all of ann's, keyed on his other takes; and
/// alone: his own model trained on the one shot (cut into pieces that its AudioNets hold out in
/// turn), and ridge fit on it (its penalty chosen on the shot's second half).
fn one_shot(all: &[Take], a: &Args) {
    let bob: Vec<&Take> = all.iter().filter(|t| t.character == "bob").collect();
    let own = vec![bob[0].clone()];
    let mut with_ann: Vec<Take> = all
        .iter()
        .filter(|t| t.character == "ann")
        .cloned()
        .collect();
    with_ann.push(bob[0].clone());
    let tests = &bob[1..];
    let in_cast = keyed(&cast(true), &with_ann, tests, a);
    let alone = keyed(&Character::new("bob", 24.0), &own, tests, a);
    let character = cast(true);
    let ridge: Vec<Scores> = tests
        .iter()
        .map(|test| {
            let judge = Judge::new(&own, test, &character).expect("judge");
            let (fit, validation) = ridge_split(own.clone(), None).expect("ridge split");
            let (candidates, _) =
                baselines(&fit, &validation, &judge, &BaselineSet::default()).expect("ridge");
            let ridge = candidates
                .iter()
                .find(|c| c.name == "ridge")
                .expect("ridge");
            judge.score(ridge).overall
        })
        .collect();
    println!(
        "bob with one shot of his own, keyed on his {} others:",
        tests.len()
    );
    println!("{}", row("cast (ann's takes + 1)", &mean_scores(&in_cast)));
    println!(
        "{}",
        row("alone: own model on the shot", &mean_scores(&alone))
    );
    println!("{}", row("alone: ridge on the shot", &mean_scores(&ridge)));
}

/// The key-file scores on each of `tests` (keyed as bob), of a model of `character` trained on
/// `train_takes` with each seed.
fn keyed(character: &Character, train_takes: &[Take], tests: &[&Take], a: &Args) -> Vec<Scores> {
    let mut scores = Vec::new();
    for &seed in &a.seeds {
        let config = TrainConfig {
            seed,
            ..a.config.clone()
        };
        let bundle = train(
            &TrainInput {
                character,
                takes: train_takes,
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
        let who = character.cast.as_ref().map(|_| "bob".to_string());
        for test in tests {
            let judge = Judge::new(train_takes, test, character).expect("judge");
            let keys = model
                .infer(
                    &test.audio,
                    &InferOptions {
                        start_frame: test.audio_start_frame.round() as i64,
                        character: who.clone(),
                        ..InferOptions::default()
                    },
                )
                .expect("inference");
            let candidate = audio2rig_core::eval::Candidate {
                name: MODEL.into(),
                channels: keys.into_iter().map(|c| (c.name, c.keys)).collect(),
            };
            scores.push(judge.score(&candidate).overall);
        }
    }
    scores
}
