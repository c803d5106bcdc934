//! A bounded mutation fuzzer over every reader of outside input: WAV, NPY, Live Link CSV, Maya
//! `.anim`, the JSON formats (anim, publish, keys, settings), the character config and the model
//! bundle (its header). Each reader starts from valid inputs made by our own writers and gets
//! mutated copies (bit flips, interesting bytes, cut, repeated and spliced ranges, and numbers
//! in the text swapped for extreme ones: 1e12, 1e308, -1, 4294967296, NaN). A reader must answer
//! with Ok or an error: a panic is a crash, saved under `target/fuzz-crashes/` and counted; a
//! huge allocation aborts the process, which `scripts/fuzz.sh` runs under a memory limit and
//! reports. It is not part of the test run.
//!
//! `bash scripts/fuzz.sh [N] [--seed S] [--only READER]` (or `cargo bench -p audio2rig-core --bench fuzz -- --seconds N`)
//! (N seconds per reader, 20 by default); prints executions, accepted inputs and crashes per
//! reader.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use audio2rig_core::character::Character;
use audio2rig_core::formats::keys::{AudioRef, KeyChannel, KeyFile, ModelRef};
use audio2rig_core::formats::{anim, keys, livelink, maya_anim, npy, publish, settings};
use audio2rig_core::nets::{Bundle, Silent, TrainConfig, TrainInput, testing::synthetic_take};

/// xorshift64*: enough randomness for mutations, reproducible from the seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

const NUMBERS: &[&str] = &[
    "1e12",
    "1e308",
    "-1",
    "0",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "1e-320",
    "NaN",
    "1e6",
    "240.0001",
    "-0",
    "18446744073709551616",
    "3.5",
];
const BYTES: &[u8] = &[
    0, 0xff, 0x7f, 0x80, b'9', b'-', b'e', b'"', b'{', b'[', b',', b'\n',
];

fn mutate(rng: &mut Rng, seed: &[u8], text: bool) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        if v.is_empty() {
            v.push(BYTES[rng.below(BYTES.len())]);
            continue;
        }
        let at = rng.below(v.len());
        match rng.below(if text { 7 } else { 6 }) {
            0 => v[at] ^= 1 << rng.below(8),
            1 => v[at] = BYTES[rng.below(BYTES.len())],
            2 => {
                let end = (at + 1 + rng.below(64)).min(v.len());
                v.drain(at..end);
            }
            3 => {
                let end = (at + 1 + rng.below(64)).min(v.len());
                let chunk = v[at..end].to_vec();
                let to = rng.below(v.len());
                v.splice(to..to, chunk);
            }
            4 => v.truncate(at),
            5 => {
                // Little-endian integers in binary headers: a huge or zero value.
                let word: [u8; 4] = match rng.below(3) {
                    0 => [0xff; 4],
                    1 => [0; 4],
                    _ => (rng.next() as u32).to_le_bytes(),
                };
                for (i, b) in word.iter().enumerate() {
                    if at + i < v.len() {
                        v[at + i] = *b;
                    }
                }
            }
            _ => {
                // A number in the text becomes an extreme one.
                let digits: Vec<usize> = (0..v.len()).filter(|&i| v[i].is_ascii_digit()).collect();
                if digits.is_empty() {
                    continue;
                }
                let start = digits[rng.below(digits.len())];
                let mut end = start;
                while end < v.len() && (v[end].is_ascii_digit() || b".eE-+".contains(&v[end])) {
                    end += 1;
                }
                let with = NUMBERS[rng.below(NUMBERS.len())].as_bytes().to_vec();
                v.splice(start..end, with);
            }
        }
    }
    v
}

type Reader = Box<dyn Fn(&[u8]) -> bool>;

struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    text: bool,
    read: Reader,
}

fn key_file() -> KeyFile {
    use audio2rig_core::curve::Key;
    KeyFile {
        fps: 24.0,
        start_frame: 1001,
        end_frame: 1096,
        character: "sam".into(),
        model: ModelRef {
            id: "sam-1".into(),
            version: 1,
        },
        audio: AudioRef {
            sha256: "a".repeat(64),
        },
        settings: settings::from_str(SETTINGS, "s.json").unwrap(),
        channels: vec![KeyChannel {
            name: "jaw.ty".into(),
            part: "mouth".into(),
            keys: vec![
                Key::smooth(1001.0, 0.0, 0.1),
                Key::smooth(1040.0, 0.5, -0.2),
                Key::smooth(1096.0, 0.1, 0.0),
            ],
        }],
        units: None,
        curve_types: Default::default(),
        emotions: Vec::new(),
        result_version: None,
        notes: Vec::new(),
    }
}

