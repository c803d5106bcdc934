//! A SYNTHETIC cast of two characters on one rig, with different habits (jaw amplitude, on 1s
//! against on 2s, a lip corner habit): one model trained on both keys each with its own style,
//! asks who speaks, scores each member on its own held-out take, and trains on a member that
//! lacks one of the cast's channels without learning from what is not there.

use std::sync::OnceLock;

use audio2rig_core::character::{Cast, Character};
use audio2rig_core::dataset::Take;
use audio2rig_core::formats::settings::Settings;
use audio2rig_core::infer::{InferOptions, Model};
use audio2rig_core::nets::bundle::{KeyRate, KeySource};
use audio2rig_core::nets::config::Calibrate;
use audio2rig_core::nets::testing::{styled_take, train_on_cpu};
use audio2rig_core::nets::{Bundle, TrainConfig};
use audio2rig_core::synthetic::{ANN, BOB, Style};
use tch::Device;

fn cast() -> Character {
    let mut c = Character::new("duo", 24.0);
    c.cast = Some(Cast::of_characters(vec!["ann".into(), "bob".into()]));
    c
}

/// Two takes of each; ann's lack the tongue channel (her rig has none).
fn takes() -> Vec<Take> {
    let take =
        |seed, who: &str, style| styled_take(seed, 8.0, (24.0, 1001), 0.0, (who, style)).unwrap();
    let mut takes = vec![
        take(1, "ann", &ANN.1),
        take(2, "bob", &BOB.1),
        take(3, "ann", &ANN.1),
        take(4, "bob", &BOB.1),
    ];
    for t in takes.iter_mut().filter(|t| t.character == "ann") {
        let i = t.channel_index("tongue_ctrl.up").unwrap();
        t.channels.remove(i);
        t.values.remove(i);
        t.keys.remove(i);
    }
    takes
}

fn trained() -> &'static Bundle {
    static BUNDLE: OnceLock<Bundle> = OnceLock::new();
    BUNDLE.get_or_init(|| train_on_cpu(&cast(), &takes(), cast_config(Calibrate::Off)).unwrap())
}

/// The cast trained with a calibration line per member (`audio.calibrate` = cast) and no ridge
/// (`audio.ridge_cast` off), so that the key file moves as the lines alone say.
fn calibrated() -> &'static Bundle {
    static BUNDLE: OnceLock<Bundle> = OnceLock::new();
    BUNDLE.get_or_init(|| {
        let mut config = cast_config(Calibrate::Cast);
        config.audio.ridge_cast = false;
        train_on_cpu(&cast(), &takes(), config).unwrap()
    })
}

/// The cast trained with its ridge head per member (`audio.ridge_cast`) taking the whole of the
/// curve's slow motion (`audio.ridge_share` 1), so that the keys show whose ridge spoke.
fn member_ridges() -> &'static Bundle {
    static BUNDLE: OnceLock<Bundle> = OnceLock::new();
    BUNDLE.get_or_init(|| {
        let mut config = cast_config(Calibrate::Off);
        config.audio.ridge_share = 1.0;
        train_on_cpu(&cast(), &takes(), config).unwrap()
    })
}

fn cast_config(calibrate: Calibrate) -> TrainConfig {
    let mut config = TrainConfig::tiny();
    config.threads = 1;
    config.audio.members = 2;
    config.audio.calibrate = calibrate;
    config
}

/// The audio of a synthetic shot no model trained on.
fn new_shot() -> Vec<f32> {
    styled_take(50, 8.0, (24.0, 1001), 0.0, ("", &Style::default()))
        .unwrap()
        .audio
}

/// Bob's jaw keyed from `audio` moves further than ann's: the truth's ratio is 1.6 / 0.5 = 3.2,
/// and the tiny networks need only show the direction.
fn assert_jaws_apart(model: &Model, audio: &[f32]) {
    let (ann, bob) = (
        jaw_range(model, audio, "ann"),
        jaw_range(model, audio, "bob"),
    );
    assert!(
        bob > 1.3 * ann,
        "bob's jaw range {bob:.3} against ann's {ann:.3}"
    );
}

/// The jaw's peak-to-peak range keyed from a new synthetic shot's audio, for `who`.
fn jaw_range(model: &Model, audio: &[f32], who: &str) -> f64 {
    let keys = model
        .infer(
            audio,
            &InferOptions {
                start_frame: 1001,
                character: Some(who.into()),
                ..InferOptions::default()
            },
        )
        .unwrap();
    let jaw = keys
        .iter()
        .find(|c| c.name == "jaw_ctrl.translateY")
        .unwrap();
    let values: Vec<f64> = jaw.keys.iter().map(|k| k.value).collect();
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    hi - lo
}

