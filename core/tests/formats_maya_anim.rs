//! Maya .anim: writing key files, reading animImportExport's layout, tangent conversion, errors.

use std::path::{Path, PathBuf};

use audio2rig_core::curve::Key;
use audio2rig_core::formats::keys::{AudioRef, KeyChannel, KeyFile, ModelRef};
use audio2rig_core::formats::maya_anim::{self, MayaAnim, Output, WriteOptions};
use audio2rig_core::formats::settings::Settings;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/formats")
        .join(name)
}

fn key_file(fps: f64) -> KeyFile {
    KeyFile {
        fps,
        start_frame: 0,
        end_frame: 100,
        character: "shirley".into(),
        model: ModelRef {
            id: "m".into(),
            version: 1,
        },
        audio: AudioRef {
            sha256: "d".repeat(64),
        },
        settings: Settings::default(),
        channels: vec![
            KeyChannel {
                name: "FgBlendShape.mouth_funnel_dl".into(),
                part: "mouth".into(),
                keys: vec![
                    Key {
                        frame: 0.0,
                        value: 0.0,
                        in_slope: 0.0,
                        out_slope: 0.0,
                    },
                    Key {
                        frame: 12.0,
                        value: 0.31,
                        in_slope: 0.02,
                        out_slope: 0.02,
                    },
                    Key {
                        frame: 17.5,
                        value: 0.123456789,
                        in_slope: -0.0375,
                        out_slope: 0.8,
                    },
                    Key {
                        frame: 40.0,
                        value: 1e-9,
                        in_slope: -3.5,
                        out_slope: 120.0,
                    },
                ],
            },
            KeyChannel {
                name: "jaw_ctrl.translateY".into(),
                part: "mouth".into(),
                keys: vec![Key {
                    frame: 3.0,
                    value: -1.25,
                    in_slope: 0.1,
                    out_slope: 0.1,
                }],
            },
            KeyChannel {
                name: "FgBlendShape.tongue_d".into(),
                part: "tongue".into(),
                keys: vec![Key {
                    frame: 5.0,
                    value: 0.5,
                    in_slope: 0.0,
                    out_slope: 0.0,
                }],
            },
        ],
        units: None,
        curve_types: Default::default(),
        emotions: Vec::new(),
        result_version: None,
        notes: Vec::new(),
    }
}

#[test]
fn writes_animimportexport_layout() {
    let anim = MayaAnim::from_key_file(&key_file(30.0), &WriteOptions::default()).unwrap();
    let text = maya_anim::to_string(&anim).unwrap();
    let expected_start = "animVersion 1.1;\nmayaVersion 2024;\ntimeUnit ntsc;\nlinearUnit cm;\nangularUnit deg;\n\
                          startTime 0;\nendTime 100;\nanim mouth_funnel_dl mouth_funnel_dl FgBlendShape 0 0 0;\n\
                          animData {\n  input time;\n  output unitless;\n  weighted 0;\n  preInfinity constant;\n  \
                          postInfinity constant;\n  keys {\n    0 0 fixed fixed 1 0 0 0 1 0 1;\n";
    assert!(text.starts_with(expected_start), "{text}");
    // atan(0.02) = 1.1457...°: the angle is per frame, whatever the frame rate.
    assert!(
        text.contains("    12 0.31 fixed fixed 1 0 0 1.1457628381751035 1 1.1457628381751035 1;\n"),
        "{text}"
    );
    // Unequal slopes unlock the tangents.
    assert!(
        text.contains("    17.5 0.123456789 fixed fixed 0 0 0 "),
        "{text}"
    );
    // translateY under its compound, on its own row; the second blendshape is attribute 1 of row 0.
    assert!(text.contains("anim translate.translateY translateY jaw_ctrl 1 0 0;\nanimData {\n  input time;\n  output linear;"));
    assert!(text.contains("anim tongue_d tongue_d FgBlendShape 0 0 1;"));
    assert!(text.ends_with("  }\n}\n"));
}

