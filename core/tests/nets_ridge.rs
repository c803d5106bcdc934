//! The ridge blend (`audio.ridge_share`), on a model trained briefly on a SYNTHETIC character:
//! the head is fit and travels in the bundle, it moves the curves that follow the audio by its
//! share and leaves the fallback pose alone, and an emotion moves the blend as it moved the
//! networks' curve.

use std::collections::BTreeMap;
use std::sync::{Mutex, MutexGuard, OnceLock};

use audio2rig_core::character::Character;
use audio2rig_core::curve;
use audio2rig_core::formats::settings::{EmotionSpec, Settings};
use audio2rig_core::infer::{InferOptions, Keying, Model};
use audio2rig_core::metrics;
use audio2rig_core::nets::testing::{synthetic_take, train_on_cpu};
use audio2rig_core::nets::{Bundle, TrainConfig};
use tch::Device;

const START: i64 = 1001;
const SHARE: f64 = 0.3;

/// Trained once for the whole file, with the audio of a take none of the networks saw; the
/// tests take turns (libtorch tensors are not `Sync`).
fn trained() -> MutexGuard<'static, (Bundle, Vec<f32>)> {
    static TRAINED: OnceLock<Mutex<(Bundle, Vec<f32>)>> = OnceLock::new();
    let t = TRAINED.get_or_init(|| {
        let takes: Vec<_> = [(21, 0.0), (22, 1.0), (23, 0.0)]
            .iter()
            .map(|&(seed, sad)| synthetic_take(seed, 6.0, 24.0, START, sad).unwrap())
            .collect();
        let character = Character::new("synthetic_sam", 24.0);
        let mut config = TrainConfig::tiny();
        config.threads = 1;
        config.audio.ridge_share = SHARE;
        let bundle = train_on_cpu(&character, &takes, config).unwrap();
        let audio = synthetic_take(24, 4.0, 24.0, START, 0.0).unwrap().audio;
        Mutex::new((bundle, audio))
    });
    t.lock().unwrap_or_else(|e| e.into_inner())
}

/// Every channel's curve, sampled on every frame.
fn curves(bundle: &Bundle, audio: &[f32], settings: Settings) -> BTreeMap<String, Vec<f64>> {
    let model = Model::new(bundle, Device::Cpu).unwrap();
    let opts = InferOptions {
        start_frame: START,
        settings,
        keying: Keying::EveryFrame,
        ..InferOptions::default()
    };
    let frames = model.frames_for(audio.len());
    model
        .infer(audio, &opts)
        .unwrap()
        .into_iter()
        .map(|c| (c.name, curve::sample(&c.keys, START as f64, frames)))
        .collect()
}

fn without_ridge(bundle: &Bundle) -> Bundle {
    let mut b = bundle.clone();
    for p in &mut b.header.parts {
        p.ridge = None;
    }
    b
}

fn sad() -> Settings {
    Settings {
        emotion: Some(EmotionSpec::Constant(BTreeMap::from([(
            "sad".to_string(),
            1.0,
        )]))),
        ..Settings::default()
    }
}

fn largest_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn the_head_is_fit_and_its_weights_travel_in_the_bundle() {
    let guard = trained();
    let (bundle, audio) = &*guard;
    for p in bundle.header.parts.iter().filter(|p| p.has_audio_net) {
        let r = p
            .ridge
            .unwrap_or_else(|| panic!("part {} has no ridge blend", p.name));
        assert_eq!(r.share, SHARE, "{}", p.name);
        assert!(r.alpha > 0.0, "{}: penalty {}", p.name, r.alpha);
    }
    // Through bytes the blended curves come back to the last bit of their f32 weights.
    let back = Bundle::from_bytes(&bundle.to_bytes().unwrap()).unwrap();
    let (a, b) = (
        curves(bundle, audio, Settings::default()),
        curves(&back, audio, Settings::default()),
    );
    for (name, c) in &a {
        assert!(
            largest_gap(c, &b[name]) < 1e-9,
            "{name} changed through bytes"
        );
    }
    // The head's share moves the jaw, and what it moves it towards (ridge's own curve) follows
    // the syllables as the networks' curve does: its weights are fit, not the zeros it starts
    // from. The eyelid, which holds its emotion pose, stays exactly where it was.
    let plain = curves(&without_ridge(bundle), audio, Settings::default());
    let jaw = "jaw_ctrl.translateY";
    let moved = largest_gap(&a[jaw], &plain[jaw]);
    assert!(moved > 1e-3, "the ridge head moved the jaw by {moved}");
    let ridge: Vec<f64> = (a[jaw].iter().zip(&plain[jaw]))
        .map(|(b, p)| p + (b - p) / SHARE)
        .collect();
    let r = metrics::pearson(&ridge, &plain[jaw]);
    assert!(r > 0.5, "ridge's jaw correlates with the networks' by {r}");
    let upper = bundle.header.part("upper").unwrap();
    for f in &upper.fallback {
        assert!(largest_gap(&a[f], &plain[f]) < 1e-12, "{f} moved");
    }
}

#[test]
fn an_emotion_moves_the_blend_as_it_moved_the_networks_curve() {
    let guard = trained();
    let (bundle, audio) = &*guard;
    let plain = without_ridge(bundle);
    let delta = |b: &Bundle| -> BTreeMap<String, Vec<f64>> {
        let (n, s) = (
            curves(b, audio, Settings::default()),
            curves(b, audio, sad()),
        );
        n.into_iter()
            .map(|(name, c)| {
                let d = c.iter().zip(&s[&name]).map(|(x, y)| y - x).collect();
                (name, d)
            })
            .collect()
    };
    let (with, without) = (delta(bundle), delta(&plain));
    let mut largest = 0.0f64;
    for (name, d) in &with {
        largest = largest.max(d.iter().fold(0.0, |m, v| m.max(v.abs())));
        assert!(
            largest_gap(d, &without[name]) < 1e-5,
            "{name}: sad moved the blend otherwise than the networks' curve"
        );
    }
    assert!(largest > 1e-3, "sad moved no curve (largest {largest})");
}

#[test]
fn a_hostile_ridge_blend_is_refused() {
    let guard = trained();
    let (bundle, _) = &*guard;
    let refused = |edit: &dyn Fn(&mut Bundle)| {
        let mut b = bundle.clone();
        edit(&mut b);
        Bundle::from_bytes(&b.to_bytes().unwrap())
            .unwrap_err()
            .to_string()
    };
    let msg = refused(&|b| b.header.parts[0].ridge.as_mut().unwrap().share = 1.5);
    assert!(msg.contains("ridge share 1.5"), "{msg}");
    let msg = refused(&|b| b.header.config.audio.ridge_share = 0.0);
    assert!(msg.contains("no ridge head"), "{msg}");
    let msg = refused(&|b| b.header.parts[0].ridge.as_mut().unwrap().borrow = Some(1.5));
    assert!(msg.contains("ridge borrow 1.5"), "{msg}");
}