#[test]
fn each_member_is_keyed_in_its_own_style_and_scored_on_its_own() {
    let bundle = trained();
    let h = &bundle.header;
    assert_eq!(h.character.condition_len(), h.character.emotions.len() + 2);
    let mouth = h.part("mouth").unwrap();
    let poses = mouth.poses.as_ref().unwrap();
    assert_eq!(poses.emotions.len(), h.character.condition_len());
    // The first two AudioNets held out one take of each member.
    let members: Vec<&String> = mouth.metrics.members.keys().collect();
    assert_eq!(
        members,
        ["ann", "bob"],
        "{:?}",
        mouth.metrics.validation_take
    );

    let model = Model::new(bundle, Device::Cpu).unwrap();
    let audio = new_shot();
    assert_jaws_apart(&model, &audio);

    let ask = |who: Option<&str>| {
        model
            .infer(
                &audio,
                &InferOptions {
                    start_frame: 1001,
                    character: who.map(String::from),
                    ..InferOptions::default()
                },
            )
            .unwrap_err()
            .to_string()
    };
    let e = ask(None);
    assert!(
        e.contains("name the character") && e.contains("ann, bob"),
        "{e}"
    );
    let e = ask(Some("carl"));
    assert!(e.contains("\"carl\"") && e.contains("duo"), "{e}");
    // A member the model never saw a take of has an untrained condition: refused.
    let mut unseen = bundle.clone();
    for t in &mut unseen.header.manifest {
        if t.character == "bob" {
            t.character = "ann".into();
        }
    }
    let unseen = Model::new(&unseen, Device::Cpu).unwrap();
    let e = unseen
        .infer(
            &audio,
            &InferOptions {
                start_frame: 1001,
                character: Some("bob".into()),
                ..InferOptions::default()
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("without a take of \"bob\""), "{e}");
}

#[test]
fn each_member_blends_its_own_ridge_and_a_cast_has_none_without_the_option() {
    // On (the default), a cast blends a ridge per member; off, none (one map would pull the
    // members together).
    let ridge = trained().header.part("mouth").unwrap().ridge;
    assert!(ridge.and_then(|r| r.borrow).is_some(), "{ridge:?}");
    assert!(calibrated().header.part("mouth").unwrap().ridge.is_none());
    let bundle = member_ridges();
    let blend = bundle.header.part("mouth").unwrap().ridge.unwrap();
    let borrow = blend.borrow.expect("a cast records the others' weight");
    assert!((0.0..1.0).contains(&borrow), "borrow {borrow}");
    assert_eq!(blend.share, 1.0);
    // The heads load from the bundle's bytes, one per member, and each keys its member's jaw:
    // with one map for both (or the wrong member's) the ranges would come out alike.
    assert_jaws_apart(&Model::new(bundle, Device::Cpu).unwrap(), &new_shot());
}

#[test]
fn a_member_without_a_channel_trains_it_from_the_others_only() {
    let bundle = trained();
    let tongue = bundle
        .header
        .part("tongue")
        .expect("the tongue part trains on bob's takes");
    // Its mean is bob's tongue alone (ann's frames are absent, not zeros at the mean).
    let takes = takes();
    let bob: Vec<f64> = takes
        .iter()
        .filter(|t| t.character == "bob")
        .flat_map(|t| t.values[t.channel_index("tongue_ctrl.up").unwrap()].clone())
        .collect();
    let mean = bob.iter().sum::<f64>() / bob.len() as f64;
    assert!((tongue.mean[0] - mean).abs() < 1e-9);
    // Scored only where the channel is: bob's held-out take (ann's would score a constant).
    let scored: Vec<&String> = tongue.metrics.members.keys().collect();
    assert_eq!(scored, ["bob"]);
    let skill = tongue.metrics.keys.unwrap().skill;
    assert_eq!(skill, tongue.metrics.members["bob"].skill);
}

#[test]
fn each_member_gets_the_key_rate_measured_on_its_own_takes() {
    let bundle = trained();
    let mouth = bundle.header.part("mouth").unwrap();
    let rate = mouth
        .key_rate
        .as_ref()
        .expect("the takes carry animator keys");
    assert_eq!(rate.members.len(), 2);
    // Ann is keyed on 1s and bob on 2s: ann's animators put down more keys for the rule's count.
    assert!(
        rate.members[0] > rate.members[1],
        "ann {:.3}, bob {:.3}",
        rate.members[0],
        rate.members[1]
    );

    // The keys of who speaks follow that member's rate, KeyNet's and the rule's alike (rates
    // below 1: the tiny networks' jittery curves get nearly a rule key every other frame, as many
    // as `keys.min_spacing` allows KeyNet, so three times the density gives clearly more keys,
    // not three times as many: 1.3 x at least).
    let audio = styled_take(51, 8.0, (24.0, 1001), 0.0, ("", &Style::default()))
        .unwrap()
        .audio;

    // On a new take the members' mean is keyed at least as densely as the rate, for one member
    // more: the rate was fitted on one member's curve, and the mean of two is smoother
    // (`infer::ensemble_rate`; the ridge blended into every curve makes them alike, so not always).
    let model = Model::new(bundle, Device::Cpu).unwrap();
    let frames = model.frames_for(audio.len());
    let features = model.features(&audio, frames).unwrap();
    let mut raised = 0;
    for (m, who) in ["ann", "bob"].iter().enumerate() {
        let cond = model
            .conditions(None, Some(who), None, 1001, frames)
            .unwrap();
        let dense = model.dense(&features, frames, &cond);
        let on_take = dense.iter().find(|d| d.part == "mouth").unwrap().key_rate;
        let fitted = rate.members[m];
        assert!(
            on_take >= fitted && on_take <= 2.0 * fitted,
            "{who}: {on_take:.3} on the take, fitted {fitted:.3}"
        );
        raised += usize::from(on_take > fitted);
    }
    assert!(raised > 0, "neither member's mean was keyed more densely");
    let mouth_keys = |source: KeySource, members: Vec<f64>, who: &str| -> usize {
        let mut b = bundle.clone();
        let mouth = b.header.part_mut("mouth").unwrap();
        mouth.keys_from = source;
        mouth.key_rate = Some(KeyRate { all: 1.0, members });
        let model = Model::new(&b, Device::Cpu).unwrap();
        let opts = InferOptions {
            start_frame: 1001,
            character: Some(who.into()),
            ..InferOptions::default()
        };
        let keys = model.infer(&audio, &opts).unwrap();
        keys.iter()
            .filter(|c| c.part == "mouth")
            .map(|c| c.keys.len())
            .sum()
    };
    // Each member's rate, high then low (the other member's the other way round).
    for source in [KeySource::Keynet, KeySource::Reduction] {
        for (who, high, low) in [
            ("ann", [0.9, 0.3], [0.3, 0.9]),
            ("bob", [0.3, 0.9], [0.9, 0.3]),
        ] {
            let dense = mouth_keys(source, high.to_vec(), who);
            let sparse = mouth_keys(source, low.to_vec(), who);
            assert!(
                dense as f64 > 1.3 * sparse as f64,
                "{source:?}, {who}: {dense} against {sparse}"
            );
        }
    }
}

#[test]
fn each_member_is_calibrated_on_its_own_held_out_takes() {
    assert!(
        trained()
            .header
            .parts
            .iter()
            .all(|p| p.calibration.is_empty() && p.member_calibration.is_empty())
    );
    let bundle = calibrated();
    let header = bundle.header.part("mouth").unwrap();
    let lines = &header.member_calibration;
    assert_eq!(lines.len(), 2, "a line per member");
    let max = bundle.header.config.audio.calibrate_max_gain;
    for l in lines.iter().chain([&header.calibration]) {
        assert_eq!(l.len(), header.channels.len());
        assert!(l.iter().all(|[_, g]| (0.0..=max).contains(g)), "{l:?}");
    }
    // Fitted on different takes: ann's jaw line is not bob's.
    let jaw = header
        .channels
        .iter()
        .position(|c| c == "jaw_ctrl.translateY")
        .unwrap();
    assert_ne!(lines[0][jaw], lines[1][jaw]);

    // Who speaks gets their own line: ann's jaw held still (gain 0) leaves bob's keys alone.
    let audio = styled_take(52, 8.0, (24.0, 1001), 0.0, ("", &Style::default()))
        .unwrap()
        .audio;
    let mut still = bundle.clone();
    still.header.part_mut("mouth").unwrap().member_calibration[0][jaw] = [0.5, 0.0];
    let (model, still) = (
        Model::new(bundle, Device::Cpu).unwrap(),
        Model::new(&still, Device::Cpu).unwrap(),
    );
    assert!(jaw_range(&still, &audio, "ann") < 1e-9);
    assert!(jaw_range(&model, &audio, "ann") > 1e-3);
    assert_eq!(
        jaw_range(&still, &audio, "bob"),
        jaw_range(&model, &audio, "bob")
    );
}

#[test]
fn a_hostile_calibration_is_refused() {
    let bundle = calibrated();
    let refused = |edit: &dyn Fn(&mut Bundle)| {
        let mut b = bundle.clone();
        edit(&mut b);
        Bundle::from_bytes(&b.to_bytes().unwrap())
            .unwrap_err()
            .to_string()
    };
    let edits: [&dyn Fn(&mut Bundle); 4] = [
        &|b| b.header.parts[0].member_calibration[1][0][1] = 1e6,
        &|b| b.header.parts[0].member_calibration[0][0][0] = 2e3,
        &|b| b.header.parts[0].member_calibration.push(Vec::new()),
        &|b| b.header.parts[0].calibration[0][1] = -1.0,
    ];
    for edit in edits {
        let msg = refused(edit);
        assert!(msg.contains("its calibration is not"), "{msg}");
    }
    Bundle::from_bytes(&bundle.to_bytes().unwrap()).expect("the trained bundle reads back");
}

/// One character's two manners as a cast by manner: the takes say their manner (`publish.json`'s
/// `manner`; one says none and counts as the default), and the model keys in the manner a drop
/// names, else in the default.
#[test]
fn a_cast_by_manner_keys_in_the_manner_named_else_the_default() {
    let mut sam = Character::new("sam", 24.0);
    sam.cast = Some(Cast::of_manners(
        vec!["small".into(), "big".into()],
        "small",
    ));
    let mut takes = takes();
    for (i, t) in takes.iter_mut().enumerate() {
        // ann's small jaw, bob's big one; ann's second take names no manner.
        t.manner = match (t.character.as_str(), i) {
            ("ann", 2) => None,
            ("ann", _) => Some("small".into()),
            _ => Some("big".into()),
        };
        t.character = "sam".into();
    }
    // A manner the cast does not list is refused, naming the take.
    let mut odd = takes.clone();
    odd[1].manner = Some("round".into());
    let e = train_on_cpu(&sam, &odd, cast_config(Calibrate::Off)).unwrap_err();
    let e = e.to_string();
    assert!(
        e.contains(&odd[1].name) && e.contains("\"round\" is not one of \"sam\"'s manners"),
        "{e}"
    );
    let bundle = train_on_cpu(&sam, &takes, cast_config(Calibrate::Off)).unwrap();
    let h = &bundle.header;
    assert_eq!(h.character.condition_len(), h.character.emotions.len() + 2);
    let members: Vec<&String> = h.part("mouth").unwrap().metrics.members.keys().collect();
    assert_eq!(members, ["big", "small"]);
    let manners: Vec<Option<&str>> = h.manifest.iter().map(|t| t.manner.as_deref()).collect();
    assert_eq!(manners, [Some("small"), Some("big"), None, Some("big")]);

    let model = Model::new(&bundle, Device::Cpu).unwrap();
    let audio = new_shot();
    let keys = |character: Option<&str>, manner: Option<&str>| {
        model.infer(
            &audio,
            &InferOptions {
                start_frame: 1001,
                character: character.map(String::from),
                settings: Settings {
                    manner: manner.map(String::from),
                    ..Settings::default()
                },
                ..InferOptions::default()
            },
        )
    };
    let jaw = |manner| {
        let keys = keys(None, Some(manner)).unwrap();
        let jaw = keys.iter().find(|c| c.name == "jaw_ctrl.translateY");
        let values: Vec<f64> = jaw.unwrap().keys.iter().map(|k| k.value).collect();
        values.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - values.iter().copied().fold(f64::INFINITY, f64::min)
    };
    let (small, big) = (jaw("small"), jaw("big"));
    assert!(big > 1.3 * small, "big {big:.3} against small {small:.3}");
    // No manner named: the default's keys, exactly; the character's own name is welcome.
    assert_eq!(
        keys(Some("sam"), None).unwrap(),
        keys(None, Some("small")).unwrap()
    );
    let e = keys(None, Some("tiny")).unwrap_err().to_string();
    assert!(e.contains("manners small, big, not in \"tiny\""), "{e}");
    let e = keys(Some("ann"), None).unwrap_err().to_string();
    assert!(e.contains("for \"sam\", not for \"ann\""), "{e}");
    // A character's own model has no manners to key in.
    let e = Model::new(trained(), Device::Cpu)
        .unwrap()
        .infer(
            &audio,
            &InferOptions {
                character: Some("ann".into()),
                settings: Settings {
                    manner: Some("small".into()),
                    ..Settings::default()
                },
                ..InferOptions::default()
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("has no manners"), "{e}");
}
