//! Hostile input, broken folders and the animator's gesture, against the real daemon: unbounded
//! settings through the API and a sidecar, symlinks out of the root for reading and for writing,
//! a result folder that cannot be written, a deleted result, a WAV written slowly through an open
//! handle. After every probe the daemon is alive.

use std::io::{Seek, SeekFrom, Write};
use std::os::unix::fs::symlink;
use std::path::Path;
use std::time::Duration;

use audio2rig_core::formats::{keys, sha256_bytes};
use audio2rig_daemon::service::client;
use audio2rig_tests::daemon::{DaemonProc, Show, models, wait_for};

fn alive(d: &DaemonProc) {
    let (code, body) = d.get("/health");
    assert_eq!(code, 200, "the daemon is alive: {body}\n{}", d.log());
}

fn error_report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// No model is needed: settings and paths are refused before a model is looked for.
#[test]
fn unbounded_settings_and_paths_out_of_the_root_are_refused() {
    let show = Show::new();
    let d = DaemonProc::start(&show.config);
    let long = Duration::from_secs(60);

    // Sigma 1e12 through POST /preview: 400, naming the field.
    let req = serde_json::json!({
        "wav_base64": "UklGRg==",
        "character": "sam",
        "settings": {"smooth": {"mouth": 1e12}},
    });
    let (code, body) = d.post("/preview", "application/json", req.to_string().as_bytes());
    assert_eq!(code, 400, "{body}");
    assert!(
        body.contains("smooth") && body.contains("at most 100 frames"),
        "{body}"
    );
    let (code, body) = d.post(
        "/preview?character=sam&settings=%7B%22smooth%22%3A%7B%22mouth%22%3A1e12%7D%7D",
        "audio/wav",
        &show.wav_bytes(1, 1.0),
    );
    assert_eq!(code, 400, "{body}");
    alive(&d);

    // The same through a sidecar: an error file naming the field, every time the daemon starts.
    let drops = show.drop_dir("sq010", "sh010");
    std::fs::create_dir_all(&drops).unwrap();
    std::fs::write(
        drops.join("huge.json"),
        r#"{"format": "audio2rig-settings", "version": 1, "smooth": {"mouth": 1e12}}"#,
    )
    .unwrap();
    show.drop_wav("sq010", "sh010", "huge", 2, 1.0);
    let err = show.error_path("sq010", "sh010", "huge");
    wait_for("huge.error.json", long, Some(&d), || err.exists());
    let report = error_report(&err);
    let message = report["message"].as_str().unwrap();
    assert!(
        message.contains("huge.json") && message.contains("smooth[\"mouth\"]"),
        "{report}"
    );
    alive(&d);

    // A drop that is a symlink to a file outside the root: refused, its content never echoed.
    let secret = show.dir.path().join("secret.wav");
    std::fs::write(&secret, b"TOP-SECRET-BYTES and more of them").unwrap();
    symlink(&secret, drops.join("leak.wav")).unwrap();
    let err = show.error_path("sq010", "sh010", "leak");
    wait_for("leak.error.json", long, Some(&d), || err.exists());
    let text = std::fs::read_to_string(&err).unwrap();
    assert!(text.contains("outside the watched roots"), "{text}");
    assert!(!text.contains("TOP-SECRET"), "{text}");
    let (code, body) = d.get("/results/sq010/sh010");
    assert_eq!(code, 200);
    assert!(
        body.contains("leak") && !body.contains("TOP-SECRET"),
        "{body}"
    );
    // A WAV that is not a WAV: its bytes are not quoted either.
    std::fs::write(drops.join("text.wav"), b"PASSWORD=hunter2, not audio").unwrap();
    let err = show.error_path("sq010", "sh010", "text");
    wait_for("text.error.json", long, Some(&d), || err.exists());
    let text = std::fs::read_to_string(&err).unwrap();
    assert!(!text.contains("PASS"), "{text}");

    // A FIFO named like a result file does not block the API.
    let out = show.result_dir("sq010", "sh010");
    let fifo = out.join("stuck.error.json");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let (code, _) = d.get("/results/sq010/sh010");
    assert_eq!(code, 200);

    // Result folders that lead out of the root: nothing is written outside.
    let outside = show.dir.path().join("outside");
    std::fs::create_dir_all(outside.join("audio2rig/out")).unwrap();
    // (a) the out/ folder is a link out; (b) the audio2rig/ folder; (c) the shot's seq folder.
    let sh020 = show.root.join("sq010/sh020/audio2rig");
    std::fs::create_dir_all(sh020.join("in")).unwrap();
    symlink(outside.join("audio2rig/out"), sh020.join("out")).unwrap();
    std::fs::create_dir_all(show.root.join("sq010/sh030")).unwrap();
    symlink(
        outside.join("audio2rig"),
        show.root.join("sq010/sh030/audio2rig"),
    )
    .unwrap();
    std::fs::create_dir_all(outside.join("sq020/sh010/audio2rig/in")).unwrap();
    symlink(outside.join("sq020"), show.root.join("sq020")).unwrap();
    show.drop_wav("sq010", "sh020", "a", 3, 1.0);
    // Its drop folder is the outside one: it must not be read either.
    std::fs::write(
        outside.join("sq020/sh010/audio2rig/in/c.wav"),
        show.wav_bytes(4, 1.0),
    )
    .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let written: Vec<_> = walk(&outside)
        .into_iter()
        .filter(|p| !p.ends_with("c.wav"))
        .filter(|p| p.is_file())
        .collect();
    assert!(written.is_empty(), "written outside the root: {written:?}");
    let (_, status) = d.get("/status");
    assert!(status.contains("outside the watched roots"), "{status}");
    alive(&d);
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if e.file_type().unwrap().is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// With a model: a drop whose job died (its out/ could not be made) is keyed again when it is
/// dropped again; a deleted result is made again; a WAV written slowly through an open handle,
/// its header valid at every pause, gets one result, from its final content.
#[test]
fn the_gesture_rekeys_failed_and_deleted_results_and_slow_writers_get_one() {
    let show = Show::new();
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    let d = DaemonProc::start(&show.config);
    wait_for("a first model", Duration::from_secs(240), Some(&d), || {
        models(&d, "sam").0.is_some()
    });
    let long = Duration::from_secs(60);

    // out/ is a file: every attempt fails, the job dies.
    let out_dir = show.result_dir("sq010", "sh010");
    std::fs::create_dir_all(out_dir.parent().unwrap()).unwrap();
    std::fs::write(&out_dir, b"not a folder").unwrap();
    let wav = show.drop_wav("sq010", "sh010", "line", 5, 2.0);
    wait_for("the job dies", long, Some(&d), || {
        let (_, status) = d.get("/status");
        status.contains("cannot write the results")
    });
    // The animator fixes it and drops the same WAV again (touch): keyed.
    std::fs::remove_file(&out_dir).unwrap();
    let bytes = std::fs::read(&wav).unwrap();
    std::fs::write(&wav, &bytes).unwrap();
    let out = show.keys_path("sq010", "sh010", "line");
    wait_for("line keyed after the gesture", long, Some(&d), || {
        out.exists()
    });
    assert!(
        out_dir.join("line.anim").exists(),
        "keys and .anim together"
    );

    // Deleting the result makes it again.
    std::fs::remove_file(&out).unwrap();
    wait_for(
        "line keyed again after its deletion",
        long,
        Some(&d),
        || out.exists(),
    );
    // Deleting the .anim alone too (found by the reconciliation scan at the latest).
    std::fs::remove_file(out_dir.join("line.anim")).unwrap();
    wait_for("line.anim made again", long, Some(&d), || {
        out_dir.join("line.anim").exists()
    });

    // A slow writer: a valid WAV at every pause (header rewritten), pauses longer than the
    // settle time, the file open throughout. One result, from the final content.
    let full = show.wav_bytes(6, 4.0);
    let (header, data) = full.split_at(44);
    let path = show.drop_dir("sq010", "sh010").join("slow.wav");
    let mut file = std::fs::File::create(&path).unwrap();
    let parts = 4;
    let chunk = data.len().div_ceil(parts) & !1;
    let mut written = 0;
    for i in 0..parts {
        let end = if i + 1 == parts {
            data.len()
        } else {
            written + chunk
        };
        file.seek(SeekFrom::End(0)).unwrap();
        if i == 0 {
            file.write_all(header).unwrap();
        }
        file.write_all(&data[written..end]).unwrap();
        written = end;
        // The header's sizes as a writer that flushes them at every pause leaves them.
        file.seek(SeekFrom::Start(4)).unwrap();
        file.write_all(&(36 + written as u32).to_le_bytes())
            .unwrap();
        file.seek(SeekFrom::Start(40)).unwrap();
        file.write_all(&(written as u32).to_le_bytes()).unwrap();
        file.flush().unwrap();
        std::thread::sleep(Duration::from_millis(900));
    }
    drop(file);
    assert_eq!(std::fs::read(&path).unwrap(), full);
    let slow = show.keys_path("sq010", "sh010", "slow");
    wait_for("slow.keys.json", long, Some(&d), || slow.exists());
    std::thread::sleep(Duration::from_secs(2));
    let k = keys::read(&slow).unwrap();
    assert_eq!(
        k.audio.sha256,
        sha256_bytes(&full),
        "keyed from the complete file"
    );
    let out = audio2rig_tests::run_ok(&[
        "jobs",
        "list",
        "--json",
        "--kind",
        "infer",
        "--db",
        show.database.to_str().unwrap(),
    ]);
    let jobs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let slow_jobs = jobs
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["payload"]["name"] == "slow")
        .count();
    assert_eq!(slow_jobs, 1, "one result for the slow writer: {jobs}");
    alive(&d);
}

