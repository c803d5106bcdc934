//! Training on a tiny SYNTHETIC set: every network's loss falls, the AudioNets' held-out takes
//! score the parts and send the part the audio does not carry to its emotion pose, bundles
//! round-trip and a corrupt one is refused with a clear error, a retrain gives the same weights,
//! incremental training starts from its parent's weights.

use std::sync::OnceLock;

use audio2rig_core::character::Character;
use audio2rig_core::dataset::Take;
use audio2rig_core::nets::bundle::FitReport;
use audio2rig_core::nets::config::Schedule;
use audio2rig_core::nets::testing::synthetic_take;
use audio2rig_core::nets::{Bundle, Silent, TrainConfig, TrainInput, train};
use tch::Device;

fn takes() -> Vec<Take> {
    vec![
        synthetic_take(1, 12.0, 24.0, 1001, 0.0).unwrap(),
        synthetic_take(2, 12.0, 24.0, 1001, 1.0).unwrap(),
        synthetic_take(3, 12.0, 24.0, 1001, 0.0).unwrap(),
    ]
}

fn config() -> TrainConfig {
    let mut c = TrainConfig::tiny();
    c.threads = 1;
    // Twelve AudioNet epochs on 12-second takes: on seeds 1-8 the jaw's held-out correlation
    // stays within 0.88-0.91 and the eyelid's within +-0.11. With the tiny config's 6 epochs on
    // 6-second takes it spread over 0.22-0.86, so a CPU's rounding could fail the test.
    c.audio.schedule = Schedule::short(12);
    c
}

fn character() -> Character {
    Character::new("synthetic_sam", 24.0)
}

/// Training from scratch on `takes` with the tiny config (two AudioNets, holding out the last
/// take and the one before).
fn input<'a>(character: &'a Character, takes: &'a [Take]) -> TrainInput<'a> {
    TrainInput {
        character,
        takes,
        publish_sha256: vec!["0".repeat(64); takes.len()],
        validation: None,
        config: config(),
        parent: None,
        device: Device::Cpu,
    }
}

fn trained() -> &'static Bundle {
    static BUNDLE: OnceLock<Bundle> = OnceLock::new();
    BUNDLE.get_or_init(|| {
        let takes = takes();
        let character = character();
        train(&input(&character, &takes), &mut Silent).unwrap()
    })
}

fn train_loss_fell(r: &FitReport, what: &str) {
    assert!(r.epochs > 0, "{what}: no epochs ran");
    assert!(
        r.last_train_loss < r.first_train_loss,
        "{what}: training loss rose {} -> {}",
        r.first_train_loss,
        r.last_train_loss
    );
}

#[test]
fn training_lowers_every_networks_loss() {
    let b = trained();
    let h = &b.header;
    // The synthetic character's jaw/mouth, tongue and brow parts move; the head never does.
    let names: Vec<&str> = h.parts.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["mouth", "tongue", "upper"]);
    assert_eq!(h.training.parts.len(), 3);
    for t in &h.training.parts {
        train_loss_fell(t.cvae.as_ref().unwrap(), &format!("{} C-VAE", t.name));
        assert_eq!(t.members.len(), 2, "{}: one report per AudioNet", t.name);
        for (k, m) in t.members.iter().enumerate() {
            train_loss_fell(m, &format!("{} AudioNet {k}", t.name));
        }
        // The synthetic takes carry the animator's keys, so KeyNet trains (`keys.train` auto).
        train_loss_fell(t.keys.as_ref().unwrap(), &format!("{} KeyNet", t.name));
    }
    // The manifest names every take and which ones the AudioNets held out: the last two.
    assert_eq!(h.manifest.len(), 3);
    let held: Vec<bool> = h.manifest.iter().map(|m| m.validation).collect();
    assert_eq!(held, [false, true, true]);
    assert_eq!(h.version, 1);
    assert!(h.parent.is_none());
    assert!(h.id.starts_with("synthetic_sam-"));
}

