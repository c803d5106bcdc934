//! `audio2rig publish`: the Maya hook's export for files without Maya. A Maya `.anim`
//! (animImportExport) or an `anim.json`, plus the shot's WAV, become a publish version: the
//! curves' keys (tangents turned into slopes per frame), their value at every frame of the shot,
//! the audio and its start frame, and the animator's emotion label; files first, `publish.json`
//! with their sha256 last (`layout::write_publish`).

use std::path::{Path, PathBuf};

use anyhow::bail;
use audio2rig_core::audio::load_wav;
use audio2rig_core::curve;
use audio2rig_core::formats::anim::{self, Anim, AnimChannel};
use audio2rig_core::formats::{maya_anim, publish, settings};

use crate::show::layout::{Layout, PublishRequest, write_publish};

#[derive(Debug, clap::Args)]
pub struct PublishArgs {
    /// The animation: a Maya `.anim` file (File > Export Selection, animExport) or an anim.json.
    pub anim: PathBuf,
    /// The show root the publish folder goes under.
    #[arg(long)]
    pub root: PathBuf,
    #[arg(long)]
    pub seq: String,
    #[arg(long)]
    pub shot: String,
    #[arg(long)]
    pub character: String,
    /// The shot's dialogue (copied in as audio.wav).
    #[arg(long, required_unless_present = "no_audio")]
    pub audio: Option<PathBuf>,
    /// Publish without audio ("audio": null): trains the emotion model, not the audio network.
    #[arg(long, conflicts_with = "audio")]
    pub no_audio: bool,
    /// The frame at which the WAV's first sample plays [default: the first frame].
    #[arg(long)]
    pub audio_start_frame: Option<f64>,
    /// The animator's emotion label, `name=weight` (repeat for a mix; `happy` means happy=1;
    /// grammar: docs/character.md, "Emotions").
    #[arg(long = "emotion", value_name = "NAME[=WEIGHT]")]
    pub emotion: Vec<String>,
    /// How the shot was animated, where the character's animators differ (a cast by manner
    /// learns each manner as a member; docs/character.md, "Manners").
    #[arg(long)]
    pub manner: Option<String>,
    /// The shot's first frame [default: the .anim's startTime, else its first key].
    #[arg(long)]
    pub start_frame: Option<i64>,
    /// The shot's last frame [default: the .anim's endTime, else its last key].
    #[arg(long)]
    pub end_frame: Option<i64>,
    /// The version to write [default: the next free one]; an existing version is refused.
    #[arg(long)]
    pub version: Option<u32>,
}

/// Runs `audio2rig publish`; prints the version folder.
pub fn run(args: PublishArgs) -> anyhow::Result<()> {
    let dir = publish_anim(&args)?;
    println!("published {}", dir.display());
    Ok(())
}

/// Publishes as [`run`] does and returns the version folder.
pub fn publish_anim(args: &PublishArgs) -> anyhow::Result<PathBuf> {
    let emotion =
        settings::parse_emotion_weights(args.emotion.iter().map(String::as_str), "--emotion")?;
    let anim = load_anim(&args.anim, args.start_frame, args.end_frame)?;
    let audio_start_frame = args.audio_start_frame.unwrap_or(anim.start_frame as f64);
    if let Some(wav) = &args.audio {
        // Decoded in full, not just its header: a WAV that training could not read is refused now.
        let audio = load_wav(wav)?;
        publish::check_audio_range(&anim, audio_start_frame, audio.duration_seconds(), wav)?;
    }
    let layout = Layout::new(&args.root);
    let dir = write_publish(
        &layout,
        &PublishRequest {
            seq: &args.seq,
            shot: &args.shot,
            character: &args.character,
            version: args.version,
            anim: &anim,
            audio: args.audio.as_deref(),
            audio_start_frame,
            emotion,
            manner: args.manner.as_deref(),
        },
    )?;
    Ok(dir)
}

/// The animation of `path` over the shot's frames: an anim.json as it is (its range must not be
/// overridden), or a `.anim` whose curves get their keys in the range and their Hermite value at
/// every frame.
pub fn load_anim(path: &Path, start: Option<i64>, end: Option<i64>) -> anyhow::Result<Anim> {
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json {
        let anim = anim::read(path)?;
        if start.is_some_and(|s| s != anim.start_frame) || end.is_some_and(|e| e != anim.end_frame)
        {
            bail!(
                "{}: an anim.json carries its own frames {}..={}; --start-frame/--end-frame apply to .anim input",
                path.display(),
                anim.start_frame,
                anim.end_frame
            );
        }
        return Ok(anim);
    }
    let maya = maya_anim::read(path)?;
    let mut anim = maya.to_anim(path)?;
    anim.start_frame = start.unwrap_or(anim.start_frame);
    anim.end_frame = end.unwrap_or(anim.end_frame);
    if anim.end_frame < anim.start_frame {
        bail!(
            "{}: the frame range {}..={} is empty",
            path.display(),
            anim.start_frame,
            anim.end_frame
        );
    }
    let (first, count) = (anim.start_frame as f64, anim.frame_count());
    anim.channels = anim
        .channels
        .into_iter()
        .map(|c| AnimChannel {
            samples: curve::sample(&c.keys, first, count),
            keys: c
                .keys
                .into_iter()
                .filter(|k| k.frame >= first && k.frame <= anim.end_frame as f64)
                .collect(),
            name: c.name,
        })
        .collect();
    anim.validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(anim)
}