#[test]
fn key_files_round_trip_within_1e6() {
    for fps in [24.0, 30.0, 60.0, 23.976] {
        let keys = key_file(fps);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("take.anim");
        maya_anim::write_keys(&path, &keys).unwrap();
        let back = maya_anim::read(&path).unwrap();
        assert_eq!(back.fps, fps);
        assert_eq!(back.curves.len(), keys.channels.len());
        for channel in &keys.channels {
            // A node's curves are written together: match them by name.
            let curve = back
                .curves
                .iter()
                .find(|c| c.channel_name() == channel.name)
                .unwrap();
            assert!(!curve.weighted);
            assert_eq!(curve.keys.len(), channel.keys.len());
            for (a, b) in curve.keys.iter().zip(&channel.keys) {
                for (x, y) in [
                    (a.frame, b.frame),
                    (a.value, b.value),
                    (a.in_slope, b.in_slope),
                    (a.out_slope, b.out_slope),
                ] {
                    assert!(
                        (x - y).abs() <= 1e-6 * y.abs().max(1.0),
                        "{fps} fps {}: {a:?} vs {b:?}",
                        channel.name
                    );
                }
            }
        }
        // And into an anim.
        let anim = back.to_anim(&path).unwrap();
        assert_eq!((anim.start_frame, anim.end_frame), (0, 100));
        assert_eq!(anim.channels[2].name, "jaw_ctrl.translateY");
    }
}

#[test]
fn reads_the_fixture_with_every_tangent_kind() {
    let anim = maya_anim::read(&fixture("face.anim")).unwrap();
    assert_eq!(anim.fps, 30.0);
    assert_eq!(anim.time_unit, "ntsc");
    assert_eq!((anim.start_time, anim.end_time), (Some(0.0), Some(48.0)));
    assert_eq!(anim.curves.len(), 3);

    let funnel = &anim.curves[0];
    assert_eq!(funnel.channel_name(), "FgBlendShape.mouth_funnel_dl");
    assert_eq!(funnel.output, Output::Unitless);
    assert!((funnel.keys[1].in_slope - 0.02).abs() < 1e-12);
    // -45° is -1 per frame (at any frame rate).
    assert!((funnel.keys[2].in_slope + 1.0).abs() < 1e-12);
    assert_eq!(funnel.keys[2].out_slope, 0.0);

    let jaw = &anim.curves[1];
    assert_eq!(jaw.keys[0].out_slope, 0.1); // linear: the secant (1 - 0) / 10
    assert_eq!(jaw.keys[1].in_slope, 0.0); // flat
    assert_eq!(jaw.keys[2].out_slope, 0.0); // step

    let ty = &anim.curves[2];
    assert_eq!(ty.node, "jaw_ctrl");
    assert_eq!(ty.attribute, "translate.translateY");
    assert_eq!(ty.output, Output::Linear);
    assert!((ty.keys[0].out_slope - 2.0 / 24.0).abs() < 1e-12); // spline end: one-sided secant
    assert_eq!(ty.keys[1].in_slope, 0.0); // auto at a maximum: flat
    assert_eq!(ty.keys[2].out_slope, 0.0); // fixed 0°

    let as_anim = anim.to_anim("face.anim").unwrap();
    assert_eq!((as_anim.start_frame, as_anim.end_frame), (0, 48));
    assert_eq!(as_anim.channels.len(), 3);
}

#[test]
fn time_units() {
    assert_eq!(maya_anim::time_unit_for(24.0).unwrap(), "film");
    assert_eq!(maya_anim::time_unit_for(60.0).unwrap(), "ntscf");
    assert_eq!(maya_anim::time_unit_for(120.0).unwrap(), "120fps");
    assert_eq!(maya_anim::time_unit_for(29.97).unwrap(), "29.97fps");
    assert!(maya_anim::time_unit_for(33.3).is_err());
    assert_eq!(maya_anim::fps_for("pal"), Some(25.0));
    assert_eq!(maya_anim::fps_for("23.976fps"), Some(23.976));
    assert_eq!(maya_anim::fps_for("29.97df"), Some(29.97));
    assert_eq!(maya_anim::fps_for("sec"), None);
}

