//! The artist's controls, through a model trained briefly on a SYNTHETIC character: each changes
//! the keys the way an animator expects.

use std::collections::BTreeMap;
use std::sync::{Mutex, MutexGuard, OnceLock};

use audio2rig_core::character::Character;
use audio2rig_core::curve;
use audio2rig_core::formats::keys::KeyChannel;
use audio2rig_core::formats::settings::{
    EmotionKey, EmotionSpec, Filters, Settings, TangentFilter, ValueFilter,
};
use audio2rig_core::infer::{InferOptions, Keying, Model};
use audio2rig_core::nets::bundle::KeySource;
use audio2rig_core::nets::config::Schedule;
use audio2rig_core::nets::testing::{synthetic_take, train_on_cpu};
use audio2rig_core::nets::{Bundle, TrainConfig};
use tch::Device;

const START: i64 = 1001;

/// Trained once for the whole file; libtorch tensors are not `Sync`, so the tests take turns.
fn model() -> MutexGuard<'static, (Model, Vec<f32>)> {
    static MODEL: OnceLock<Mutex<(Model, Vec<f32>)>> = OnceLock::new();
    let model = MODEL.get_or_init(|| {
        let takes: Vec<_> = [(11, 0.0), (12, 1.0), (13, 0.0), (14, 1.0)]
            .iter()
            .map(|&(seed, sad)| synthetic_take(seed, 12.0, 24.0, START, sad).unwrap())
            .collect();
        let character = Character::new("synthetic_sam", 24.0);
        let mut config = TrainConfig::tiny();
        config.threads = 1;
        // Enough training and held-out takes that the brow is learnt and the lid's chance
        // correlation on the held-out takes stays under the fallback threshold (with 6 s takes,
        // 6 epochs and 2 members both were down to the seed: 2 of 6 seeds passed; now 5 of 6).
        config.audio.schedule = Schedule::short(20);
        config.audio.members = 4;
        let bundle: Bundle = train_on_cpu(&character, &takes, config).unwrap();
        // Held-out audio the model never heard.
        let audio = synthetic_take(99, 10.0, 24.0, START, 0.0).unwrap().audio;
        Mutex::new((Model::new(&bundle, Device::Cpu).unwrap(), audio))
    });
    model
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Keys by KeyNet (the tests below were written for its keys, which do not depend on the values).
fn infer(settings: Settings) -> Vec<KeyChannel> {
    infer_keyed(settings, Keying::KeyNet)
}

fn infer_keyed(settings: Settings, keying: Keying) -> Vec<KeyChannel> {
    let guard = model();
    let (model, audio) = &*guard;
    model
        .infer(
            audio,
            &InferOptions {
                start_frame: START,
                settings,
                keying,
                ..InferOptions::default()
            },
        )
        .unwrap()
}

fn count(channels: &[KeyChannel]) -> usize {
    channels.iter().map(|c| c.keys.len()).sum()
}

fn frames() -> usize {
    let guard = model();
    let (model, audio) = &*guard;
    model.frames_for(audio.len())
}

fn sampled(c: &KeyChannel) -> Vec<f64> {
    curve::sample(&c.keys, START as f64, frames())
}

fn with_filters(f: Filters) -> Settings {
    Settings {
        filters: Some(f),
        ..Settings::default()
    }
}

#[test]
fn every_moving_channel_is_keyed_within_the_take() {
    let out = infer(Settings::default());
    let names: Vec<&str> = out.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "jaw_ctrl.translateY",
            "mouth_ctrl.wide",
            "tongue_ctrl.up",
            "brow_ctrl.raise",
            "eye_ctrl.lid"
        ]
    );
    let last = START + frames() as i64 - 1;
    for c in &out {
        assert_eq!(
            c.keys[0].frame, START as f64,
            "{}: first frame keyed",
            c.name
        );
        assert_eq!(
            c.keys.last().unwrap().frame,
            last as f64,
            "{}: last frame keyed",
            c.name
        );
        assert!(c.keys.windows(2).all(|w| w[1].frame - w[0].frame >= 2.0));
    }
}

#[test]
fn more_density_more_keys() {
    for keying in [Keying::KeyNet, Keying::Reduction] {
        let density = |d: f64| {
            count(&infer_keyed(
                Settings {
                    key_density: Some(d),
                    ..Settings::default()
                },
                keying,
            ))
        };
        let (half, one, two) = (density(0.5), density(1.0), density(2.0));
        assert!(
            half < one && one < two,
            "{keying:?}: 0.5 -> {half}, 1 -> {one}, 2 -> {two} keys"
        );
    }
}

