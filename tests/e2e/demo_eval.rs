//! The demo and the eval harness through the real binary, on a synthetic show in a temp folder.

use std::path::Path;

use audio2rig_core::formats::{anim, keys};
use audio2rig_tests::run_ok;

/// The demo runs the product's loop on a synthetic show: the daemon starts, the shots are
/// published, the first model trains (tiny networks here), a dropped WAV of a shot it never heard
/// is keyed, status is shown, the daemon stops; the key file is scored beside the baselines. It
/// says the data is synthetic.
#[test]
fn demo_runs_end_to_end_and_says_it_is_synthetic() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let output = run_ok(&["demo", "--quick", "--quiet", "--out", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("SYNTHETIC"), "{stdout}");
    assert!(stdout.contains("ridge"), "{stdout}");
    assert!(stdout.contains("sh060.keys.json"), "{stdout}");
    for step in [
        "1. the daemon starts",
        "2. an animator publishes 5 finished shots",
        "model synthetic_sam v1 is active",
        "3. the animator drops a line",
        "audio2rig status:",
        "5. the daemon stops",
        "worst fold",
    ] {
        assert!(stdout.contains(step), "no {step:?} in {stdout}");
    }
    let plots: Vec<_> = std::fs::read_dir(out.join("plots")).unwrap().collect();
    assert!(
        plots.len() >= 2,
        "the demo draws the eval and the fold plots"
    );
    assert!(out.join("plots/cv.png").is_file());
    // A real key file on the model's channels, sparse, covering the held-out shot.
    let file = keys::read(&out.join("show/sq010/sh060/audio2rig/out/sh060.keys.json")).unwrap();
    let truth =
        anim::read(&out.join("heldout/sq010/sh060/publish/anim/synthetic_sam/v001/anim.json"))
            .unwrap();
    assert_eq!(file.start_frame, truth.start_frame);
    assert!((file.end_frame - truth.end_frame).abs() <= 1);
    assert!(
        file.channels
            .iter()
            .any(|c| c.name == "jaw_ctrl.translateY")
    );
    let frames = (file.end_frame - file.start_frame + 1) as usize;
    for c in &file.channels {
        assert!(
            c.keys.len() >= 2 && c.keys.len() < frames,
            "{}: {} keys",
            c.name,
            c.keys.len()
        );
    }
    // The eyelid the audio does not carry holds the emotion pose: a key at each end.
    let lid = file
        .channels
        .iter()
        .find(|c| c.name == "eye_ctrl.lid")
        .unwrap();
    assert_eq!(lid.keys.len(), 2, "{:?}", lid.keys);
    assert!(out.join("synthetic_sam.a2r").is_file());

    // Unbounded sizes from the command line are clear errors, before any allocation.
    let wav = out.join("heldout/sq010/sh060/publish/anim/synthetic_sam/v001/audio.wav");
    let model = out.join("synthetic_sam.a2r");
    let x = dir.path().join("x.keys.json");
    let infer = |extra: &[&str]| -> Vec<String> {
        [
            "infer",
            "--model",
            model.to_str().unwrap(),
            "--wav",
            wav.to_str().unwrap(),
        ]
        .into_iter()
        .chain(["-o", x.to_str().unwrap()])
        .chain(extra.iter().copied())
        .map(String::from)
        .collect()
    };
    let refused_args = infer(&["--frames", "999999999999"]);
    let refused =
        audio2rig_tests::run(&refused_args.iter().map(String::as_str).collect::<Vec<_>>());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("--frames is 999999999999, more than 24 h"),
        "{stderr}"
    );
    // A WAV shorter than one frame is refused with its name and length.
    let blip = dir.path().join("blip.wav");
    audio2rig_core::audio::write_wav(&blip, &[0.1; 10], 16_000).unwrap();
    let mut blip_args = infer(&[]);
    blip_args[4] = blip.to_str().unwrap().to_string();
    let refused = audio2rig_tests::run(&blip_args.iter().map(String::as_str).collect::<Vec<_>>());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("blip.wav: not a usable WAV file: the audio lasts 0.6 ms, shorter than one animation frame"),
        "{stderr}"
    );
    // `infer --anim` writes the .anim and, beside it, the .mel that selects its nodes.
    let anim_args = infer(&["--anim"]);
    audio2rig_tests::run_ok(&anim_args.iter().map(String::as_str).collect::<Vec<_>>());
    let mel = std::fs::read_to_string(dir.path().join("x.mel")).unwrap();
    assert!(
        dir.path().join("x.anim").is_file()
            && mel.contains("\"jaw_ctrl\"")
            && mel.contains("x.anim"),
        "{mel}"
    );
    // In the units and curve types the character's publishes record.
    assert_eq!(file.units, truth.units);
    assert!(truth.units.is_some());
    let text =
        std::fs::read_to_string(out.join("show/sq010/sh060/audio2rig/out/sh060.anim")).unwrap();
    assert!(text.contains("linearUnit cm;\nangularUnit deg;"), "{text}");
    assert!(text.contains("anim translate.translateY translateY jaw_ctrl"));
    assert_anim_draws_the_key_file(&text, &file);
}