const HEAD: &str = "animVersion 1.1;\nmayaVersion 2024;\ntimeUnit film;\n";

fn curve(keys: &str) -> String {
    format!(
        "{HEAD}anim a a node 0 0 0;\nanimData {{\n  input time;\n  output unitless;\n  weighted 0;\n  keys {{\n{keys}\n  }}\n}}\n"
    )
}

#[track_caller]
fn assert_err(text: &str, fragments: &[&str]) {
    let message = maya_anim::from_str(text, Path::new("out/take.anim"))
        .expect_err("expected an error")
        .to_string();
    assert!(
        message.contains("out/take.anim"),
        "{message:?} does not name the file"
    );
    for f in fragments {
        assert!(message.contains(f), "{message:?} does not say {f:?}");
    }
}

#[test]
fn errors_name_the_file_line_and_problem() {
    assert_err("", &["no animVersion"]);
    assert_err("animVersion 1.1;\nmayaVersion 2024;\n", &["no timeUnit"]);
    assert_err(
        "animVersion 3.0;\ntimeUnit film;\n",
        &["newer than this reader"],
    );
    assert_err("atomVersion 1.0;\n", &["an .atom file"]);
    assert_err(
        &curve("0 0 fixed fixed 1 0 0 0 1;").replace("film", "sec"),
        &["timeUnit \"sec\" is not a frame rate"],
    );
    assert_err(
        &curve("0 0 fixed fixed 1 0 0 0 1;"),
        &["line 10", "expected 11"],
    );
    assert_err(
        &curve("0 0 auto auto 1 0;"),
        &["line 10", "expected at least 7"],
    );
    assert_err(
        &curve("0 zero auto auto 1 0 0;"),
        &["line 10", "value \"zero\" is not a number"],
    );
    assert_err(
        &curve("0 nan auto auto 1 0 0;"),
        &["line 10", "value is NaN"],
    );
    assert_err(
        &curve("0 1e999 auto auto 1 0 0;"),
        &["line 10", "value is infinite"],
    );
    assert_err(
        &curve("0 0 wiggly auto 1 0 0;"),
        &["unknown tangent type \"wiggly\""],
    );
    assert_err(
        &curve("5 0 auto auto 1 0 0;\n3 0 auto auto 1 0 0;"),
        &["out of frame order"],
    );
    assert_err(
        &curve("5 0 auto auto 1 0 0;\n5 1 auto auto 1 0 0;"),
        &["duplicate frame"],
    );
    assert_err(
        &curve("0 0 auto auto 1 0 0;").replace("input time", "input unitless"),
        &["driven keys"],
    );
    assert_err(&format!("{HEAD}anim a b;\n"), &["bad anim line"]);
    assert_err(
        &format!("{HEAD}animData {{\n}}\n"),
        &["animData without an anim line"],
    );
    assert_err(
        &curve("0 0 auto auto 1 0 0;").replace("  }\n}\n", ""),
        &["ends inside"],
    );
    let twice = curve("0 0 auto auto 1 0 0;");
    assert_err(
        &format!("{twice}{}", twice.trim_start_matches(HEAD)),
        &["\"node.a\" appears twice"],
    );
}

#[test]
fn the_writer_refuses_bad_curves() {
    let mut keys = key_file(24.0);
    keys.channels[0].keys[1].in_slope = f64::NAN;
    let message = maya_anim::write_keys(Path::new("/tmp/none/x.anim"), &keys)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("x.anim") && message.contains("is NaN"),
        "{message}"
    );
    let mut keys = key_file(33.3);
    keys.channels.truncate(1);
    let message = maya_anim::write_keys(Path::new("/tmp/none/x.anim"), &keys)
        .unwrap_err()
        .to_string();
    assert!(message.contains("no time unit for 33.3 fps"), "{message}");
}