#[test]
fn held_out_takes_decide_which_channels_follow_the_audio() {
    let h = &trained().header;
    let part = |name: &str| h.part(name).unwrap();
    // The jaw follows the synthetic syllables: on takes its AudioNet never heard it correlates
    // with the truth, and keeps following the audio. (Its skill is not asserted: on so little
    // data it is near zero, either side, depending on the seed.)
    let mouth = part("mouth");
    let jaw = mouth
        .channels
        .iter()
        .position(|c| c == "jaw_ctrl.translateY")
        .unwrap();
    assert!(
        mouth.metrics.channel_corr[jaw].is_some_and(|r| r > 0.7),
        "{:?} {:?}",
        mouth.metrics.channel_skill,
        mouth.metrics.channel_corr
    );
    assert!(!mouth.fallback.contains(&mouth.channels[jaw]));
    // The brow rises with the emphasised syllables and follows the audio; the eyelid drifts on
    // a sine of random phase that the audio does not carry: it holds the emotion pose instead
    // (the neutral pose, and lower when sad, as the data has it).
    let upper = part("upper");
    assert_eq!(upper.fallback, ["eye_ctrl.lid"], "{:?}", upper.metrics);
    let lid = upper
        .channels
        .iter()
        .position(|c| c == "eye_ctrl.lid")
        .unwrap();
    let poses = upper.poses.as_ref().unwrap();
    let sad = h
        .character
        .emotions
        .iter()
        .position(|e| e == "sad")
        .unwrap();
    assert!(
        poses.emotions[sad][lid] < poses.neutral[lid] - 0.1,
        "sad {:?} neutral {:?}",
        poses.emotions[sad],
        poses.neutral
    );
    // Each channel that follows the audio correlates above both the fixed bar and what chance
    // alone reaches on these short takes (`audio.fallback_z` standard errors); the lid does not.
    for p in &h.parts {
        let m = &p.metrics;
        for (ch, name) in p.channels.iter().enumerate() {
            let (r, chance) = (m.channel_corr[ch], m.channel_corr_chance[ch]);
            let Some(r) = r else { continue };
            let chance = chance.unwrap();
            assert!(chance > 0.0 && chance < 1.0, "{name}: {chance}");
            let bar = chance.max(config().audio.fallback_corr);
            assert_eq!(p.fallback.contains(name), r <= bar, "{name}: {r} {chance}");
        }
    }
    // The metrics come from the held-out takes.
    assert!(mouth.metrics.validation_take.contains("sh003"));
    assert!(mouth.metrics.keys.unwrap().skill.is_finite());
}

#[test]
fn bundle_round_trips_and_corruption_is_refused() {
    let b = trained();
    let bytes = b.to_bytes().unwrap();
    let back = Bundle::from_bytes(&bytes).unwrap();
    assert_eq!(&back, b);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.a2r");
    b.save(&path).unwrap();
    assert_eq!(&Bundle::load(&path).unwrap(), b);

    // One flipped byte in the weights: the checksum refuses it, naming the file.
    let mut bad = bytes.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x40;
    std::fs::write(&path, &bad).unwrap();
    let msg = Bundle::load(&path).unwrap_err().to_string();
    assert!(msg.contains("model.a2r") && msg.contains("sha256"), "{msg}");
    // Truncated, and not a bundle at all.
    let msg = Bundle::from_bytes(&bytes[..bytes.len() - 100])
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("corrupt") || msg.contains("truncated"),
        "{msg}"
    );
    let msg = Bundle::from_bytes(b"{\"format\": \"audio2rig-keys\"}")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("not an audio2rig model bundle"), "{msg}");
    assert!(Bundle::from_bytes(&[]).is_err());

    // A hostile header with a valid checksum (to_bytes recomputes the sha256): every size it
    // declares is bounded before a tensor is built from it.
    let hostile = |edit: &dyn Fn(&mut Bundle)| {
        let mut h = b.clone();
        edit(&mut h);
        let bytes = h.to_bytes().unwrap();
        Bundle::from_bytes(&bytes).unwrap_err().to_string()
    };
    let msg = hostile(&|h| h.header.fps = 1e6);
    assert!(
        msg.contains("header fps is 1000000") && msg.contains("1-240"),
        "{msg}"
    );
    let msg = hostile(&|h| h.header.config.cvae.hidden = 1 << 40);
    assert!(msg.contains("config.cvae.hidden"), "{msg}");
    let msg = hostile(&|h| h.header.features.bands = 1 << 30);
    assert!(msg.contains("features.bands"), "{msg}");
    let msg = hostile(&|h| h.header.character.parts[0].smooth = 1e12);
    assert!(msg.contains("smooth"), "{msg}");
    let msg = hostile(&|h| h.header.parts[0].mean.pop().map(drop).unwrap_or(()));
    assert!(msg.contains("means"), "{msg}");
    let msg = hostile(&|h| h.header.parts[0].calibration = vec![[0.0, 1.0]; 99]);
    assert!(msg.contains("calibration"), "{msg}");
}