const SETTINGS: &str = r#"{"format": "audio2rig-settings", "version": 1, "character": "sam",
 "emotion": [{"frame": 0, "weights": {"happy": 1}}, {"frame": 48, "weights": {"sad": 0.5}}],
 "filters": {"value": {"gain": 1.2, "min": -1, "max": 1, "threshold": 0.01}, "rate": 2,
 "tangent": "clamped"}, "smooth": {"mouth": 2.5}, "key_density": 0.8, "stepped": 3}"#;

fn npy_bytes() -> Vec<u8> {
    let header = "{'descr': '<f4', 'fortran_order': False, 'shape': (4, 3), }";
    let mut h = header.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend_from_slice(&(h.len() as u16).to_le_bytes());
    v.extend_from_slice(h.as_bytes());
    for i in 0..12 {
        v.extend_from_slice(&(i as f32 * 0.25).to_le_bytes());
    }
    v
}

fn targets() -> Vec<Target> {
    let dir = tempfile::tempdir().unwrap();
    let wav_path = dir.path().join("seed.wav");
    let take = synthetic_take(1, 2.0, 24.0, 1001, 0.0).unwrap();
    audio2rig_core::audio::write_wav(&wav_path, &take.audio, 16_000).unwrap();
    let wav = std::fs::read(&wav_path).unwrap();
    let a = audio2rig_core::synthetic::shot(3, 2.0, 24.0, 1001, 0.0).anim();
    let anim_bytes = anim::to_vec(&a).unwrap();
    let keys_bytes = keys::to_vec(&key_file()).unwrap();
    let maya = maya_anim::to_string(
        &maya_anim::MayaAnim::from_key_file(&key_file(), &maya_anim::WriteOptions::default())
            .unwrap(),
    )
    .unwrap();
    let publish_bytes = br#"{"format": "audio2rig-publish", "version": 1, "character": "sam",
 "seq": "sq010", "shot": "sh020", "publish_version": 3, "anim": "anim.json",
 "audio": "audio.wav", "audio_start_frame": 1001, "emotion": {"happy": 1},
 "files": {"anim.json": "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"},
 "published_at": "2026-12-12T10:00:00Z"}"#
        .to_vec();
    let livelink = "Timecode,BlendshapeCount,EyeBlinkLeft,JawOpen,HeadYaw\n\
        10:00:00:00.000,3,0.1,0.2,0.0\n10:00:00:01.001,3,0.2,0.4,0.01\n\
        10:00:00:02.003,3,0.3,0.5,0.02\n10:00:00:04.004,3,0.1,0.1,0.0\n"
        .as_bytes()
        .to_vec();
    let character = b"name = \"sam\"\nfps = 24.0\nemotions = [\"neutral\", \"happy\"]\n\
        [[part]]\nname = \"mouth\"\npatterns = [\"*jaw*\"]\nsmooth = 1.5\n"
        .to_vec();
    // A bundle of the tiny networks, trained on two synthetic takes (a few seconds).
    let mut config = TrainConfig::tiny();
    config.threads = 1;
    for s in [
        &mut config.cvae.schedule,
        &mut config.audio.schedule,
        &mut config.keys.schedule,
    ] {
        s.epochs = 1;
    }
    let takes = vec![
        synthetic_take(1, 3.0, 24.0, 1001, 0.0).unwrap(),
        synthetic_take(2, 3.0, 24.0, 1001, 0.0).unwrap(),
    ];
    let who = Character::new("sam", 24.0);
    let bundle = audio2rig_core::nets::train(
        &TrainInput {
            character: &who,
            takes: &takes,
            publish_sha256: vec!["0".repeat(64); 2],
            validation: None,
            config,
            parent: None,
            device: tch::Device::Cpu,
        },
        &mut Silent,
    )
    .unwrap();
    let bundle_bytes = bundle.to_bytes().unwrap();
    let name = Path::new("fuzz");
    let ok = |r: bool| r;
    vec![
        Target {
            name: "wav",
            seeds: vec![wav],
            text: false,
            read: Box::new(move |b| {
                ok(audio2rig_core::audio::decode_wav_bytes_within(b, name, 600.0).is_ok())
            }),
        },
        Target {
            name: "npy",
            seeds: vec![npy_bytes()],
            text: false,
            read: Box::new(move |b| {
                npy::from_slice(b, name).is_ok_and(|n| n.into_matrix(name).is_ok())
            }),
        },
        Target {
            name: "livelink_csv",
            seeds: vec![livelink],
            text: true,
            read: Box::new(move |b| {
                livelink::from_str(&String::from_utf8_lossy(b), name, 60.0).is_ok()
            }),
        },
        Target {
            name: "maya_anim",
            seeds: vec![maya.into_bytes()],
            text: true,
            read: Box::new(move |b| maya_anim::from_str(&String::from_utf8_lossy(b), name).is_ok()),
        },
        Target {
            name: "anim_json",
            seeds: vec![anim_bytes],
            text: true,
            read: Box::new(move |b| anim::from_slice(b, name).is_ok()),
        },
        Target {
            name: "publish_json",
            seeds: vec![publish_bytes],
            text: true,
            read: Box::new(move |b| publish::from_slice(b, name).is_ok()),
        },
        Target {
            name: "keys_json",
            seeds: vec![keys_bytes],
            text: true,
            // What `keys sample` does with a key file it accepted: every frame of its range.
            read: Box::new(move |b| match keys::from_slice(b, name) {
                Ok(k) => {
                    let n = (k.end_frame - k.start_frame + 1) as usize;
                    for c in &k.channels {
                        std::hint::black_box(audio2rig_core::curve::sample(
                            &c.keys,
                            k.start_frame as f64,
                            n,
                        ));
                    }
                    true
                }
                Err(_) => false,
            }),
        },
        Target {
            name: "settings_json",
            seeds: vec![SETTINGS.as_bytes().to_vec()],
            text: true,
            // And what inference does with accepted settings: smoothing by each sigma.
            read: Box::new(move |b| match settings::from_slice(b, name) {
                Ok(s) => {
                    let curve: Vec<f64> = (0..500).map(|i| (i as f64 * 0.1).sin()).collect();
                    for &sigma in s.smooth.values() {
                        std::hint::black_box(audio2rig_core::controls::gaussian_smooth(
                            &curve, sigma,
                        ));
                    }
                    if let Some(e) = &s.emotion {
                        std::hint::black_box(audio2rig_core::controls::emotion_conditions(
                            Some(e),
                            &["happy".into(), "sad".into()],
                            0,
                            500,
                        ))
                        .ok();
                    }
                    true
                }
                Err(_) => false,
            }),
        },
        Target {
            name: "character_toml",
            seeds: vec![character],
            text: true,
            read: Box::new(move |b| {
                Character::from_toml(&String::from_utf8_lossy(b), name).is_ok()
            }),
        },
        Target {
            name: "bundle",
            seeds: vec![bundle_bytes],
            text: false,
            // A mutated header behind a recomputed checksum: the header's bounds must hold.
            read: Box::new(move |b| {
                let mut bytes = b.to_vec();
                if bytes.len() > 32 {
                    use sha2::Digest;
                    let n = bytes.len() - 32;
                    let digest = sha2::Sha256::digest(&bytes[..n]);
                    bytes[n..].copy_from_slice(&digest);
                }
                Bundle::from_bytes(&bytes).is_ok()
            }),
        },
    ]
}