#[test]
fn by_default_each_part_is_keyed_the_way_its_bundle_chose_on_validation() {
    let auto = infer_keyed(Settings::default(), Keying::Auto);
    let by_keynet = infer_keyed(Settings::default(), Keying::KeyNet);
    let by_reduction = infer_keyed(Settings::default(), Keying::Reduction);
    let guard = model();
    for (i, c) in auto.iter().enumerate() {
        let part = guard
            .0
            .header
            .parts
            .iter()
            .find(|p| p.name == c.part)
            .unwrap();
        let want = match part.keys_from {
            KeySource::Keynet => &by_keynet[i],
            KeySource::Reduction => &by_reduction[i],
        };
        assert_eq!(c, want, "{}: not keyed as the bundle chose", c.name);
    }
}

#[test]
fn on_twos_and_fours_keys_land_on_multiples_of_the_rate() {
    for rate in [2u32, 4] {
        let out = infer(with_filters(Filters {
            rate: Some(rate),
            ..Filters::default()
        }));
        for c in &out {
            for k in &c.keys {
                let rel = k.frame as i64 - START;
                assert_eq!(
                    rel % i64::from(rate),
                    0,
                    "{} key at {} on {rate}s",
                    c.name,
                    k.frame
                );
            }
        }
        assert!(count(&out) < count(&infer(Settings::default())) + 8);
    }
}

#[test]
fn an_emotion_key_at_frame_100_changes_the_curves_after_it_not_before() {
    let neutral = infer(Settings::default());
    let change = START + 100;
    let keyed = infer(Settings {
        emotion: Some(EmotionSpec::Keys(vec![
            EmotionKey {
                frame: START as f64,
                weights: BTreeMap::new(),
            },
            EmotionKey {
                frame: change as f64,
                weights: BTreeMap::new(),
            },
            EmotionKey {
                frame: (change + 24) as f64,
                weights: BTreeMap::from([("sad".to_string(), 1.0)]),
            },
        ])),
        ..Settings::default()
    });
    let mut changed_after = 0.0f64;
    for (a, b) in neutral.iter().zip(&keyed) {
        // Up to the key before the last key at or before frame 100 the curves are the same: the
        // last one's clamped tangent reads the next key, which the emotion moved, so the
        // segment into it may bend (as in Maya when a later key changes).
        let before: Vec<f64> = a
            .keys
            .iter()
            .filter(|k| k.frame <= change as f64)
            .map(|k| k.frame)
            .collect();
        let last_before = before
            .len()
            .checked_sub(2)
            .map_or(START as f64, |i| before[i]);
        let upto = (last_before - START as f64) as usize;
        let (sa, sb) = (sampled(a), sampled(b));
        for f in 0..=upto {
            assert_eq!(
                sa[f],
                sb[f],
                "{} changed at frame {} before the emotion key",
                a.name,
                START + f as i64
            );
        }
        let after = (change + 24 - START) as usize;
        for f in after..sa.len() {
            changed_after = changed_after.max((sa[f] - sb[f]).abs());
        }
    }
    assert!(
        changed_after > 1e-4,
        "sad did not change the curves after the key"
    );
}

/// The eyelid drifts on a sine the audio does not carry: it holds the emotion pose, with a key at
/// each end, and an emotion key moves it (with a few keys where the mix changes).
#[test]
fn a_channel_the_audio_does_not_carry_holds_the_emotion_pose_with_few_keys() {
    {
        let guard = model();
        let upper = guard.0.header.part("upper").unwrap();
        assert_eq!(
            upper.fallback,
            ["eye_ctrl.lid"],
            "held-out correlations of {:?}: {:?}",
            upper.channels,
            upper.metrics.channel_corr
        );
    }
    let lid = |settings: Settings| {
        let out = infer_keyed(settings, Keying::Auto);
        out.into_iter().find(|c| c.name == "eye_ctrl.lid").unwrap()
    };
    let sad = |w: f64| Settings {
        emotion: Some(EmotionSpec::Constant(BTreeMap::from([(
            "sad".to_string(),
            w,
        )]))),
        ..Settings::default()
    };
    let neutral = lid(Settings::default());
    assert_eq!(neutral.keys.len(), 2, "{:?}", neutral.keys);
    let s = sampled(&neutral);
    assert!(s.iter().all(|v| (v - s[0]).abs() < 1e-9), "a held pose");
    // The takes' sad lids sit 0.2 lower.
    let low = sampled(&lid(sad(1.0)))[0];
    assert!(
        (s[0] - low - 0.2).abs() < 0.05,
        "neutral {} sad {low}",
        s[0]
    );
    let keyed = lid(Settings {
        emotion: Some(EmotionSpec::Keys(vec![
            EmotionKey {
                frame: (START + 100) as f64,
                weights: BTreeMap::new(),
            },
            EmotionKey {
                frame: (START + 124) as f64,
                weights: BTreeMap::from([("sad".to_string(), 1.0)]),
            },
        ])),
        ..Settings::default()
    });
    assert!(keyed.keys.len() <= 6, "{:?}", keyed.keys);
    let k = sampled(&keyed);
    assert!((k[50] - s[0]).abs() < 1e-6 && (k[200] - low).abs() < 1e-3);
}

