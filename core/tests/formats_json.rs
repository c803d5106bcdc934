//! The JSON formats: audio2rig-anim, -publish, -keys and -settings round-trip, and each kind of
//! bad input is refused with a message naming the file and the problem.

use std::collections::BTreeMap;
use std::path::Path;

use audio2rig_core::curve::Key;
use audio2rig_core::formats::anim::{self, Anim, AnimChannel};
use audio2rig_core::formats::keys::{self, AudioRef, KeyChannel, KeyFile, ModelRef};
use audio2rig_core::formats::publish::{self, Publish};
use audio2rig_core::formats::settings::{
    self, EmotionKey, EmotionSpec, Filters, Settings, TangentFilter, ValueFilter,
};
use audio2rig_core::formats::units::{CurveType, Units};

fn key(frame: f64, value: f64) -> Key {
    Key {
        frame,
        value,
        in_slope: 0.01,
        out_slope: -0.02,
    }
}

fn sample_anim() -> Anim {
    Anim {
        fps: 24.0,
        start_frame: 1001,
        end_frame: 1003,
        channels: vec![
            AnimChannel {
                name: "jaw_ctrl.translateY".into(),
                keys: vec![key(1001.0, 0.0), key(1003.0, 0.5)],
                samples: vec![0.0, 0.013, 0.051],
            },
            AnimChannel {
                name: "FgBlendShape.mouth_funnel_dl".into(),
                keys: vec![],
                samples: vec![0.1, 0.2, 0.3],
            },
            AnimChannel {
                name: "brow_ctrl.rotateZ".into(),
                keys: vec![key(1002.0, 3.0)],
                samples: vec![],
            },
        ],
        units: Some(Units {
            linear: "m".into(),
            angular: "deg".into(),
        }),
        curve_types: BTreeMap::from([
            ("jaw_ctrl.translateY".to_string(), CurveType::Linear),
            ("brow_ctrl.rotateZ".to_string(), CurveType::Angular),
        ]),
    }
}

fn sample_publish() -> Publish {
    Publish {
        character: "shirley".into(),
        seq: "sq010".into(),
        shot: "sh0020".into(),
        publish_version: 3,
        anim: "anim.json".into(),
        audio: Some("audio.wav".into()),
        audio_start_frame: 1001.0,
        emotion: BTreeMap::from([("happy".to_string(), 1.0)]),
        manner: Some("pucker".into()),
        files: BTreeMap::from([
            ("anim.json".to_string(), "a".repeat(64)),
            ("audio.wav".to_string(), "0123456789abcdef".repeat(4)),
        ]),
        published_at: "2026-03-01T14:05:09Z".into(),
    }
}

fn sample_settings() -> Settings {
    Settings {
        character: Some("shirley".into()),
        manner: Some("pucker".into()),
        emotion: Some(EmotionSpec::Keys(vec![
            EmotionKey {
                frame: 0.0,
                weights: BTreeMap::from([("happy".to_string(), 1.0)]),
            },
            EmotionKey {
                frame: 48.0,
                weights: BTreeMap::from([("sad".to_string(), 1.0)]),
            },
        ])),
        filters: Some(Filters {
            value: Some(ValueFilter {
                gain: 1.2,
                offset: 0.0,
                min: Some(0.0),
                max: Some(1.0),
                threshold: 0.01,
            }),
            tangent: Some(TangentFilter::Clamped),
            rate: Some(2),
        }),
        smooth: BTreeMap::from([("mouth".to_string(), 1.0), ("upper".to_string(), 2.5)]),
        key_density: Some(0.5),
        stepped: Some(3),
        start_frame: Some(1001),
    }
}