/// `GET path` with this Host header and token, by the daemon's client.
fn get_as(d: &DaemonProc, path: &str, host: &str, token: Option<&str>) -> client::Response {
    client::send(
        d.api.unwrap(),
        &client::Request {
            host: Some(host),
            token,
            ..client::Request::new("GET", path)
        },
    )
    .unwrap()
}

/// What a web page can send cannot drive the API, and stuck clients cannot exhaust it.
#[test]
fn a_web_page_cannot_drive_the_api_and_slow_clients_do_not_hold_it() {
    use std::io::Read;
    let config = audio2rig_tests::daemon::quick_config("")
        + "header_timeout = \"1s\"\nidle_timeout = \"2s\"\nmax_connections = 8\n";
    let show = Show::with_config(&config);
    let d = DaemonProc::start(&show.config);
    let port = d.api.unwrap().port();

    // A DNS-rebinding page: its own name in the Host header.
    let answer = get_as(&d, "/status", "evil.example:7450", None);
    assert_eq!(answer.status, 421, "{answer:?}");
    for host in [
        format!("localhost:{port}"),
        format!("127.0.0.1:{port}"),
        format!("[::1]:{port}"),
    ] {
        let answer = get_as(&d, "/health", &host, None);
        assert_eq!(answer.status, 200, "{host}: {answer:?}");
    }
    // "Simple" cross-site POSTs (no preflight): refused before anything runs.
    let body = show.wav_bytes(1, 1.0);
    for ct in [
        Some("text/plain"),
        Some("text/plain;charset=UTF-8"),
        Some("multipart/form-data; boundary=x"),
        Some("application/x-www-form-urlencoded"),
        None,
    ] {
        let (code, answer) = audio2rig_tests::daemon::http(
            d.api.unwrap(),
            "POST",
            "/preview?character=sam",
            ct,
            &body,
        );
        assert_eq!(code, 415, "{ct:?}: {answer}");
    }
    // JSON and audio/wav still get through the guard (no model yet: 503, not 415).
    let (code, _) = d.post("/preview?character=sam", "audio/wav", &body);
    assert_eq!(code, 503);

    // Slow clients: half a header, or nothing at all, are dropped after the timeouts, and the
    // API answers meanwhile even with more of them than its connection limit.
    let mut stuck = Vec::new();
    for i in 0..12 {
        let mut s = std::net::TcpStream::connect(d.api.unwrap()).unwrap();
        if i % 2 == 0 {
            s.write_all(b"GET /health HTTP/1.1\r\nHost: local").unwrap();
        }
        stuck.push(s);
    }
    std::thread::sleep(Duration::from_secs(4));
    alive(&d);
    for mut s in stuck {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut buf = [0u8; 512];
        // Closed by the daemon: end of file (or a 408 first), never a hang.
        let n = s.read(&mut buf).unwrap_or(0);
        assert!(
            n == 0 || String::from_utf8_lossy(&buf[..n]).contains("408"),
            "{}",
            String::from_utf8_lossy(&buf[..n])
        );
    }
    alive(&d);
}

/// With a token, every request needs it (and `audio2rig status` sends it).
#[test]
fn a_token_is_required_when_configured() {
    let config = audio2rig_tests::daemon::quick_config("") + "token = \"0123456789abcdef0123\"\n";
    let show = Show::with_config(&config);
    let d = DaemonProc::start(&show.config);
    let (code, _) = d.get("/health");
    assert_eq!(code, 401);
    let answer = get_as(&d, "/health", "localhost", Some("0123456789abcdef0123"));
    assert_eq!(answer.status, 200, "{answer:?}");
    let out = audio2rig_tests::run_ok(&[
        "status",
        "--json",
        "--config",
        show.config.to_str().unwrap(),
    ]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        report["daemon"]["pid"].is_number(),
        "from the running daemon: {report}"
    );

    // A second daemon on the same database is refused, naming the first.
    let second = audio2rig_tests::run(&["daemon", "--config", show.config.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success());
    assert!(
        stderr.contains("in use by another audio2rig daemon")
            && stderr.contains(&format!("pid {}", d.child.id())),
        "{stderr}"
    );
    let answer = get_as(&d, "/health", "localhost", Some("0123456789abcdef0123"));
    assert_eq!(answer.status, 200, "still alive: {answer:?}");
}