#[test]
fn sadness_lowers_the_brows() {
    let brow = |w: f64| {
        let out = infer(Settings {
            emotion: Some(EmotionSpec::Constant(BTreeMap::from([(
                "sad".to_string(),
                w,
            )]))),
            ..Settings::default()
        });
        let c = out.iter().find(|c| c.name == "brow_ctrl.raise").unwrap();
        let s = sampled(c);
        s.iter().sum::<f64>() / s.len() as f64
    };
    let (happy, sad, half) = (brow(0.0), brow(1.0), brow(0.5));
    assert!(
        sad < half && half < happy,
        "brow mean: sad 0 -> {happy}, 0.5 -> {half}, 1 -> {sad}"
    );
}

#[test]
fn value_filter_scales_clamps_and_kills_flutter() {
    let plain = infer(Settings::default());
    let filtered = infer(with_filters(Filters {
        value: Some(ValueFilter {
            gain: 2.0,
            max: Some(0.3),
            threshold: 0.05,
            ..ValueFilter::default()
        }),
        ..Filters::default()
    }));
    for (p, f) in plain.iter().zip(&filtered) {
        assert_eq!(
            p.keys.len(),
            f.keys.len(),
            "the value filter does not move keys"
        );
        for (kp, kf) in p.keys.iter().zip(&f.keys) {
            let want = (2.0 * kp.value).min(0.3);
            let want = if want.abs() < 0.05 { 0.0 } else { want };
            assert!(
                (kf.value - want).abs() < 1e-9,
                "{}: {} -> {}",
                p.name,
                kp.value,
                kf.value
            );
        }
    }
}

#[test]
fn tangent_filters_flat_linear_and_clamped() {
    let flat = infer(with_filters(Filters {
        tangent: Some(TangentFilter::Flat),
        ..Filters::default()
    }));
    assert!(
        flat.iter()
            .flat_map(|c| &c.keys)
            .all(|k| k.in_slope == 0.0 && k.out_slope == 0.0)
    );
    let linear = infer(with_filters(Filters {
        tangent: Some(TangentFilter::Linear),
        ..Filters::default()
    }));
    for c in &linear {
        for w in c.keys.windows(2) {
            let secant = (w[1].value - w[0].value) / (w[1].frame - w[0].frame);
            assert!(
                (w[0].out_slope - secant).abs() < 1e-9 && (w[1].in_slope - secant).abs() < 1e-9
            );
        }
    }
    let clamped = infer(with_filters(Filters {
        tangent: Some(TangentFilter::Clamped),
        ..Filters::default()
    }));
    // No overshoot: between two keys the curve stays between their values.
    for c in &clamped {
        for w in c.keys.windows(2) {
            let (lo, hi) = (w[0].value.min(w[1].value), w[0].value.max(w[1].value));
            for f in (w[0].frame as i64)..=(w[1].frame as i64) {
                let v = curve::evaluate(&c.keys, f as f64);
                assert!(
                    v >= lo - 1e-9 && v <= hi + 1e-9,
                    "{} overshoots at {f}",
                    c.name
                );
            }
        }
    }
}

#[test]
fn smoothing_the_mouth_smooths_only_the_mouth() {
    let jitter = |c: &KeyChannel| {
        let s = sampled(c);
        s.windows(3)
            .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs())
            .sum::<f64>()
    };
    let plain = infer(Settings::default());
    let smooth = infer(Settings {
        smooth: BTreeMap::from([("mouth".to_string(), 3.0)]),
        ..Settings::default()
    });
    for (p, s) in plain.iter().zip(&smooth) {
        if p.part == "mouth" {
            assert!(
                jitter(s) < jitter(p),
                "{}: smoothing did not smooth",
                p.name
            );
        } else {
            assert_eq!(p, s, "{}: another part's curve changed", p.name);
        }
    }
}

#[test]
fn stepped_keys_hold_for_at_least_the_minimum() {
    let hold = 3;
    let out = infer(Settings {
        stepped: Some(hold),
        ..Settings::default()
    });
    for c in &out {
        assert!(
            c.keys
                .iter()
                .all(|k| k.in_slope == 0.0 && k.out_slope == 0.0)
        );
        // Read at whole frames the curve is a staircase whose steps last >= `hold` frames.
        let s = sampled(c);
        let mut run = 1;
        for f in 1..s.len() {
            // Hermite evaluation between two equal keys rounds in the last bits.
            if (s[f] - s[f - 1]).abs() <= 1e-12 * s[f].abs().max(1.0) {
                run += 1;
            } else {
                assert!(
                    run >= hold as usize,
                    "{}: a step of {run} frames ends at {f}",
                    c.name
                );
                run = 1;
            }
        }
    }
}
