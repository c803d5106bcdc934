//! Importing data sets as publish folders, so they train like any animator's publish:
//! FACEGOOD takes (`<take>.npy` + `<take>.wav` + `channel_names.npy`) and Live Link Face CSVs.
//! Both take a folder (or a single file) of the user's own files of that kind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use audio2rig_core::Error;
use audio2rig_core::formats::anim::{Anim, AnimChannel};
use audio2rig_core::formats::units::CurveType;
use audio2rig_core::formats::{livelink, npy, publish};

use crate::show::layout::{Layout, LayoutError, Patterns, PublishRequest, write_publish};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::import";

#[derive(Debug, clap::Subcommand)]
pub enum ImportCommand {
    /// FACEGOOD takes: `<take>.npy` (frames x channels) + `<take>.wav`, names in channel_names.npy.
    Facegood {
        /// Folder with the takes (or one .npy).
        dir: PathBuf,
        /// The show root the publish folders go under.
        #[arg(long)]
        root: PathBuf,
        #[arg(long, default_value = "shirley")]
        character: String,
        #[arg(long, default_value = "facegood")]
        seq: String,
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Import only these takes (file stems).
        #[arg(long = "take")]
        takes: Vec<String>,
        /// The manner the takes were animated in (`publish.json`'s `manner`; docs/character.md,
        /// "Manners").
        #[arg(long)]
        manner: Option<String>,
    },
    /// Live Link Face CSVs (60 fps ARKit); the emotion label is the CSV's folder name.
    Livelink {
        dir: PathBuf,
        #[arg(long)]
        root: PathBuf,
        #[arg(long, default_value = "livelink_actor")]
        character: String,
        #[arg(long, default_value = "livelink")]
        seq: String,
    },
}

/// `audio2rig import facegood|livelink`.
pub fn run(command: ImportCommand) -> anyhow::Result<()> {
    let written = match command {
        ImportCommand::Facegood {
            dir,
            root,
            character,
            seq,
            fps,
            takes,
            manner,
        } => {
            let opts = FacegoodOptions {
                seq,
                fps,
                takes,
                manner,
                ..FacegoodOptions::default()
            };
            import_facegood(&dir, &root, &character, &opts)?
        }
        ImportCommand::Livelink {
            dir,
            root,
            character,
            seq,
        } => {
            let opts = LiveLinkOptions {
                seq,
                ..LiveLinkOptions::default()
            };
            import_livelink(&dir, &root, &character, &opts)?
        }
    };
    report_imported(written);
    Ok(())
}