fn sample_keys() -> KeyFile {
    KeyFile {
        fps: 30.0,
        start_frame: 0,
        end_frame: 3383,
        character: "shirley".into(),
        model: ModelRef {
            id: "m-1".into(),
            version: 4,
        },
        audio: AudioRef {
            sha256: "b".repeat(64),
        },
        settings: Settings {
            emotion: Some(EmotionSpec::Constant(BTreeMap::from([
                ("happy".to_string(), 0.7),
                ("sad".to_string(), 0.3),
            ]))),
            ..Settings::default()
        },
        channels: vec![KeyChannel {
            name: "FgBlendShape.mouth_funnel_dl".into(),
            part: "mouth".into(),
            keys: vec![key(12.0, 0.31), key(20.0, 0.1)],
        }],
        units: Some(Units::default()),
        curve_types: BTreeMap::from([(
            "FgBlendShape.mouth_funnel_dl".to_string(),
            CurveType::Unitless,
        )]),
        emotions: vec!["happy".into(), "sad".into()],
        result_version: Some(2),
        notes: vec!["keyed in the cast's default manner \"pucker\"".into()],
    }
}

/// Asserts the error names the file and contains every fragment.
#[track_caller]
fn assert_err<T: std::fmt::Debug>(
    result: audio2rig_core::Result<T>,
    file: &str,
    fragments: &[&str],
) {
    let message = result.expect_err("expected an error").to_string();
    assert!(
        message.contains(file),
        "message {message:?} does not name {file:?}"
    );
    for f in fragments {
        assert!(
            message.contains(f),
            "message {message:?} does not say {f:?}"
        );
    }
}

#[test]
fn anim_round_trips_through_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("anim.json");
    let anim = sample_anim();
    anim::write(&path, &anim).unwrap();
    assert_eq!(anim::read(&path).unwrap(), anim);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.starts_with(r#"{"format":"audio2rig-anim","version":1,"#),
        "{text}"
    );
    // An empty list is written as an absent field.
    assert!(!text.contains(r#""keys":[]"#));
    // No temp files are left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn anim_reads_the_design_example() {
    let text = r#"{"format": "audio2rig-anim", "version": 1, "fps": 24.0, "start_frame": 1001, "end_frame": 1003,
     "channels": [
       {"name": "jaw_ctrl.translateY",
        "keys":    [{"frame": 1001, "value": 0.0, "in_slope": 0.0, "out_slope": 0.0}],
        "samples": [0.0, 0.013, 0.051]}]}"#;
    let anim = anim::from_str(text, "example.json").unwrap();
    assert_eq!(anim.frame_count(), 3);
    assert_eq!(
        anim.channel("jaw_ctrl.translateY").unwrap().samples[2],
        0.051
    );
}

#[test]
fn unknown_fields_are_ignored() {
    let text = r#"{"format": "audio2rig-anim", "version": 1, "fps": 24, "start_frame": 0, "end_frame": 0,
        "comment": "added by a later minor release",
        "channels": [{"name": "a.b", "samples": [1.0], "colour": "red"}]}"#;
    assert_eq!(
        anim::from_str(text, "x.json").unwrap().channels[0].samples,
        vec![1.0]
    );
}