/// Mutates only the header of a bundle (its weights are opaque blobs libtorch checks).
fn header_span(seed: &[u8]) -> usize {
    let len = u64::from_le_bytes(seed[12..20].try_into().unwrap()) as usize;
    20 + len
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let seconds: f64 = arg("--seconds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let seed: u64 = arg("--seed").and_then(|s| s.parse().ok()).unwrap_or(0x5eed);
    let only = arg("--only");
    let crashes_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fuzz-crashes");
    // Panics are counted, not printed one by one.
    std::panic::set_hook(Box::new(|_| {}));
    println!("reader           executions   accepted   crashes   (seconds each: {seconds})");
    let mut total_crashes = 0;
    for target in targets() {
        if only.as_deref().is_some_and(|o| o != target.name) {
            continue;
        }
        let mut rng = Rng(seed ^ (target.name.len() as u64) << 32 | 1);
        let deadline = Instant::now() + Duration::from_secs_f64(seconds);
        let (mut execs, mut accepted, mut crashes) = (0u64, 0u64, 0u64);
        let mut corpus = target.seeds.clone();
        while Instant::now() < deadline {
            let base = &corpus[rng.below(corpus.len())];
            let input = if target.name == "bundle" {
                let span = header_span(&target.seeds[0]).min(base.len());
                let mut head = mutate(&mut rng, &base[..span], true);
                head.extend_from_slice(&base[span..]);
                head
            } else {
                mutate(&mut rng, base, target.text)
            };
            execs += 1;
            match catch_unwind(AssertUnwindSafe(|| (target.read)(&input))) {
                Ok(true) => {
                    accepted += 1;
                    // Accepted inputs seed further mutations (a small, bounded corpus).
                    if corpus.len() < 256 && input.len() < 1 << 20 {
                        corpus.push(input);
                    }
                }
                Ok(false) => {}
                Err(_) => {
                    crashes += 1;
                    let _ = std::fs::create_dir_all(&crashes_dir);
                    let _ = std::fs::write(
                        crashes_dir.join(format!("{}-{crashes}.bin", target.name)),
                        &input,
                    );
                }
            }
        }
        total_crashes += crashes;
        println!(
            "{:<16} {execs:>10}   {accepted:>8}   {crashes:>7}",
            target.name
        );
    }
    if total_crashes > 0 {
        println!("crashing inputs saved in {}", crashes_dir.display());
        std::process::exit(1);
    }
}