fn report_imported(written: Vec<PathBuf>) {
    for dir in &written {
        println!("published {}", dir.display());
    }
    println!(
        "{} publish version(s) written (takes already published are skipped)",
        written.len()
    );
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    #[error("{}: no {kind} found", .dir.display())]
    NothingFound { dir: PathBuf, kind: &'static str },
    #[error(transparent)]
    Layout(#[from] LayoutError),
    #[error(transparent)]
    Core(#[from] Error),
}

pub type Result<T, E = ImportError> = std::result::Result<T, E>;

/// What to do when the shot already has a published version for the character.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum IfExists {
    /// Leave it and import nothing for that take (re-running an import is a no-op).
    #[default]
    Skip,
    /// Publish the next version, superseding the old one.
    NewVersion,
    /// Fail with [`LayoutError::VersionExists`].
    Fail,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FacegoodOptions {
    /// The sequence the takes go under.
    pub seq: String,
    pub fps: f64,
    pub start_frame: i64,
    /// The blendShape node the columns are weights of: channels are `<node>.<name>`.
    pub node: String,
    /// The channel names; default `channel_names.npy` beside the takes.
    pub names: Option<PathBuf>,
    /// Emotion weights for every take; empty (the FACEGOOD data has no labels).
    pub emotion: BTreeMap<String, f64>,
    /// The manner every take was animated in; none where the data does not say.
    pub manner: Option<String>,
    /// Import only these takes (file stems); empty imports all.
    pub takes: Vec<String>,
    pub if_exists: IfExists,
    pub patterns: Patterns,
}

impl Default for FacegoodOptions {
    fn default() -> Self {
        FacegoodOptions {
            seq: "facegood".into(),
            fps: 30.0,
            start_frame: 0,
            node: "FgBlendShape".into(),
            names: None,
            emotion: BTreeMap::new(),
            manner: None,
            takes: Vec::new(),
            if_exists: IfExists::Skip,
            patterns: Patterns::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct LiveLinkOptions {
    pub seq: String,
    /// Capture rate; Live Link Face records at 60.
    pub fps: f64,
    pub start_frame: i64,
    /// Channels are `<node>.<column>` (`LiveLinkFace.JawOpen`).
    pub node: String,
    /// Label each capture with its folder's name (`dir/angry/x.csv` -> `{"angry": 1.0}`) when the
    /// folder is below `dir`; captures directly in `dir` get no label.
    pub emotion_from_folder: bool,
    /// Weights for every capture, overriding the folder labels.
    pub emotion: Option<BTreeMap<String, f64>>,
    pub if_exists: IfExists,
    pub patterns: Patterns,
}

impl Default for LiveLinkOptions {
    fn default() -> Self {
        LiveLinkOptions {
            seq: "livelink".into(),
            fps: livelink::DEFAULT_FPS,
            start_frame: 0,
            node: "LiveLinkFace".into(),
            emotion_from_folder: true,
            emotion: None,
            if_exists: IfExists::Skip,
            patterns: Patterns::default(),
        }
    }
}

/// Publishes every FACEGOOD take in `dir` (each `<take>.npy` with its `<take>.wav`) as
/// `<root>/<seq>/<take>/publish/anim/<character>/vNNN`; `dir` may also be one `.npy`. Returns the
/// version folders written, in take order (skipped takes are not listed).
pub fn import_facegood(
    dir: &Path,
    root: &Path,
    character: &str,
    opts: &FacegoodOptions,
) -> Result<Vec<PathBuf>> {
    let layout = Layout::with_patterns(root, opts.patterns.clone())?;
    let (folder, takes) = if dir.is_file() {
        (
            dir.parent().unwrap_or(Path::new(".")).to_path_buf(),
            vec![dir.to_path_buf()],
        )
    } else {
        (dir.to_path_buf(), list_files(dir, "npy", false)?)
    };
    let names_path = opts
        .names
        .clone()
        .unwrap_or_else(|| folder.join("channel_names.npy"));
    let takes: Vec<PathBuf> = takes
        .into_iter()
        .filter(|p| p != &names_path && p.file_name() != names_path.file_name())
        .filter(|p| {
            opts.takes.is_empty()
                || opts
                    .takes
                    .iter()
                    .any(|t| Some(t.as_str()) == stem(p).as_deref())
        })
        .collect();
    if takes.is_empty() {
        return Err(ImportError::NothingFound {
            dir: dir.to_path_buf(),
            kind: "FACEGOOD takes (<take>.npy)",
        });
    }
    let names = npy::read_strings(&names_path)?;
    let mut written = Vec::new();
    for npy_path in takes {
        let wav = npy_path.with_extension("wav");
        if let Some(v) = import_facegood_take(&npy_path, &wav, &names, &layout, character, opts)? {
            written.push(v);
        }
    }
    Ok(written)
}

/// One FACEGOOD-style take: a frames × channels `.npy` whose columns are named by `names`, and
/// its WAV (frame i covers audio [i / fps, (i + 1) / fps)). The shot is the `.npy`'s stem.
/// Returns the version folder, or `None` when skipped.
pub fn import_facegood_take(
    npy_path: &Path,
    wav: &Path,
    names: &[String],
    layout: &Layout,
    character: &str,
    opts: &FacegoodOptions,
) -> Result<Option<PathBuf>> {
    let shot = stem(npy_path)
        .ok_or_else(|| Error::format(npy_path, "the file name has no stem to name the shot"))?;
    if skip(layout, &opts.seq, &shot, character, opts.if_exists)? {
        return Ok(None);
    }
    let m = npy::read_matrix(npy_path)?;
    if m.cols != names.len() {
        return Err(Error::format(
            npy_path,
            format!(
                "has {} columns but the channel names list {}",
                m.cols,
                names.len()
            ),
        )
        .into());
    }
    if m.rows == 0 {
        return Err(Error::format(npy_path, "has no frames").into());
    }
    if !wav.is_file() {
        return Err(Error::format(
            npy_path,
            format!("has no audio: {} is missing", wav.display()),
        )
        .into());
    }
    let anim = Anim {
        fps: opts.fps,
        start_frame: opts.start_frame,
        end_frame: opts.start_frame + m.rows as i64 - 1,
        channels: names
            .iter()
            .enumerate()
            .map(|(c, name)| AnimChannel {
                name: format!("{}.{name}", opts.node),
                keys: Vec::new(),
                samples: m.column(c),
            })
            .collect(),
        curve_types: BTreeMap::new(),
        units: None,
    };
    let anim = all_unitless(anim);
    // Checked here as well as by `write_publish`, so that a NaN says which .npy holds it.
    anim.validate()
        .map_err(|e| Error::format(npy_path, e.to_string()))?;
    let audio_start_frame = opts.start_frame as f64;
    publish::check_audio_range(&anim, audio_start_frame, wav_seconds(wav)?, npy_path)?;
    let dir = write_publish(
        layout,
        &PublishRequest {
            seq: &opts.seq,
            shot: &shot,
            character,
            version: None,
            anim: &anim,
            audio: Some(wav),
            audio_start_frame,
            emotion: opts.emotion.clone(),
            manner: opts.manner.as_deref(),
        },
    )?;
    Ok(Some(dir))
}

/// Publishes every Live Link Face CSV under `dir` (searched recursively; `dir` may also be one
/// CSV) as `<root>/<seq>/<csv stem>/publish/anim/<character>/vNNN`, without audio
/// (`"audio": null`). Returns the version folders written.
pub fn import_livelink(
    dir: &Path,
    root: &Path,
    character: &str,
    opts: &LiveLinkOptions,
) -> Result<Vec<PathBuf>> {
    let layout = Layout::with_patterns(root, opts.patterns.clone())?;
    let files = if dir.is_file() {
        vec![dir.to_path_buf()]
    } else {
        list_files(dir, "csv", true)?
    };
    if files.is_empty() {
        return Err(ImportError::NothingFound {
            dir: dir.to_path_buf(),
            kind: "Live Link CSVs",
        });
    }
    let mut written = Vec::new();
    for csv in files {
        let emotion = match &opts.emotion {
            Some(w) => w.clone(),
            None if opts.emotion_from_folder => folder_label(dir, &csv),
            None => BTreeMap::new(),
        };
        if let Some(v) = import_livelink_csv(&csv, &layout, character, &emotion, opts)? {
            written.push(v);
        }
    }
    Ok(written)
}

/// One Live Link CSV with the given emotion weights; the shot is the CSV's stem. Dropped frames
/// are filled by linear interpolation (and logged). Returns the version folder, or `None` when
/// skipped.
pub fn import_livelink_csv(
    csv: &Path,
    layout: &Layout,
    character: &str,
    emotion: &BTreeMap<String, f64>,
    opts: &LiveLinkOptions,
) -> Result<Option<PathBuf>> {
    let shot = stem(csv)
        .ok_or_else(|| Error::format(csv, "the file name has no stem to name the shot"))?;
    if skip(layout, &opts.seq, &shot, character, opts.if_exists)? {
        return Ok(None);
    }
    let capture = livelink::read_at(csv, opts.fps)?;
    let frames = capture.frames.len() + capture.dropped_frames();
    let anim = Anim {
        fps: capture.fps,
        start_frame: opts.start_frame,
        end_frame: opts.start_frame + frames as i64 - 1,
        channels: capture
            .names
            .iter()
            .enumerate()
            .map(|(c, name)| AnimChannel {
                name: format!("{}.{name}", opts.node),
                keys: Vec::new(),
                samples: capture.dense_column(c),
            })
            .collect(),
        curve_types: BTreeMap::new(),
        units: None,
    };
    let anim = all_unitless(anim);
    let dir = write_publish(
        layout,
        &PublishRequest {
            seq: &opts.seq,
            shot: &shot,
            character,
            version: None,
            anim: &anim,
            audio: None,
            audio_start_frame: opts.start_frame as f64,
            emotion: emotion.clone(),
            manner: None,
        },
    )?;
    Ok(Some(dir))
}

/// True when the take should be left alone; errors for [`IfExists::Fail`].
fn skip(
    layout: &Layout,
    seq: &str,
    shot: &str,
    character: &str,
    if_exists: IfExists,
) -> Result<bool> {
    let done = layout.complete_versions(seq, shot, character)?;
    let Some(&last) = done.last() else {
        return Ok(false);
    };
    let path = layout.publish_dir(seq, shot, character, last);
    match if_exists {
        IfExists::Skip => {
            tracing::info!(target: LOG, dir = %path.display(), "already published; skipped");
            Ok(true)
        }
        IfExists::NewVersion => Ok(false),
        IfExists::Fail => Err(LayoutError::VersionExists { path }.into()),
    }
}

/// `dir/angry/x.csv` -> `{"angry": 1.0}`; nothing for files directly in `dir`.
fn folder_label(dir: &Path, file: &Path) -> BTreeMap<String, f64> {
    match file.parent() {
        Some(parent) if parent != dir && parent.starts_with(dir) => parent
            .file_name()
            .map(|n| BTreeMap::from([(n.to_string_lossy().to_lowercase(), 1.0)]))
            .unwrap_or_default(),
        _ => BTreeMap::new(),
    }
}

fn stem(path: &Path) -> Option<String> {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
}

/// Files with extension `ext` (any case) in `dir`, sorted; below it too when `recursive`.
fn list_files(dir: &Path, ext: &str, recursive: bool) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let path = entry.map_err(|e| Error::io(&d, e))?.path();
            if path.is_dir() {
                if recursive {
                    pending.push(path);
                }
            } else if path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case(ext))
            {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The WAV's duration from its header.
fn wav_seconds(path: &Path) -> Result<f64> {
    let reader = hound::WavReader::open(path).map_err(|e| Error::wav(path, e.to_string()))?;
    let spec = reader.spec();
    if spec.sample_rate == 0 {
        return Err(Error::wav(path, "sample rate 0").into());
    }
    Ok(f64::from(reader.duration()) / f64::from(spec.sample_rate))
}

/// Blendshape weights and Live Link coefficients are plain numbers (Maya's animCurveTU).
fn all_unitless(mut anim: Anim) -> Anim {
    anim.curve_types = anim
        .channels
        .iter()
        .map(|c| (c.name.clone(), CurveType::Unitless))
        .collect();
    anim
}

/// `../shared/data/<sub>` beside the checkout, where it is (tests on the real data skip without
/// it, saying so).
#[cfg(test)]
pub(crate) fn shared_data(sub: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(sub);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipped: no data at {}", dir.display());
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::show::layout::{ANIM_FILE, AUDIO_FILE, PUBLISH_FILE};
    use audio2rig_core::formats::anim;

    fn modified(path: &Path) -> std::time::SystemTime {
        std::fs::metadata(path).unwrap().modified().unwrap()
    }

    #[test]
    fn imports_the_facegood_takes() {
        let Some(data) = shared_data("facegood") else {
            return;
        };
        let tmp = tempfile::tempdir().unwrap();
        let written =
            import_facegood(&data, tmp.path(), "shirley", &FacegoodOptions::default()).unwrap();
        assert_eq!(written.len(), 5);
        let layout = Layout::new(tmp.path());
        let dir = layout.publish_dir("facegood", "1114_2_01", "shirley", 1);
        assert_eq!(written[0], dir);
        assert!(dir.starts_with(tmp.path().join("facegood/1114_2_01/publish/anim/shirley")));

        let p = publish::read(&dir.join(PUBLISH_FILE)).unwrap();
        assert_eq!(
            (p.seq.as_str(), p.shot.as_str(), p.character.as_str()),
            ("facegood", "1114_2_01", "shirley")
        );
        assert_eq!(p.audio.as_deref(), Some(AUDIO_FILE));
        assert!(p.emotion.is_empty());
        p.verify_files(&dir).unwrap();
        assert_eq!(
            p.files[AUDIO_FILE],
            audio2rig_core::formats::sha256_file(&data.join("1114_2_01.wav")).unwrap(),
            "the WAV is copied unchanged"
        );
        // publish.json is written last.
        let last = modified(&dir.join(PUBLISH_FILE));
        assert!(last >= modified(&dir.join(ANIM_FILE)) && last >= modified(&dir.join(AUDIO_FILE)));

        let a = anim::read(&dir.join(ANIM_FILE)).unwrap();
        assert_eq!(a.channels.len(), 116);
        assert_eq!(a.frame_count(), 3295);
        assert_eq!((a.fps, a.start_frame, a.end_frame), (30.0, 0, 3294));
        let funnel = a.channel("FgBlendShape.mouth_funnel_dl").unwrap();
        assert!(funnel.keys.is_empty() && funnel.samples.len() == 3295);

        // Importing again skips what is there; NewVersion supersedes.
        assert!(
            import_facegood(&data, tmp.path(), "shirley", &FacegoodOptions::default())
                .unwrap()
                .is_empty()
        );
        let opts = FacegoodOptions {
            takes: vec!["1114_3_15".into()],
            if_exists: IfExists::NewVersion,
            ..Default::default()
        };
        let again = import_facegood(&data, tmp.path(), "shirley", &opts).unwrap();
        assert_eq!(
            again,
            [layout.publish_dir("facegood", "1114_3_15", "shirley", 2)]
        );
        let opts = FacegoodOptions {
            if_exists: IfExists::Fail,
            ..opts
        };
        let e = import_facegood(&data, tmp.path(), "shirley", &opts).unwrap_err();
        assert!(
            matches!(e, ImportError::Layout(LayoutError::VersionExists { .. })),
            "{e}"
        );
    }

    #[test]
    fn imports_the_livelink_captures() {
        let Some(data) = shared_data("livelink") else {
            return;
        };
        let tmp = tempfile::tempdir().unwrap();
        let written =
            import_livelink(&data, tmp.path(), "arkit", &LiveLinkOptions::default()).unwrap();
        assert_eq!(written.len(), 6);
        let layout = Layout::new(tmp.path());
        let dir = layout.publish_dir("livelink", "MySlate_164_iPhone_cal", "arkit", 1);
        let p = publish::read(&dir.join(PUBLISH_FILE)).unwrap();
        assert_eq!(p.audio, None);
        assert_eq!(p.emotion, BTreeMap::from([("angry".to_string(), 1.0)]));
        assert_eq!(p.files.keys().collect::<Vec<_>>(), [ANIM_FILE]);
        p.verify_files(&dir).unwrap();
        let a = anim::read(&dir.join(ANIM_FILE)).unwrap();
        assert_eq!((a.fps, a.channels.len(), a.frame_count()), (60.0, 61, 1895));
        assert!(a.channel("LiveLinkFace.JawOpen").is_some());
        let sad = publish::read(
            &layout
                .publish_dir("livelink", "MySlate_167_iPhone_cal", "arkit", 1)
                .join(PUBLISH_FILE),
        );
        assert_eq!(
            sad.unwrap().emotion,
            BTreeMap::from([("sad".to_string(), 1.0)])
        );

        // One file directly: no folder below `dir`, so no label unless given.
        let one = data.join("fearful/MySlate_161_iPhone_cal.csv");
        let opts = LiveLinkOptions {
            emotion: Some(BTreeMap::from([("fearful".to_string(), 0.5)])),
            if_exists: IfExists::NewVersion,
            ..Default::default()
        };
        let v = import_livelink(&one, tmp.path(), "arkit", &opts).unwrap();
        let p = publish::read(&v[0].join(PUBLISH_FILE)).unwrap();
        assert_eq!((p.publish_version, p.emotion["fearful"]), (2, 0.5));
    }

    /// A tiny FACEGOOD-style folder: 2 channels, `frames` frames, `seconds` of 16 kHz audio.
    fn synthetic(dir: &Path, frames: usize, seconds: f64) {
        let names = ["jaw_open", "mouth_funnel_dl"];
        let mut header = format!(
            "{{'descr': '<U15', 'fortran_order': False, 'shape': ({}L,), }}",
            names.len()
        );
        let write_npy = |path: &Path, header: &mut String, data: Vec<u8>| {
            while !(10 + header.len() + 1).is_multiple_of(64) {
                header.push(' ');
            }
            header.push('\n');
            let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
            bytes.extend((header.len() as u16).to_le_bytes());
            bytes.extend(header.as_bytes());
            bytes.extend(data);
            std::fs::write(path, bytes).unwrap();
        };
        let mut data = Vec::new();
        for n in names {
            for i in 0..15 {
                data.extend((n.chars().nth(i).map_or(0, |c| c as u32)).to_le_bytes());
            }
        }
        write_npy(&dir.join("channel_names.npy"), &mut header, data);
        let mut header =
            format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({frames}, 2), }}");
        let data = (0..frames * 2)
            .flat_map(|i| ((i % 7) as f64 / 7.0).to_le_bytes())
            .collect();
        write_npy(&dir.join("t1.npy"), &mut header, data);
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 16_000,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::create(dir.join("t1.wav"), spec).unwrap();
        for _ in 0..(seconds * 16_000.0) as usize {
            w.write_sample(0i16).unwrap();
        }
        w.finalize().unwrap();
    }

    #[test]
    fn facegood_errors() {
        let src = tempfile::tempdir().unwrap();
        let root = tempfile::tempdir().unwrap();
        // 30 frames at 30 fps against 2 s of audio: the anim is far shorter, which is allowed;
        // 90 frames run past it.
        synthetic(src.path(), 30, 2.0);
        let written =
            import_facegood(src.path(), root.path(), "c", &FacegoodOptions::default()).unwrap();
        let a = anim::read(&written[0].join(ANIM_FILE)).unwrap();
        assert_eq!(a.channels[1].name, "FgBlendShape.mouth_funnel_dl");
        synthetic(src.path(), 90, 2.0);
        let opts = FacegoodOptions {
            if_exists: IfExists::NewVersion,
            ..Default::default()
        };
        let e = import_facegood(src.path(), root.path(), "c", &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("t1.npy") && e.contains("runs past the end of the audio"),
            "{e}"
        );

        // A NaN in the take says which .npy holds it.
        synthetic(src.path(), 30, 2.0);
        let npy = src.path().join("t1.npy");
        let mut bytes = std::fs::read(&npy).unwrap();
        let end = bytes.len();
        bytes[end - 8..].copy_from_slice(&f64::NAN.to_le_bytes());
        std::fs::write(&npy, bytes).unwrap();
        let e = import_facegood(src.path(), root.path(), "c", &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("t1.npy: channel \"FgBlendShape.mouth_funnel_dl\": samples[29] is NaN"),
            "{e}"
        );

        std::fs::remove_file(src.path().join("t1.wav")).unwrap();
        let e = import_facegood(src.path(), root.path(), "c", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("t1.wav is missing"), "{e}");

        let names = vec!["only_one".to_string()];
        let layout = Layout::new(root.path());
        let e = import_facegood_take(
            &src.path().join("t1.npy"),
            Path::new("x.wav"),
            &names,
            &layout,
            "c",
            &opts,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("has 2 columns but the channel names list 1"),
            "{e}"
        );

        let empty = tempfile::tempdir().unwrap();
        let e = import_facegood(empty.path(), root.path(), "c", &opts).unwrap_err();
        assert!(matches!(e, ImportError::NothingFound { .. }), "{e}");
        let e = import_livelink(empty.path(), root.path(), "c", &LiveLinkOptions::default())
            .unwrap_err();
        assert!(e.to_string().contains("no Live Link CSVs found"), "{e}");
    }
}