fn anim_text(body: &str) -> String {
    format!(r#"{{"format": "audio2rig-anim", "version": 1, {body}}}"#)
}

#[test]
fn anim_envelope_errors() {
    let ok_body = r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "a.b", "samples": [1]}]"#;
    assert_err(
        anim::from_str(&format!(r#"{{"version": 1, {ok_body}}}"#), "shot.json"),
        "shot.json",
        &["missing \"format\""],
    );
    assert_err(
        anim::from_str(
            &format!(r#"{{"format": "audio2rig-keys", "version": 1, {ok_body}}}"#),
            "shot.json",
        ),
        "shot.json",
        &["audio2rig-keys file, expected audio2rig-anim"],
    );
    assert_err(
        anim::from_str(
            &format!(r#"{{"format": "maya", "version": 1, {ok_body}}}"#),
            "shot.json",
        ),
        "shot.json",
        &["\"format\" is \"maya\""],
    );
    assert_err(
        anim::from_str(
            &format!(r#"{{"format": "audio2rig-anim", {ok_body}}}"#),
            "shot.json",
        ),
        "shot.json",
        &["missing \"version\""],
    );
    assert_err(
        anim::from_str(
            &format!(r#"{{"format": "audio2rig-anim", "version": 2, {ok_body}}}"#),
            "shot.json",
        ),
        "shot.json",
        &["version 2", "written by a newer audio2rig"],
    );
    assert_err(
        anim::from_str(
            &format!(r#"{{"format": "audio2rig-anim", "version": "1", {ok_body}}}"#),
            "shot.json",
        ),
        "shot.json",
        &["\"version\" is \"1\""],
    );
    assert_err(
        anim::from_str("[1, 2]", "shot.json"),
        "shot.json",
        &["expected a JSON object"],
    );
    assert_err(
        anim::from_str("{\"format\": ", "shot.json"),
        "shot.json",
        &["not valid JSON"],
    );
    assert_err(
        anim::from_slice(b"", "shot.json"),
        "shot.json",
        &["not valid JSON"],
    );
}

#[test]
fn anim_field_errors() {
    let cases: &[(&str, &[&str])] = &[
        (
            r#""start_frame": 0, "end_frame": 0, "channels": []"#,
            &["missing field `fps`"],
        ),
        (
            r#""fps": "24", "start_frame": 0, "end_frame": 0, "channels": []"#,
            &["fps", "invalid type"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "a.b", "samples": [1e400]}]"#,
            &["channels[0].samples[0]", "out of range"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 1, "channels": [{"name": "a.b", "keys": [{"frame": 0, "value": "x", "in_slope": 0, "out_slope": 0}]}]"#,
            &["channels[0].keys[0].value", "invalid type"],
        ),
        (
            r#""fps": 0, "start_frame": 0, "end_frame": 0, "channels": [{"name": "a.b", "samples": [1]}]"#,
            &["fps is 0, outside the supported 1-240 fps"],
        ),
        (
            r#""fps": 24, "start_frame": 5, "end_frame": 4, "channels": [{"name": "a.b", "samples": [1]}]"#,
            &["end_frame 4 is before start_frame 5"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": []"#,
            &["no channels"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "a.b"}]"#,
            &["\"a.b\" has neither keys nor samples"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 3, "channels": [{"name": "a.b", "samples": [1, 2]}]"#,
            &["has 2 samples", "are 4"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "a.b", "samples": [1]}, {"name": "a.b", "samples": [2]}]"#,
            &["\"a.b\" appears twice"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 9, "channels": [{"name": "a.b", "keys": [
                {"frame": 5, "value": 0, "in_slope": 0, "out_slope": 0}, {"frame": 2, "value": 0, "in_slope": 0, "out_slope": 0}]}]"#,
            &["out of frame order", "keys[1] at frame 2"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 9, "channels": [{"name": "a.b", "keys": [
                {"frame": 5, "value": 0, "in_slope": 0, "out_slope": 0}, {"frame": 5, "value": 1, "in_slope": 0, "out_slope": 0}]}]"#,
            &["duplicate frame", "frame 5"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "ns:a.b", "samples": [1]}]"#,
            &["namespace"],
        ),
        (
            r#""fps": 24, "start_frame": 0, "end_frame": 0, "channels": [{"name": "jaw", "samples": [1]}]"#,
            &["node.attribute"],
        ),
    ];
    for (body, fragments) in cases {
        assert_err(
            anim::from_str(&anim_text(body), "/shots/sh01/anim.json"),
            "/shots/sh01/anim.json",
            fragments,
        );
    }
}

#[test]
fn writers_validate_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("anim.json");
    let mut anim = sample_anim();
    anim.channels[1].samples[1] = f64::NAN;
    assert_err(
        anim::write(&path, &anim),
        "anim.json",
        &["refusing to write", "samples[1] is NaN"],
    );
    anim.channels[1].samples[1] = f64::INFINITY;
    assert_err(
        anim::write(&path, &anim),
        "anim.json",
        &["samples[1] is infinite"],
    );
    anim.channels[1].samples[1] = 0.2;
    anim.channels[0].keys[1].out_slope = f64::NEG_INFINITY;
    assert_err(
        anim::write(&path, &anim),
        "anim.json",
        &["keys[1].out_slope is infinite"],
    );
    assert!(!path.exists(), "nothing is written for an invalid anim");
    assert!(anim::to_vec(&anim).is_err());
    assert!(anim.validate().is_err());

    let mut keys = sample_keys();
    keys.channels[0].keys[0].value = f64::NAN;
    assert_err(
        keys::write(&dir.path().join("x.keys.json"), &keys),
        "x.keys.json",
        &["keys[0].value is NaN"],
    );
    let mut publish = sample_publish();
    publish.audio_start_frame = f64::NAN;
    assert_err(
        publish::write(&dir.path().join("publish.json"), &publish),
        "publish.json",
        &["audio_start_frame"],
    );
    let settings = Settings {
        key_density: Some(f64::INFINITY),
        ..Settings::default()
    };
    assert_err(
        settings::write(&dir.path().join("s.json"), &settings),
        "s.json",
        &["key_density is infinite"],
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn publish_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("publish.json");
    let p = sample_publish();
    publish::write(&path, &p).unwrap();
    assert_eq!(publish::read(&path).unwrap(), p);

    // The no-audio case: "audio": null.
    let mut silent = sample_publish();
    silent.audio = None;
    silent.files.remove("audio.wav");
    publish::write(&path, &silent).unwrap();
    assert!(
        std::fs::read_to_string(&path)
            .unwrap()
            .contains("\"audio\": null")
    );
    assert_eq!(publish::read(&path).unwrap(), silent);
}

type Edit = Box<dyn Fn(&mut serde_json::Value)>;

#[test]
fn publish_errors() {
    let base = serde_json::to_value(sample_publish()).unwrap();
    let cases: Vec<(Edit, &[&str])> = vec![
        (
            Box::new(|v| v["publish_version"] = 0.into()),
            &["publish_version must be 1 or more"],
        ),
        (
            Box::new(|v| v["shot"] = "../etc".into()),
            &["shot \"../etc\" must be a plain name"],
        ),
        (
            Box::new(|v| v["character"] = "".into()),
            &["character is empty"],
        ),
        (
            Box::new(|v| v["files"]["anim.json"] = "ABC".into()),
            &["files[\"anim.json\"] is not a sha256"],
        ),
        (
            Box::new(|v| v["files"] = serde_json::json!({"anim.json": "a".repeat(64)})),
            &["no sha256 for the audio file \"audio.wav\""],
        ),
        (
            Box::new(|v| v["emotion"] = serde_json::json!({"happy": -1.0})),
            &["weight of \"happy\" is negative"],
        ),
        (Box::new(|v| v["manner"] = " ".into()), &["manner is empty"]),
        (
            Box::new(|v| v["published_at"] = "yesterday".into()),
            &["published_at \"yesterday\" is not an RFC 3339"],
        ),
        (
            Box::new(|v| {
                v.as_object_mut().unwrap().remove("files");
            }),
            &["missing field `files`"],
        ),
    ];
    for (edit, fragments) in cases {
        let mut v = base.clone();
        edit(&mut v);
        v["format"] = "audio2rig-publish".into();
        v["version"] = 1.into();
        assert_err(
            publish::from_slice(&serde_json::to_vec(&v).unwrap(), "v003/publish.json"),
            "v003/publish.json",
            fragments,
        );
    }
    // Other time zones and fractions are fine.
    let mut v = base.clone();
    v["format"] = "audio2rig-publish".into();
    v["version"] = 1.into();
    v["published_at"] = "2026-03-01T14:05:09.250+01:00".into();
    publish::from_slice(&serde_json::to_vec(&v).unwrap(), "p.json").unwrap();
}

#[test]
fn publish_verify_files_compares_hashes() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("anim.json"), b"anim").unwrap();
    std::fs::write(dir.path().join("audio.wav"), b"wav").unwrap();
    let mut p = sample_publish();
    p.files.insert(
        "anim.json".into(),
        audio2rig_core::formats::sha256_bytes(b"anim"),
    );
    p.files.insert(
        "audio.wav".into(),
        audio2rig_core::formats::sha256_bytes(b"wav"),
    );
    p.verify_files(dir.path()).unwrap();
    std::fs::write(dir.path().join("audio.wav"), b"changed").unwrap();
    assert_err(
        p.verify_files(dir.path()),
        "audio.wav",
        &["changed after publishing"],
    );
}

#[test]
fn rfc3339_formats_utc() {
    use std::time::{Duration, UNIX_EPOCH};
    assert_eq!(publish::rfc3339_utc(UNIX_EPOCH), "1970-01-01T00:00:00Z");
    assert_eq!(
        publish::rfc3339_utc(UNIX_EPOCH + Duration::from_secs(951_782_400)),
        "2000-02-29T00:00:00Z"
    );
    assert_eq!(
        publish::rfc3339_utc(UNIX_EPOCH + Duration::from_secs(1_772_373_909)),
        "2026-03-01T14:05:09Z"
    );
}

#[test]
fn audio_range_tolerates_rounding_and_catches_mismatches() {
    let name = Path::new("1114_2_01/anim.json");
    let anim_of = |fps: f64, start: i64, frames: i64| Anim {
        fps,
        start_frame: start,
        end_frame: start + frames - 1,
        channels: vec![AnimChannel {
            name: "a.b".into(),
            keys: vec![key(start as f64, 0.0)],
            samples: vec![],
        }],
        units: None,
        curve_types: BTreeMap::new(),
    };
    // FACEGOOD 1114_2_01: 3295 frames, 109.9 s at 30 fps.
    publish::check_audio_range(&anim_of(30.0, 0, 3295), 0.0, 109.9, name).unwrap();
    // Two frames past the audio is rounding; more is not.
    publish::check_audio_range(&anim_of(30.0, 0, 3299), 0.0, 109.9, name).unwrap();
    assert_err(
        publish::check_audio_range(&anim_of(30.0, 0, 3310), 0.0, 109.9, name),
        "1114_2_01/anim.json",
        &["runs past the end of the audio"],
    );
    // The wrong frame rate.
    assert_err(
        publish::check_audio_range(&anim_of(24.0, 0, 3295), 0.0, 109.9, name),
        "anim.json",
        &["at 24 fps", "do not match the audio"],
    );
    // A shot on 1001 with audio from 1001, and one starting before its audio.
    publish::check_audio_range(&anim_of(24.0, 1001, 100), 1001.0, 100.0 / 24.0, name).unwrap();
    assert_err(
        publish::check_audio_range(&anim_of(24.0, 990, 100), 1001.0, 5.0, name),
        "anim.json",
        &["starts before the audio"],
    );
    assert_err(
        publish::check_audio_range(&anim_of(24.0, 0, 10), 0.0, 0.0, name),
        "anim.json",
        &["audio is empty"],
    );
}

#[test]
fn keys_round_trip_and_read_the_design_example() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.keys.json");
    let k = sample_keys();
    keys::write(&path, &k).unwrap();
    assert_eq!(keys::read(&path).unwrap(), k);

    let text = format!(
        r#"{{"format": "audio2rig-keys", "version": 1, "fps": 30.0, "start_frame": 0, "end_frame": 3383,
         "character": "shirley", "model": {{"id": "...", "version": 4}}, "audio": {{"sha256": "{}"}},
         "settings": {{"emotion": {{"happy": 0.7, "sad": 0.3}}}},
         "channels": [
           {{"name": "FgBlendShape.mouth_funnel_dl", "part": "mouth",
            "keys": [{{"frame": 12, "value": 0.31, "in_slope": 0.02, "out_slope": 0.02}}]}}]}}"#,
        "c".repeat(64)
    );
    let read = keys::from_str(&text, "take.keys.json").unwrap();
    assert_eq!(read.settings.emotion.unwrap().at(0.0)["happy"], 0.7);
}

#[test]
fn keys_errors() {
    let mut k = sample_keys();
    k.channels[0].keys.clear();
    let text = String::from_utf8(serde_json::to_vec(&k).unwrap()).unwrap();
    let text = text.replacen('{', r#"{"format":"audio2rig-keys","version":1,"#, 1);
    assert_err(
        keys::from_str(&text, "out/take.keys.json"),
        "out/take.keys.json",
        &["has no keys"],
    );

    let mut k = sample_keys();
    k.audio.sha256 = "xyz".into();
    assert_err(
        keys::write(Path::new("/nonexistent/take.keys.json"), &k),
        "take.keys.json",
        &["audio.sha256"],
    );

    let mut k = sample_keys();
    k.channels.push(k.channels[0].clone());
    assert_err(
        keys::write(Path::new("/nonexistent/take.keys.json"), &k),
        "take.keys.json",
        &["appears twice"],
    );

    // Hostile sizes (`keys sample` would allocate every frame of the range): refused on read.
    let hostile = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut v = serde_json::to_value(sample_keys()).unwrap();
        v["format"] = "audio2rig-keys".into();
        v["version"] = 1.into();
        edit(&mut v);
        keys::from_str(&v.to_string(), "out/take.keys.json")
    };
    assert_err(
        hostile(&|v| v["end_frame"] = 900_000_000_i64.into()),
        "out/take.keys.json",
        &["more than 24 h at 30 fps"],
    );
    assert_err(
        hostile(&|v| v["fps"] = 1e6.into()),
        "out/take.keys.json",
        &["fps is 1000000, outside the supported 1-240 fps"],
    );
    assert_err(
        hostile(&|v| {
            v["start_frame"] = i64::MIN.into();
            v["end_frame"] = i64::MAX.into();
        }),
        "out/take.keys.json",
        &["start_frame", "beyond"],
    );
    let many = vec![serde_json::Value::from("n"); keys::MAX_NOTES + 1];
    assert_err(
        hostile(&|v| v["notes"] = many.clone().into()),
        "out/take.keys.json",
        &["33 notes, more than the 32 allowed"],
    );
    let long = "x".repeat(keys::MAX_NOTE_CHARS + 1);
    assert_err(
        hostile(&|v| v["notes"] = vec!["fine", long.as_str()].into()),
        "out/take.keys.json",
        &["notes[1] is empty or longer than 1000 characters"],
    );
    assert_err(
        hostile(&|v| v["notes"] = vec![" "].into()),
        "out/take.keys.json",
        &["notes[0] is empty"],
    );
}

#[test]
fn settings_round_trip_and_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.json");
    let s = sample_settings();
    settings::write(&path, &s).unwrap();
    assert_eq!(settings::read(&path).unwrap(), s);

    // Everything is optional.
    let empty = settings::from_str(
        r#"{"format": "audio2rig-settings", "version": 1}"#,
        "take.json",
    )
    .unwrap();
    assert_eq!(empty, Settings::default());
    // Constant weights, and a value filter with defaults.
    let s = settings::from_str(
        r#"{"format": "audio2rig-settings", "version": 1, "emotion": {"angry": 1},
            "filters": {"value": {"max": 0.8}, "tangent": "flat"}}"#,
        "take.json",
    )
    .unwrap();
    assert_eq!(
        s.emotion,
        Some(EmotionSpec::Constant(BTreeMap::from([(
            "angry".to_string(),
            1.0
        )])))
    );
    let f = s.filters.unwrap();
    assert_eq!(f.tangent, Some(TangentFilter::Flat));
    assert_eq!(f.value.unwrap().apply(0.9), 0.8);
}

