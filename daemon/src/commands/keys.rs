//! `audio2rig keys ...`: key files for tools outside Rust. `anim` exports a key file as a Maya
//! `.anim` (what the daemon writes beside each result); `sample` prints the Hermite curves'
//! value at every frame as JSON, the reference the Maya hooks' tests compare a DCC's own curve
//! evaluation against.

use std::collections::BTreeMap;
use std::path::PathBuf;

use audio2rig_core::curve;
use audio2rig_core::formats::{keys, maya_anim};
use serde::Serialize;

#[derive(Debug, clap::Args)]
pub struct KeysArgs {
    #[command(subcommand)]
    command: KeysCommand,
}

#[derive(Debug, clap::Subcommand)]
enum KeysCommand {
    /// Export a key file as a Maya .anim (animImportExport), every tangent fixed, in the key
    /// file's units and curve types.
    Anim {
        /// The key file (audio2rig-keys).
        file: PathBuf,
        /// The .anim to write [default: beside the key file, `<name>.anim`].
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Also write `<name>.mel` beside the .anim: selects its nodes in its row order (set the
        /// namespace at its top), which File > Import pastes the rows onto.
        #[arg(long)]
        mel: bool,
    },
    /// Print the curves' value at every frame from start_frame to end_frame as JSON.
    Sample {
        /// The key file (audio2rig-keys).
        file: PathBuf,
    },
}

/// The curves of a key file at every frame: `channels[name][i]` is at `start_frame + i`.
#[derive(Debug, Serialize)]
pub struct Samples {
    pub fps: f64,
    pub start_frame: i64,
    pub end_frame: i64,
    pub channels: BTreeMap<String, Vec<f64>>,
}

pub fn run(args: KeysArgs) -> anyhow::Result<()> {
    match args.command {
        KeysCommand::Anim { file, out, mel } => {
            let out = out.unwrap_or_else(|| crate::show::layout::maya_anim_path_beside(&file));
            let anim =
                maya_anim::MayaAnim::from_key_file(&keys::read(&file)?, &Default::default())?;
            if mel {
                let path = maya_anim::write_with_selection_mel(&out, &anim)?;
                println!("wrote {}", out.display());
                println!("wrote {}", path.display());
            } else {
                maya_anim::write(&out, &anim)?;
                println!("wrote {}", out.display());
            }
        }
        KeysCommand::Sample { file } => {
            println!("{}", serde_json::to_string(&sample(&keys::read(&file)?))?);
        }
    }
    Ok(())
}

pub fn sample(file: &keys::KeyFile) -> Samples {
    let count = usize::try_from(file.end_frame - file.start_frame + 1).unwrap_or(0);
    Samples {
        fps: file.fps,
        start_frame: file.start_frame,
        end_frame: file.end_frame,
        channels: file
            .channels
            .iter()
            .map(|c| {
                (
                    c.name.clone(),
                    curve::sample(&c.keys, file.start_frame as f64, count),
                )
            })
            .collect(),
    }
}

/// The fixtures each side writes for the other to read: `maya-hooks/tests/fixtures/rust/` is
/// written here (and checked to be current), `maya-hooks/tests/fixtures/python/` by the hooks'
/// pytest suite and read here. `AUDIO2RIG_BLESS=1` rewrites ours after a deliberate change.
#[cfg(test)]
mod fixtures {
    use super::*;
    use audio2rig_core::audio::{load_wav, write_wav};
    use audio2rig_core::formats::anim;
    use audio2rig_core::formats::keys::{AudioRef, KeyChannel, KeyFile, ModelRef};
    use audio2rig_core::formats::publish::{self, Publish};
    use audio2rig_core::formats::settings::{self, EmotionSpec, Settings};
    use audio2rig_core::formats::{self as formats_mod};
    use audio2rig_core::synthetic::{self, SAMPLE_RATE};
    use std::path::Path;

    fn dir(side: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../maya-hooks/tests/fixtures")
            .join(side)
    }

    fn part(name: &str) -> &'static str {
        if name.contains("brow") || name.contains("head") {
            "upper"
        } else if name.contains("tongue") {
            "tongue"
        } else {
            "mouth"
        }
    }

