//! The Live Link Face CSV reader: header spellings, timecodes, dropped frames, errors, and the real
//! captures where ../shared/data exists.

use std::path::{Path, PathBuf};

use audio2rig_core::formats::livelink::{self, Dropped, Timecode};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/formats")
        .join(name)
}

#[track_caller]
fn assert_err<T: std::fmt::Debug>(result: audio2rig_core::Result<T>, fragments: &[&str]) {
    let message = result.expect_err("expected an error").to_string();
    assert!(
        message.contains("cap.csv"),
        "message {message:?} does not name the file"
    );
    for f in fragments {
        assert!(
            message.contains(f),
            "message {message:?} does not say {f:?}"
        );
    }
}

#[test]
fn parses_timecodes() {
    let tc = Timecode::parse("19:16:29:35.273").unwrap();
    assert_eq!(
        (tc.hours, tc.minutes, tc.seconds, tc.frames),
        (19, 16, 29, 35)
    );
    assert!((tc.subframe - 0.273).abs() < 1e-12);
    assert!(
        (tc.frame_number(60.0) - ((19.0 * 3600.0 + 16.0 * 60.0 + 29.0) * 60.0 + 35.273)).abs()
            < 1e-6
    );
    assert_eq!(Timecode::parse("01:02:03:04").unwrap().subframe, 0.0);
    for bad in [
        "19:16:29",
        "19:16:29:x",
        "19:61:00:00",
        "a:b:c:d",
        "19:16:29:35.",
        "19:16:29:35.2a",
    ] {
        assert!(Timecode::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn reads_the_fixture_with_a_dropped_frame() {
    // BlendShapeCount (capital S), CRLF, a trailing blank line, the subframe wrap between rows 1
    // and 2 (59.999 -> 01.001 is one frame), and two frames missing between rows 2 and 3.
    let cap = livelink::read(&fixture("livelink_dropped.csv")).unwrap();
    assert_eq!(cap.names, ["EyeBlinkLeft", "JawOpen", "HeadYaw"]);
    assert_eq!(cap.fps, 60.0);
    assert_eq!(cap.frames.len(), 4);
    assert_eq!(cap.frames[3], vec![0.6, 0.0, -0.06]);
    assert_eq!(cap.timecodes[2].seconds, 30);
    assert_eq!(
        cap.dropped,
        vec![Dropped {
            after_row: 2,
            missing: 2
        }]
    );
    assert_eq!(cap.dropped_frames(), 2);
    let dense = cap.dense_column(0);
    assert_eq!(dense.len(), 6);
    for (got, want) in dense.iter().zip([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]) {
        assert!((got - want).abs() < 1e-12, "{dense:?}");
    }
}

const HEADER: &str = "Timecode,BlendshapeCount,EyeBlinkLeft,JawOpen\n";

fn parse(body: &str) -> audio2rig_core::Result<livelink::LiveLinkCsv> {
    livelink::from_str(&format!("{HEADER}{body}"), Path::new("takes/cap.csv"), 60.0)
}

#[test]
fn errors_name_the_file_line_and_problem() {
    assert_err(livelink::from_str("", "cap.csv", 60.0), &["empty file"]);
    assert_err(
        livelink::from_str("frame,a,b\n1,2,3\n", "cap.csv", 60.0),
        &["not a Live Link Face CSV"],
    );
    assert_err(parse(""), &["no frames"]);
    assert_err(
        parse("00:00:00:01.000,2,0.1\n"),
        &["line 2", "3 fields, the header has 4"],
    );
    assert_err(
        parse("00:00:00:01.000,2,0.1,abc\n"),
        &["line 2", "JawOpen is \"abc\""],
    );
    assert_err(
        parse("00:00:00:01.000,2,0.1,NaN\n"),
        &["line 2", "JawOpen is NaN"],
    );
    assert_err(
        parse("00:00:00:01.000,2,0.1,inf\n"),
        &["line 2", "JawOpen is infinite"],
    );
    assert_err(
        parse("00:00:00:01.000,2,0.1,1e400\n"),
        &["line 2", "JawOpen is infinite"],
    );
    assert_err(
        parse("00:00:00:xx.000,2,0.1,0.2\n"),
        &["line 2", "bad timecode"],
    );
    assert_err(
        parse("00:00:00:75.000,2,0.1,0.2\n"),
        &["line 2", "frame 75 at 60 fps"],
    );
    assert_err(
        parse("00:00:00:01.000,two,0.1,0.2\n"),
        &["BlendshapeCount \"two\""],
    );
    assert_err(
        parse("00:00:00:05.000,2,0.1,0.2\n00:00:00:04.000,2,0.1,0.2\n"),
        &["line 3", "not consecutive"],
    );
    assert_err(
        parse("00:00:00:05.000,2,0.1,0.2\n00:00:00:05.000,2,0.1,0.2\n"),
        &["line 3", "not consecutive"],
    );
    assert_err(
        livelink::from_str("Timecode,BlendshapeCount,A,A\n", "cap.csv", 60.0),
        &["\"A\" appears twice"],
    );
    assert_err(
        livelink::read(Path::new("/nonexistent/cap.csv")),
        &["No such file"],
    );
}

#[test]
fn a_capture_across_midnight_is_consecutive() {
    let cap = parse("23:59:59:59.000,2,0.1,0.2\n00:00:00:00.000,2,0.1,0.2\n").unwrap();
    assert!(cap.dropped.is_empty());
}

#[test]
fn reads_the_real_captures() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/livelink");
    if !dir.exists() {
        eprintln!("skipped: no Live Link data at {}", dir.display());
        return;
    }
    let mut files = 0;
    for emotion in ["angry", "fearful", "sad"] {
        for entry in std::fs::read_dir(dir.join(emotion)).unwrap() {
            let path = entry.unwrap().path();
            let cap = livelink::read(&path).unwrap();
            assert_eq!(cap.names.len(), 61, "{}", path.display());
            assert_eq!(cap.names[0], "EyeBlinkLeft");
            assert_eq!(cap.names[60], "RightEyeRoll");
            assert!(
                cap.frames.len() > 1800,
                "{}: {}",
                path.display(),
                cap.frames.len()
            );
            // The subframe drift makes FF skip now and then; none of these dropped a frame.
            assert_eq!(
                cap.dropped_frames(),
                0,
                "{}: {:?}",
                path.display(),
                cap.dropped
            );
            files += 1;
        }
    }
    assert_eq!(files, 6);
}