/// Reads an .anim as Maya does, independently of the project's reader: values in the header's
/// units, every `fixed` tangent's angle in UI units (frames, those value units), so the slope per
/// frame is `tan(angle)` (the angle in the header's angularUnit); then draws each curve (Hermite
/// between keys, held outside) at every frame and compares it with the key file's curves.
fn assert_anim_draws_the_key_file(text: &str, file: &keys::KeyFile) {
    let header = |word: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{word} ")))
            .map(|v| v.trim_end_matches(';').to_string())
    };
    let rad_per_angle = match header("angularUnit").as_deref() {
        Some("deg") | None => std::f64::consts::PI / 180.0,
        Some("rad") => 1.0,
        Some(other) => panic!("angular unit {other}"),
    };
    let mut curves: Vec<(String, Vec<[f64; 4]>)> = Vec::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let Some(rest) = line.strip_prefix("anim ") else {
            continue;
        };
        let words: Vec<&str> = rest.trim_end_matches(';').split_whitespace().collect();
        let name = format!("{}.{}", words[2], words[1]);
        let mut keys = Vec::new();
        for l in lines.by_ref() {
            let l = l.trim();
            if l == "}" {
                break;
            }
            let w: Vec<&str> = l.trim_end_matches(';').split_whitespace().collect();
            if w.len() == 11 && w[2] == "fixed" && w[3] == "fixed" {
                let n = |i: usize| w[i].parse::<f64>().unwrap();
                let slope = |angle: f64| (angle * rad_per_angle).tan();
                keys.push([n(0), n(1), slope(n(7)), slope(n(9))]);
            }
        }
        curves.push((name, keys));
    }
    assert_eq!(curves.len(), file.channels.len());
    let draw = |keys: &[[f64; 4]], f: f64| -> f64 {
        if f <= keys[0][0] {
            return keys[0][1];
        }
        let last = keys[keys.len() - 1];
        if f >= last[0] {
            return last[1];
        }
        let i = keys.iter().rposition(|k| k[0] <= f).unwrap();
        let (a, b) = (keys[i], keys[i + 1]);
        let h = b[0] - a[0];
        let t = (f - a[0]) / h;
        let (t2, t3) = (t * t, t * t * t);
        (2.0 * t3 - 3.0 * t2 + 1.0) * a[1]
            + (t3 - 2.0 * t2 + t) * h * a[3]
            + (-2.0 * t3 + 3.0 * t2) * b[1]
            + (t3 - t2) * h * b[2]
    };
    let count = (file.end_frame - file.start_frame + 1) as usize;
    for ((name, keys), channel) in curves.iter().zip(&file.channels) {
        assert_eq!(name, &channel.name);
        let want = audio2rig_core::curve::sample(&channel.keys, file.start_frame as f64, count);
        let (lo, hi) = want
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let range = (hi - lo).max(1e-9);
        let worst = (0..count)
            .map(|i| (draw(keys, file.start_frame as f64 + i as f64) - want[i]).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-3 * range,
            "{name}: Maya would draw the .anim up to {worst} off the key file (range {range})"
        );
    }
}

/// A key file holding the held-out truth scores skill 1; the ridge baseline beats the mean pose
/// on the synthetic character (its mouth follows the audio by construction).
#[test]
fn eval_scores_a_key_file_beside_the_baselines() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    run_ok(&["demo", "--quick", "--quiet", "--out", out.to_str().unwrap()]);
    let show = out.join("show/sq010");
    let test = out.join("heldout/sq010/sh060/publish/anim/synthetic_sam/v001");
    let truth = anim::read(&test.join("anim.json")).unwrap();
    let perfect = dir.path().join("perfect.keys.json");
    write_truth_as_keys(&truth, &perfect);
    let train: Vec<String> = ["sh010", "sh020", "sh030", "sh040", "sh050"]
        .iter()
        .map(|s| show.join(s).display().to_string())
        .collect();
    let mut args = vec![
        "eval",
        "--json",
        "--test",
        test.to_str().unwrap(),
        "--pred",
        perfect.to_str().unwrap(),
    ];
    args.push("--train");
    args.extend(train.iter().map(String::as_str));
    let output = run_ok(&args);
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let skill = |name: &str| {
        report["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("no candidate {name} in {report}"))["overall"]["skill"]
            .as_f64()
            .unwrap()
    };
    assert!((skill("perfect.keys.json") - 1.0).abs() < 1e-9);
    assert!(skill("mean pose").abs() < 0.05);
    assert!(skill("ridge") > 0.3, "ridge skill {}", skill("ridge"));
    // One training publish: ridge fits its first half and chooses the penalty on the second.
    let one = [
        "eval",
        "--json",
        "--test",
        test.to_str().unwrap(),
        "--train",
        &train[0],
    ];
    let report: serde_json::Value = serde_json::from_slice(&run_ok(&one).stdout).unwrap();
    let trained_on: Vec<&str> = (report["train"].as_array().unwrap().iter())
        .map(|t| t.as_str().unwrap())
        .collect();
    assert!(
        trained_on.len() == 2
            && trained_on.iter().all(|t| t.contains("sh010/"))
            && trained_on[1].ends_with(" [2/2]"),
        "{trained_on:?}"
    );
    let ridge = report["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "ridge");
    let ridge = ridge.unwrap()["overall"]["skill"].as_f64().unwrap();
    eprintln!("ridge on one training publish: skill {ridge}");
    assert!(ridge > 0.1, "ridge on one publish: skill {ridge}");
}

fn write_truth_as_keys(truth: &anim::Anim, path: &Path) {
    let file = keys::KeyFile {
        fps: truth.fps,
        start_frame: truth.start_frame,
        end_frame: truth.end_frame,
        character: "synthetic_sam".into(),
        model: keys::ModelRef {
            id: "truth".into(),
            version: 0,
        },
        audio: keys::AudioRef {
            sha256: "0".repeat(64),
        },
        settings: Default::default(),
        channels: truth
            .channels
            .iter()
            .map(|c| keys::KeyChannel {
                name: c.name.clone(),
                part: "all".into(),
                keys: c.keys.clone(),
            })
            .collect(),
        units: None,
        curve_types: Default::default(),
        emotions: Vec::new(),
        result_version: None,
        notes: Vec::new(),
    };
    keys::write(path, &file).unwrap();
}