    /// Writes the Rust side's fixture into `out`: a synthetic shot's anim.json, audio.wav and
    /// publish.json, a key file of its keys with the .anim export and the per-frame samples.
    fn write_rust_fixture(out: &Path) {
        std::fs::create_dir_all(out).unwrap();
        let shot = synthetic::shot(7, 2.0, 24.0, 1001, 0.25);
        let anim = shot.anim();
        anim::write(&out.join("anim.json"), &anim).unwrap();
        write_wav(&out.join("audio.wav"), &shot.audio, SAMPLE_RATE).unwrap();
        let sha = |f: &str| formats_mod::sha256_file(&out.join(f)).unwrap();
        let p = Publish {
            character: synthetic_character(),
            seq: "sq010".into(),
            shot: "sh010".into(),
            publish_version: 1,
            anim: "anim.json".into(),
            audio: Some("audio.wav".into()),
            audio_start_frame: shot.start_frame as f64,
            emotion: shot.emotion.clone(),
            manner: None,
            files: [
                ("anim.json", sha("anim.json")),
                ("audio.wav", sha("audio.wav")),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
            published_at: "2026-01-02T03:04:05Z".into(),
        };
        publish::write(&out.join("publish.json"), &p).unwrap();
        let mut key_file = KeyFile {
            fps: anim.fps,
            start_frame: anim.start_frame,
            end_frame: anim.end_frame,
            character: synthetic_character(),
            model: ModelRef {
                id: "fixture".into(),
                version: 1,
            },
            audio: AudioRef {
                sha256: sha("audio.wav"),
            },
            settings: Settings {
                emotion: Some(EmotionSpec::Constant(shot.emotion.clone())),
                key_density: Some(1.0),
                ..Settings::default()
            },
            channels: shot
                .channels
                .iter()
                .map(|(name, keys, _)| KeyChannel {
                    name: name.clone(),
                    part: part(name).into(),
                    keys: keys.clone(),
                })
                .collect(),
            units: None,
            curve_types: Default::default(),
            emotions: audio2rig_core::character::DEFAULT_EMOTIONS
                .iter()
                .map(|e| e.to_string())
                .collect(),
            result_version: Some(1),
            notes: vec!["synthetic fixture: no model made these keys".into()],
        };
        key_file.describe_from(&anim);
        keys::write(&out.join("keys.json"), &key_file).unwrap();
        maya_anim::write_keys(&out.join("keys.anim"), &key_file).unwrap();
        let samples = serde_json::to_string_pretty(&sample(&key_file)).unwrap() + "\n";
        std::fs::write(out.join("keys.samples.json"), samples).unwrap();
    }

    fn synthetic_character() -> String {
        crate::commands::demo::CHARACTER.to_string()
    }

    const FILES: [&str; 6] = [
        "anim.json",
        "audio.wav",
        "publish.json",
        "keys.json",
        "keys.anim",
        "keys.samples.json",
    ];

    #[test]
    fn the_rust_fixture_for_the_hooks_is_current() {
        let committed = dir("rust");
        if std::env::var_os("AUDIO2RIG_BLESS").is_some() {
            write_rust_fixture(&committed);
            return;
        }
        let fresh = tempfile::tempdir().unwrap();
        write_rust_fixture(fresh.path());
        for f in FILES {
            let want = std::fs::read(fresh.path().join(f)).unwrap();
            let have = std::fs::read(committed.join(f)).unwrap_or_default();
            assert!(
                want == have,
                "{} differs from what the Rust writers produce now; if the change is deliberate, \
                 rerun with AUDIO2RIG_BLESS=1 and rerun the hooks' pytest",
                committed.join(f).display()
            );
        }
    }

    #[test]
    fn reads_the_python_fixture() {
        let d = dir("python");
        // A publish version written by the hooks: hashes, audio range and content.
        let p = publish::read(&d.join("publish.json")).unwrap();
        p.verify_files(&d).unwrap();
        assert_eq!(
            (p.character.as_str(), p.seq.as_str(), p.shot.as_str()),
            ("blender_bob", "sq020", "sh030")
        );
        assert_eq!(p.emotion.get("happy"), Some(&0.8));
        assert_eq!(p.manner.as_deref(), Some("funnel"));
        let a = anim::read(&d.join(&p.anim)).unwrap();
        let wav = load_wav(&d.join(p.audio.as_deref().unwrap())).unwrap();
        publish::check_audio_range(&a, p.audio_start_frame, wav.duration_seconds(), &d).unwrap();
        assert_eq!((a.fps, a.start_frame, a.end_frame), (25.0, 101, 150));
        let jaw = a.channel("jaw_ctrl.translateY").unwrap();
        assert_eq!(jaw.samples.len(), 50);
        assert!(!jaw.keys.is_empty());
        // The keys' Hermite matches the samples the hook took from its scene.
        for (i, s) in jaw.samples.iter().enumerate() {
            let v = curve::evaluate(&jaw.keys, a.start_frame as f64 + i as f64);
            assert!((v - s).abs() < 1e-9, "frame {i}: {v} vs {s}");
        }
        assert!(a.channel("FgBlendShape.mouth_funnel_dl").is_some());
        // A key file and a settings sidecar written by the hooks.
        let k = keys::read(&d.join("keys.json")).unwrap();
        assert_eq!(k.channels.len(), 2);
        assert_eq!(k.channels[0].keys[1].out_slope, -0.0375);
        // The optional fields, as the hooks write them.
        use audio2rig_core::formats::units::CurveType;
        assert_eq!(k.units.as_ref().map(|u| u.linear.as_str()), Some("m"));
        assert_eq!(k.curve_type("jaw_ctrl.translateY"), CurveType::Linear);
        assert_eq!((k.emotions.len(), k.result_version), (2, Some(3)));
        assert_eq!(a.units, k.units);
        assert_eq!(
            a.curve_type("FgBlendShape.mouth_funnel_dl"),
            CurveType::Unitless
        );
        let s = settings::read(&d.join("settings.json")).unwrap();
        assert_eq!(s.key_density, Some(0.5));
        assert_eq!(s.start_frame, Some(1001));
        assert!(matches!(s.emotion, Some(EmotionSpec::Keys(ref ks)) if ks.len() == 2));
    }
}