#[test]
fn emotion_keys_interpolate() {
    let spec = sample_settings().emotion.unwrap();
    assert_eq!(spec.at(-5.0)["happy"], 1.0);
    let mid = spec.at(24.0);
    assert!((mid["happy"] - 0.5).abs() < 1e-12 && (mid["sad"] - 0.5).abs() < 1e-12);
    assert_eq!(spec.at(100.0)["sad"], 1.0);
}

#[test]
fn settings_errors() {
    let cases: &[(&str, &[&str])] = &[
        (r#""emotion": "happy""#, &["emotion", "must be weights"]),
        (
            r#""emotion": {"happy": "lots"}"#,
            &["emotion", "invalid type"],
        ),
        (r#""emotion": []"#, &["list of keys is empty"]),
        (
            r#""emotion": [{"frame": 5, "weights": {}}, {"frame": 5, "weights": {}}]"#,
            &["out of frame order or duplicate"],
        ),
        (r#""emotion": {"happy": -0.5}"#, &["negative"]),
        (r#""manner": """#, &["manner is empty"]),
        (
            r#""filters": {"rate": 0}"#,
            &["filters.rate is 0; it must be 1 to 10000"],
        ),
        (
            r#""filters": {"tangent": "wobbly"}"#,
            &["filters.tangent", "unknown variant"],
        ),
        (
            r#""filters": {"value": {"min": 1, "max": 0}}"#,
            &["min 1 is above", "max 0"],
        ),
        (
            r#""smooth": {"mouth": -1}"#,
            &["smooth[\"mouth\"] is negative"],
        ),
        (
            r#""key_density": 0"#,
            &["key_density is 0; it must be above 0"],
        ),
        (r#""stepped": 0"#, &["stepped is 0; it must be 1 to 10000"]),
        // Hostile sizes: each would have allocated gigabytes downstream.
        (
            r#""smooth": {"mouth": 1e12}"#,
            &[
                "smooth[\"mouth\"] is 1000000000000 frames",
                "at most 100 frames",
            ],
        ),
        (r#""key_density": 1e9"#, &["key_density is 1000000000"]),
        (r#""stepped": 4000000000"#, &["stepped is 4000000000"]),
        (
            r#""filters": {"rate": 100000}"#,
            &["filters.rate is 100000"],
        ),
        (
            r#""emotion": [{"frame": 1e300, "weights": {}}]"#,
            &["emotion[0].frame", "beyond"],
        ),
        (r#""stepped": -2"#, &["stepped", "invalid value"]),
    ];
    for (body, fragments) in cases {
        let text = format!(r#"{{"format": "audio2rig-settings", "version": 1, {body}}}"#);
        assert_err(
            settings::from_str(&text, "in/take.json"),
            "in/take.json",
            fragments,
        );
    }
    assert_err(
        settings::from_str(
            r#"{"format": "audio2rig-settings", "version": 7}"#,
            "in/take.json",
        ),
        "in/take.json",
        &["written by a newer audio2rig"],
    );
}

/// Units and curve types are optional fields: a file without them (older publishes and results)
/// reads as before; with them they must be Maya's names and name the file's channels.
#[test]
fn units_and_curve_types_are_optional_and_checked() {
    let old = r#"{"format": "audio2rig-anim", "version": 1, "fps": 24, "start_frame": 1,
        "end_frame": 2, "channels": [{"name": "jaw_ctrl.translateY", "samples": [0, 1]}]}"#;
    let a = anim::from_str(old, "old/anim.json").unwrap();
    assert_eq!(a.units, None);
    assert_eq!(a.curve_type("jaw_ctrl.translateY"), CurveType::Linear); // the guess
    let text = String::from_utf8(anim::to_vec(&sample_anim()).unwrap()).unwrap();
    assert!(
        text.contains(r#""units":{"linear":"m","angular":"deg"}"#),
        "{text}"
    );
    assert!(
        text.contains(r#""brow_ctrl.rotateZ":"animCurveTA""#),
        "{text}"
    );
    let back = anim::from_str(&text, "a.json").unwrap();
    assert_eq!(back, sample_anim());
    assert_eq!(
        back.curve_type("FgBlendShape.mouth_funnel_dl"),
        CurveType::Unitless
    );
    let with = |extra: &str| old.replace(r#""channels""#, &format!("{extra}, \"channels\""));
    assert_err(
        anim::from_str(
            &with(r#""units": {"linear": "furlong", "angular": "deg"}"#),
            "x/anim.json",
        ),
        "x/anim.json",
        &["units.linear \"furlong\""],
    );
    assert_err(
        anim::from_str(
            &with(r#""curve_types": {"head.rx": "animCurveTA"}"#),
            "x/anim.json",
        ),
        "x/anim.json",
        &["curve_types names \"head.rx\""],
    );
    assert_err(
        anim::from_str(
            &with(r#""curve_types": {"jaw_ctrl.translateY": "animCurveXY"}"#),
            "x/anim.json",
        ),
        "x/anim.json",
        &["animCurveXY"],
    );
    let mut k = sample_keys();
    k.result_version = Some(0);
    assert_err(keys::to_vec(&k), "", &["result_version must be 1 or more"]);
    let text = String::from_utf8(keys::to_vec(&sample_keys()).unwrap()).unwrap();
    assert_eq!(keys::from_str(&text, "k.json").unwrap(), sample_keys());
}
