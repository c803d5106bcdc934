//! The local API: health, status, preview (path or bytes) answering keys, paths outside the roots
//! (also through a symlink) refused, Prometheus metrics that parse; `audio2rig status` prints the
//! same status.

use std::time::Duration;

use audio2rig_core::formats::keys;
use audio2rig_tests::daemon::{DaemonProc, Show, models, wait_for};
use audio2rig_tests::run_ok;

#[test]
fn api_previews_refuses_outside_paths_and_serves_metrics() {
    let show = Show::new();
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    let d = DaemonProc::start(&show.config);
    let (code, body) = d.get("/health");
    assert_eq!((code, body.contains("ok")), (200, true), "{body}");
    wait_for("a first model", Duration::from_secs(180), Some(&d), || {
        models(&d, "sam").0.is_some()
    });

    // Preview by path (a WAV inside the roots), with settings.
    let wav = show.drop_dir("sq010", "sh010").join("preview_src.wav");
    let inside = show.root.join("sq010/sh010/preview.wav");
    std::fs::write(&inside, show.wav_bytes(3, 10.0)).unwrap();
    let req = serde_json::json!({
        "path": inside,
        "settings": {"key_density": 0.5, "smooth": {"mouth": 2.0}},
    });
    let (code, body) = d.post("/preview", "application/json", req.to_string().as_bytes());
    assert_eq!(code, 200, "{body}");
    let k = keys::from_str(&body, "preview").expect("keys");
    assert_eq!(k.character, "sam", "the shot's only published character");
    assert!(k.end_frame >= 239, "10 s at 24 fps: {}", k.end_frame);
    let _ = wav;

    // Preview by bytes.
    let bytes = show.wav_bytes(4, 2.0);
    let (code, body) = d.post("/preview?character=sam", "audio/wav", &bytes);
    assert_eq!(code, 200, "{body}");
    keys::from_str(&body, "preview").expect("keys");

    // Outside the roots: refused, also through a symlink inside a root.
    let outside = show.dir.path().join("outside.wav");
    std::fs::write(&outside, &bytes).unwrap();
    let req = serde_json::json!({"path": outside, "character": "sam"});
    let (code, body) = d.post("/preview", "application/json", req.to_string().as_bytes());
    assert_eq!(code, 403, "{body}");
    let link = show.root.join("sq010/sh010/link.wav");
    std::os::unix::fs::symlink(&outside, &link).unwrap();
    let req = serde_json::json!({"path": link, "character": "sam"});
    let (code, body) = d.post("/preview", "application/json", req.to_string().as_bytes());
    assert_eq!(code, 403, "a symlink escaping the root: {body}");
    let req =
        serde_json::json!({"path": show.root.join("sq010/../../outside.wav"), "character": "sam"});
    let (code, _) = d.post("/preview", "application/json", req.to_string().as_bytes());
    assert_eq!(code, 403, "a .. escaping the root");
    let (code, _) = d.post("/preview", "application/json", b"{not json");
    assert_eq!(code, 400);
    let (code, _) = d.post("/preview?character=sam", "audio/wav", b"RIFFjunk");
    assert_eq!(code, 422);

    // Results of a shot.
    show.drop_wav("sq010", "sh020", "r1", 6, 2.0);
    let out = show.keys_path("sq010", "sh020", "r1");
    wait_for("r1.keys.json", Duration::from_secs(60), Some(&d), || {
        out.exists()
    });
    let (code, body) = d.get("/results/sq010/sh020");
    assert_eq!(code, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["keys"][0]["name"], "r1", "{v}");
    let (code, _) = d.get("/results/sq010/..");
    assert_ne!(code, 200);

    // Metrics: every sample line is `name{labels} value` with a number.
    let (code, body) = d.get("/metrics");
    assert_eq!(code, 200);
    let mut samples = 0;
    for line in body
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let (name, value) = line.rsplit_once(' ').unwrap_or_else(|| panic!("{line}"));
        assert!(
            name.chars().next().unwrap().is_ascii_alphabetic(),
            "metric name {name:?}"
        );
        value
            .parse::<f64>()
            .unwrap_or_else(|_| panic!("not a number in {line:?}"));
        samples += 1;
    }
    assert!(samples > 20, "{body}");
    assert!(body.contains("audio2rig_previews_total 2"), "{body}");
    assert!(body.contains("audio2rig_queue_jobs{kind=\"infer\",state=\"pending\"}"));

    // Status: the API and the command agree.
    let (code, body) = d.get("/status");
    assert_eq!(code, 200);
    let status: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert!(status["daemon"]["pid"].as_u64().is_some());
    let out = run_ok(&["status", "--config", show.config.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("daemon: running") && text.contains("sam"),
        "{text}"
    );
    drop(d);
    let out = run_ok(&["status", "--config", show.config.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("not running") && text.contains("v1 active"),
        "{text}"
    );
}

/// A bad config stops the daemon at once with an error naming the file and the key.
#[test]
fn a_bad_config_names_the_key_and_the_file() {
    let show = Show::with_config(
        &audio2rig_tests::daemon::quick_config("")
            .replace("backend = \"native\"", "backend = \"inotify\""),
    );
    let out = audio2rig_tests::run(&["daemon", "--config", show.config.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("watcher.backend") && err.contains("daemon.toml"),
        "{err}"
    );
    let show = Show::with_config("roots = [\"show\"]\n[api]\naddress = \"0.0.0.0:7450\"\n");
    let out = audio2rig_tests::run(&["daemon", "--config", show.config.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("api.address"),
        "{err}"
    );
}

/// `--log-json` writes JSON lines, and every job logs inside a `job` span with its id, kind, shot
/// and character.
#[test]
fn json_logs_carry_a_span_per_job() {
    let show = Show::new();
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    let d = DaemonProc::start_with(&show.config, &["--log-json"]);
    wait_for("a first model", Duration::from_secs(180), Some(&d), || {
        models(&d, "sam").0.is_some()
    });
    show.drop_wav("sq010", "sh010", "logged", 5, 2.0);
    let out = show.keys_path("sq010", "sh010", "logged");
    wait_for(
        "logged.keys.json",
        Duration::from_secs(60),
        Some(&d),
        || out.exists(),
    );
    std::thread::sleep(Duration::from_millis(300));
    let log = d.log();
    let events: Vec<serde_json::Value> = log
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert!(!events.is_empty(), "{log}");
    let written = events
        .iter()
        .find(|e| e["fields"]["message"] == "key file written")
        .unwrap_or_else(|| panic!("no key-file event in\n{log}"));
    let span = &written["span"];
    assert_eq!(span["name"], "job", "{written}");
    assert_eq!(span["kind"], "infer");
    assert_eq!(span["shot"], "sq010/sh010");
    assert_eq!(span["character"], "sam");
    assert!(span["id"].is_string() || span["id"].is_number(), "{span}");
    assert!(
        events
            .iter()
            .any(|e| e["span"]["name"] == "job" && e["span"]["kind"] == "train"),
        "the training job's span"
    );
}