#[test]
fn dense_channels_export_a_key_per_frame() {
    use audio2rig_core::formats::anim::{Anim, AnimChannel};
    let anim = Anim {
        fps: 30.0,
        start_frame: 10,
        end_frame: 13,
        channels: vec![AnimChannel {
            name: "Fg.a".into(),
            keys: vec![],
            samples: vec![0.0, 1.0, 4.0, 9.0],
        }],
        units: None,
        curve_types: Default::default(),
    };
    let maya = MayaAnim::from_anim(&anim, &WriteOptions::default()).unwrap();
    let keys = &maya.curves[0].keys;
    assert_eq!(keys.len(), 4);
    assert_eq!((keys[0].frame, keys[0].out_slope), (10.0, 1.0));
    assert_eq!(keys[1].in_slope, 2.0);
    let text = maya_anim::to_string(&maya).unwrap();
    let back = maya_anim::from_str(&text, "x.anim").unwrap();
    assert!((back.curves[0].keys[2].in_slope - 4.0).abs() < 1e-9);
}

/// The documented anchors of Maya's tangent angle: a linear tangent rising one unit per frame
/// shows 45° at any frame rate (the angle is measured in UI units, time in frames); Maya's
/// internal vectors (`kix/kiy`, x in seconds) convert as `deg = atan(kiy / (kix * fps))`.
#[test]
fn tangent_angles_are_per_frame_at_any_frame_rate() {
    for fps in [24.0, 30.0, 60.0] {
        let mut keys = key_file(fps);
        keys.channels.truncate(1);
        keys.channels[0].keys = vec![
            Key {
                frame: 0.0,
                value: 0.0,
                in_slope: 1.0,
                out_slope: 1.0,
            },
            Key {
                frame: 10.0,
                value: 10.0,
                in_slope: 1.0,
                out_slope: -1.0,
            },
        ];
        let anim = MayaAnim::from_key_file(&keys, &WriteOptions::default()).unwrap();
        let text = maya_anim::to_string(&anim).unwrap();
        assert!(
            text.contains("    0 0 fixed fixed 1 0 0 45 1 45 1;\n"),
            "{fps}: {text}"
        );
        assert!(
            text.contains("    10 10 fixed fixed 0 0 0 45 1 -45 1;\n"),
            "{fps}: {text}"
        );
        let back = maya_anim::from_str(&text, "x.anim").unwrap();
        assert!((back.curves[0].keys[1].out_slope + 1.0).abs() < 1e-12);
        // A tangent vector of one key-frame: x = 1 / fps seconds, y = 1 unit.
        let (kix, kiy) = (1.0 / fps, 1.0);
        let deg = (kiy / (kix * fps)).atan().to_degrees();
        assert!((deg - 45.0).abs() < 1e-12);
        assert!((maya_anim::angle_to_slope(deg, 1.0) - 1.0).abs() < 1e-12);
    }
}

/// Rotations: values in degrees (the header's angularUnit), slopes in degrees per frame, and
/// the angle `atan(slope)` with no degrees-to-radians factor.
#[test]
fn rotate_curves_in_degrees() {
    let text = format!(
        "{HEAD}angularUnit deg;\nanim rotate.rotateZ rotateZ jaw_ctrl 0 0 0;\nanimData {{\n  input time;\n  output angular;\n  weighted 0;\n  keys {{\n    0 10 fixed fixed 1 0 0 45 1 45 1;\n    12 22 fixed fixed 1 0 0 0 1 0 1;\n  }}\n}}\n"
    );
    let anim = maya_anim::from_str(&text, "rot.anim").unwrap();
    let rot = &anim.curves[0];
    assert_eq!(rot.output, Output::Angular);
    assert!(
        (rot.keys[0].out_slope - 1.0).abs() < 1e-12,
        "{:?}",
        rot.keys[0]
    );
    // The same file with tangent angles in radians (`tangentAngleUnit rad`): pi/4 is 1 per frame.
    let rad = text.replace(
        "  weighted 0;\n",
        "  weighted 0;\n  tangentAngleUnit rad;\n",
    );
    let rad = rad.replace(
        "0 10 fixed fixed 1 0 0 45 1 45 1;",
        &format!(
            "0 10 fixed fixed 1 0 0 {a} 1 {a} 1;",
            a = std::f64::consts::FRAC_PI_4
        ),
    );
    let back = maya_anim::from_str(&rad, "rot.anim").unwrap();
    assert!((back.curves[0].keys[0].out_slope - 1.0).abs() < 1e-12);
}