#[cfg(test)]
mod tests {
    use super::*;
    use audio2rig_core::audio::write_wav;
    use audio2rig_core::formats::publish::Publish;

    fn fixture(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../core/tests/fixtures/formats")
            .join(name)
    }

    fn args(root: &Path, anim: PathBuf, audio: Option<PathBuf>) -> PublishArgs {
        PublishArgs {
            anim,
            root: root.into(),
            seq: "sq010".into(),
            shot: "sh0020".into(),
            character: "shirley".into(),
            no_audio: audio.is_none(),
            audio,
            audio_start_frame: None,
            emotion: vec!["happy=0.75".into(), "sad=0.25".into()],
            manner: Some("funnel".into()),
            start_frame: None,
            end_frame: None,
            version: None,
        }
    }

    /// A silent WAV of `seconds` at 16 kHz.
    fn wav(dir: &Path, seconds: f64) -> PathBuf {
        let path = dir.join("line.wav");
        write_wav(&path, &vec![0.0; (seconds * 16_000.0) as usize], 16_000).unwrap();
        path
    }

    #[test]
    fn publishes_a_maya_anim_with_samples_audio_and_emotion() {
        let tmp = tempfile::tempdir().unwrap();
        // face.anim: frames 0..=48 at 30 fps (ntsc), 49 frames = 1.633 s.
        let audio = wav(tmp.path(), 49.0 / 30.0);
        let dir = publish_anim(&args(tmp.path(), fixture("face.anim"), Some(audio))).unwrap();
        assert!(dir.ends_with("sq010/sh0020/publish/anim/shirley/v001"));
        let p: Publish = publish::read(&dir.join("publish.json")).unwrap();
        p.verify_files(&dir).unwrap();
        assert_eq!(p.audio.as_deref(), Some("audio.wav"));
        assert_eq!(p.audio_start_frame, 0.0);
        assert_eq!(p.emotion["happy"], 0.75);
        assert_eq!(p.manner.as_deref(), Some("funnel"));
        let a = anim::read(&dir.join("anim.json")).unwrap();
        assert_eq!((a.fps, a.start_frame, a.end_frame), (30.0, 0, 48));
        let funnel = a.channel("FgBlendShape.mouth_funnel_dl").unwrap();
        assert_eq!(funnel.keys.len(), 3);
        assert_eq!(funnel.samples.len(), 49);
        // Samples are the keys' Hermite curve: exact at the keys, held after the last.
        assert!((funnel.samples[12] - 0.31).abs() < 1e-12);
        assert!((funnel.samples[48] - 0.05).abs() < 1e-12);
        for (i, s) in funnel.samples.iter().enumerate() {
            assert!((s - curve::evaluate(&funnel.keys, i as f64)).abs() < 1e-12);
        }
        // The .anim's fixed angle atan(0.02) = 1.1457628381751035 deg is 0.02 per frame.
        assert!((funnel.keys[1].in_slope - 0.02).abs() < 1e-12);
        // Its header's units and each curve's output are recorded.
        assert_eq!(a.units, Some(Default::default()));
        use audio2rig_core::formats::units::CurveType;
        assert_eq!(a.curve_types["jaw_ctrl.translateY"], CurveType::Linear);
        assert_eq!(
            a.curve_types["FgBlendShape.mouth_funnel_dl"],
            CurveType::Unitless
        );
        // The next publish of the same shot is v002.
        let audio = wav(tmp.path(), 49.0 / 30.0);
        let again = publish_anim(&args(tmp.path(), fixture("face.anim"), Some(audio))).unwrap();
        assert!(again.ends_with("v002"));
    }

    #[test]
    fn frame_range_overrides_cut_keys_and_samples() {
        let tmp = tempfile::tempdir().unwrap();
        let mut a = args(tmp.path(), fixture("face.anim"), None);
        a.start_frame = Some(10);
        a.end_frame = Some(20);
        let dir = publish_anim(&a).unwrap();
        let p = publish::read(&dir.join("publish.json")).unwrap();
        assert_eq!(p.audio, None);
        let anim = anim::read(&dir.join("anim.json")).unwrap();
        assert_eq!((anim.start_frame, anim.end_frame), (10, 20));
        let jaw = anim.channel("FgBlendShape.jaw_open").unwrap();
        assert_eq!(
            jaw.keys.iter().map(|k| k.frame).collect::<Vec<_>>(),
            [10.0, 20.0]
        );
        assert_eq!(jaw.samples.len(), 11);
    }

    #[test]
    fn audio_that_does_not_cover_the_frames_is_refused_and_nothing_is_written() {
        let tmp = tempfile::tempdir().unwrap();
        let audio = wav(tmp.path(), 1.0);
        let err = publish_anim(&args(tmp.path(), fixture("face.anim"), Some(audio)))
            .unwrap_err()
            .to_string();
        assert!(err.contains("runs past the end of the audio"), "{err}");
        assert!(!tmp.path().join("sq010").exists());
    }
}