#[test]
fn the_same_shots_seed_and_thread_count_train_the_same_model() {
    // A retrain of unchanged shots must give the animators the same keys. The AudioNets and
    // KeyNet train side by side on two threads, each from its own generators, so the weights
    // must not depend on which ran first. (They may on the thread count: libtorch splits its
    // sums by it, and KeyNet's last digits move between 1 and 2 threads.)
    let takes = takes();
    let character = character();
    let mut on_threads = input(&character, &takes);
    on_threads.config.threads = 2;
    let [a, b] = [(); 2].map(|_| train(&on_threads, &mut Silent).unwrap());
    assert_eq!(a.blobs.len(), b.blobs.len());
    for (i, (x, y)) in a.blobs.iter().zip(&b.blobs).enumerate() {
        assert!(x == y, "weights stream {i} differs between two trainings");
    }
    assert_eq!(a.header.parts, b.header.parts);
}

#[test]
fn incremental_training_starts_from_the_parents_weights() {
    let parent = trained();
    let takes = takes();
    let character = character();
    let run = |fraction: f64| {
        let mut c = config();
        c.incremental_fraction = fraction;
        train(
            &TrainInput {
                character: &character,
                takes: &takes,
                publish_sha256: vec!["0".repeat(64); takes.len()],
                validation: None,
                config: c,
                parent: Some(parent),
                device: Device::Cpu,
            },
            &mut Silent,
        )
        .unwrap()
    };
    // No epochs: the child is the parent's weights exactly.
    let child = run(0.0);
    assert_eq!(child.header.version, 2);
    let p = child.header.parent.as_ref().unwrap();
    assert_eq!((p.id.as_str(), p.version), (parent.header.id.as_str(), 1));
    for i in 0..parent.header.parts.len() {
        let a = parent.part_nets(i, Device::Cpu).unwrap();
        let b = child.part_nets(i, Device::Cpu).unwrap();
        for (va, vb) in [
            (&a.cvae_vs, &b.cvae_vs),
            (&a.audio_vs, &b.audio_vs),
            (&a.keys_vs, &b.keys_vs),
        ] {
            let (va, vb) = (va.variables(), vb.variables());
            assert_eq!(va.len(), vb.len());
            for (name, t) in &va {
                assert!(t.equal(&vb[name]), "{name} differs from the parent's");
            }
        }
    }
    // A short schedule: half the parent's epochs, every network.
    let child = run(0.5);
    for (pt, ct) in parent
        .header
        .training
        .parts
        .iter()
        .zip(&child.header.training.parts)
    {
        assert!(ct.from_parent);
        let (pc, cc) = (pt.cvae.as_ref().unwrap(), ct.cvae.as_ref().unwrap());
        assert_eq!(cc.epochs, pc.epochs.div_ceil(2), "{}", pt.name);
        assert_eq!(ct.members.len(), pt.members.len());
    }
}

/// A progress that asks to stop after a number of epochs (the daemon's shutdown).
struct StopAfter(usize);

impl audio2rig_core::nets::Progress for StopAfter {
    fn epoch(&mut self, _: &str, _: audio2rig_core::nets::Net, _: usize, _: f64) {
        self.0 = self.0.saturating_sub(1);
    }
    fn stop(&mut self) -> bool {
        self.0 == 0
    }
}

#[test]
fn training_stops_when_its_progress_asks() {
    let takes = takes();
    let character = character();
    let err = train(&input(&character, &takes), &mut StopAfter(2)).unwrap_err();
    assert!(
        matches!(&err, audio2rig_core::Error::Stopped(at) if at.contains("epoch 3")),
        "{err}"
    );
}

#[test]
fn a_lone_take_is_cut_so_that_each_audionet_holds_a_piece_out() {
    // 12 s at 24 fps: 288 frames, cut into two pieces of 144 (tiny chunks are 48 frames).
    let takes = [synthetic_take(1, 12.0, 24.0, 1001, 0.0).unwrap()];
    let character = character();
    let bundle = train(&input(&character, &takes), &mut Silent).unwrap();
    let h = &bundle.header;
    // The manifest names the publish, not its pieces.
    assert_eq!(h.manifest.len(), 1);
    assert_eq!(h.manifest[0].name, takes[0].name);
    assert_eq!(h.manifest[0].frames, 288);
    assert!(h.manifest[0].validation);
    let mouth = h.part("mouth").unwrap();
    assert!(
        mouth.metrics.validation_take.contains(" [1/2]")
            && mouth.metrics.validation_take.contains(" [2/2]"),
        "{}",
        mouth.metrics.validation_take
    );
    assert!(
        mouth
            .metrics
            .keys
            .as_ref()
            .is_some_and(|k| k.skill.is_finite())
    );
    // Too short for two pieces: refused, with the length it needs.
    let short = [synthetic_take(2, 3.0, 24.0, 1001, 0.0).unwrap()];
    let e = train(&input(&character, &short), &mut Silent).unwrap_err();
    assert!(e.to_string().contains("at least 96 frames"), "{e}");
}