/// The header's units and each curve's `output` come from the key file (the character's
/// publishes); the attribute-name guess is only for files that record none.
#[test]
fn units_and_curve_types_from_the_key_file() {
    use audio2rig_core::formats::units::{CurveType, Units};
    let mut keys = key_file(24.0);
    // A rig whose jaw control is a custom distance attribute, in metres and radians.
    keys.channels[2].name = "jaw_ctrl.open".into();
    keys.units = Some(Units {
        linear: "m".into(),
        angular: "rad".into(),
    });
    keys.curve_types
        .insert("jaw_ctrl.open".into(), CurveType::Linear);
    keys.curve_types
        .insert("jaw_ctrl.translateY".into(), CurveType::Unitless);
    let anim = MayaAnim::from_key_file(&keys, &WriteOptions::default()).unwrap();
    let text = maya_anim::to_string(&anim).unwrap();
    assert!(text.contains("linearUnit m;\nangularUnit rad;\n"), "{text}");
    let output_of = |node_attr: &str| {
        let at = text.find(node_attr).unwrap();
        text[at..].lines().nth(3).unwrap().trim().to_string()
    };
    assert_eq!(
        output_of("translate.translateY translateY jaw_ctrl"),
        "output unitless;"
    );
    assert_eq!(output_of("anim open open jaw_ctrl"), "output linear;");
    // Read back: the units and the types are in the anim it becomes.
    let back = maya_anim::from_str(&text, "x.anim")
        .unwrap()
        .to_anim("x.anim")
        .unwrap();
    assert_eq!(back.units, keys.units);
    assert_eq!(back.curve_type("jaw_ctrl.open"), CurveType::Linear);
    assert_eq!(back.curve_type("jaw_ctrl.translateY"), CurveType::Unitless);
    // The angle is written in the header's angular unit: atan(0.02) rad.
    assert!(
        text.contains(&format!("12 0.31 fixed fixed 1 0 0 {} 1", 0.02f64.atan())),
        "{text}"
    );
    // Without recorded types, the guess: translateY is a distance.
    let plain = maya_anim::to_string(
        &MayaAnim::from_key_file(&key_file(24.0), &WriteOptions::default()).unwrap(),
    )
    .unwrap();
    assert!(plain.contains("linearUnit cm;\nangularUnit deg;\n"));
    assert!(plain.contains("anim translate.translateY translateY jaw_ctrl 1 0 0;\nanimData {\n  input time;\n  output linear;"));
}

/// The selection snippet lists the nodes in the file's row order and refuses to select part
/// of them.
#[test]
fn selection_snippet_lists_the_rows_in_order() {
    let mut keys = key_file(30.0);
    // A node's curves are written together, in the order the node first appears.
    keys.channels.swap(1, 2);
    let anim = MayaAnim::from_key_file(&keys, &WriteOptions::default()).unwrap();
    let text = maya_anim::to_string(&anim).unwrap();
    let rows: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("anim "))
        .collect();
    assert_eq!(
        rows,
        [
            "mouth_funnel_dl mouth_funnel_dl FgBlendShape 0 0 0;",
            "tongue_d tongue_d FgBlendShape 0 0 1;",
            "translate.translateY translateY jaw_ctrl 1 0 0;",
        ]
    );
    let mel = maya_anim::selection_mel(&anim, "line1.anim");
    assert!(
        mel.contains(r#"string $audio2rigNodes[] = {"FgBlendShape", "jaw_ctrl"};"#),
        "{mel}"
    );
    assert!(mel.contains("error (") && mel.contains("select -replace $audio2rigSelect;"));
    assert!(mel.contains(r#"file -import -type "animImport" "line1.anim""#));
}
