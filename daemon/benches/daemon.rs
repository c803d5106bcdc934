//! The daemon's figures, on the real binary over temp folders:
//! - drop latency: a WAV appearing (renamed into `audio2rig/in/`) to its key file existing,
//!   median and p95 over 50 drops of 5-10 s clips, with the settle time and without it;
//! - preview latency: `POST /preview` of a 10 s clip (bytes, and by path);
//! - idle CPU and memory while watching 10,000 shot folders, and how long startup took.
//!
//! `cargo bench -p audio2rig --bench daemon` (`-- --quick` for 10 drops and a 5 s idle window).
//! The model is the one `service/engine.rs` trains (see docs/daemon.md).

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use audio2rig_core::audio::write_wav;
use audio2rig_core::synthetic::{self, SAMPLE_RATE};
use audio2rig_daemon::service::client;
use audio2rig_daemon::show::layout::{self, Layout, PublishRequest, write_publish};

const SETTLE_MS: u64 = 500;

fn config(backend: &str) -> String {
    format!(
        r#"roots = ["show"]
database = "audio2rig.db"
[watcher]
backend = "{backend}"
settle = "{SETTLE_MS}ms"
reconcile_interval = "5m"
[characters.sam]
fps = 24.0
[training]
quiet_period = "500ms"
effort = "quick"
[api]
address = "127.0.0.1:0"
"#
    )
}

fn publish(root: &Path, scratch: &Path, shot: &str, seed: u64, seconds: f64) {
    let s = synthetic::shot(seed, seconds, 24.0, 1001, 0.0);
    let anim = s.anim();
    let wav = scratch.join(format!("{shot}.wav"));
    write_wav(&wav, &s.audio, SAMPLE_RATE).unwrap();
    write_publish(
        &Layout::new(root),
        &PublishRequest {
            seq: "sq010",
            shot,
            character: "sam",
            version: None,
            anim: &anim,
            audio: Some(&wav),
            audio_start_frame: 1001.0,
            emotion: Default::default(),
            manner: None,
        },
    )
    .unwrap();
}

fn wav_bytes(scratch: &Path, seed: u64, seconds: f64) -> Vec<u8> {
    let s = synthetic::shot(seed, seconds, 24.0, 0, 0.0);
    let p = scratch.join("tmp.wav");
    write_wav(&p, &s.audio, SAMPLE_RATE).unwrap();
    std::fs::read(&p).unwrap()
}

struct Daemon {
    child: Child,
    api: SocketAddr,
    started_in: Duration,
}

impl Daemon {
    fn start(config: &Path) -> Daemon {
        let t0 = Instant::now();
        let mut child = Command::new(env!("CARGO_BIN_EXE_audio2rig"))
            .args(["daemon", "--config"])
            .arg(config)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the daemon starts");
        let stdout = child.stdout.take().unwrap();
        let mut lines = BufReader::new(stdout).lines();
        let api = loop {
            let line = lines
                .next()
                .expect("the daemon reports its API")
                .expect("stdout");
            if let Some(a) = line.split("API on http://").nth(1) {
                break a.trim().parse().unwrap();
            }
        };
        // Keep draining stdout so the daemon never blocks on it.
        std::thread::spawn(move || for _ in lines {});
        Daemon {
            child,
            api,
            started_in: t0.elapsed(),
        }
    }

    fn request(&self, method: &str, path: &str, ct: &str, body: &[u8]) -> (u16, String) {
        let response = client::send(
            self.api,
            &client::Request {
                headers: &[("Content-Type", ct)],
                body,
                timeout: Duration::from_secs(60),
                ..client::Request::new(method, path)
            },
        )
        .unwrap();
        (response.status, response.body)
    }

    fn active_model(&self) -> bool {
        let (_, body) = self.request("GET", "/status", "text/plain", b"");
        body.contains("\"active_version\":1") || body.contains("\"active_version\":2")
    }

    fn stop(mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn summary(label: &str, mut ms: Vec<f64>) {
    ms.sort_by(f64::total_cmp);
    println!(
        "{label}: median {:.0} ms, p95 {:.0} ms, min {:.0} ms, max {:.0} ms (n = {})",
        percentile(&ms, 0.5),
        percentile(&ms, 0.95),
        ms[0],
        ms[ms.len() - 1],
        ms.len()
    );
}

fn latency_and_preview(quick: bool) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("show");
    let scratch = dir.path().join("scratch");
    std::fs::create_dir_all(&root).unwrap();
    std::fs::create_dir_all(&scratch).unwrap();
    let root = root.canonicalize().unwrap();
    publish(&root, &scratch, "sh010", 1, 20.0);
    publish(&root, &scratch, "sh020", 2, 20.0);
    let cfg = dir.path().join("daemon.toml");
    std::fs::write(&cfg, config("native")).unwrap();
    let d = Daemon::start(&cfg);
    let t = Instant::now();
    while !d.active_model() {
        assert!(t.elapsed() < Duration::from_secs(600), "no model");
        std::thread::sleep(Duration::from_millis(100));
    }
    println!(
        "first model trained and active {:.1} s after start",
        t.elapsed().as_secs_f64()
    );

    let layout = Layout::new(&root);
    let drops = layout.drop_dir("sq010", "sh010");
    let out = layout.result_dir("sq010", "sh010");
    std::fs::create_dir_all(&drops).unwrap();
    let n = if quick { 10 } else { 50 };
    let mut latency = Vec::new();
    for i in 0..n {
        let seconds = 5.0 + (i % 6) as f64;
        let bytes = wav_bytes(&scratch, 100 + i, seconds);
        let staged = scratch.join(format!("d{i}.wav"));
        std::fs::write(&staged, &bytes).unwrap();
        let keys = layout::keys_path(&out, &format!("d{i}"));
        let t0 = Instant::now();
        std::fs::rename(&staged, drops.join(format!("d{i}.wav"))).unwrap();
        while !keys.exists() {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "no key file for d{i}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        latency.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    summary(
        &format!("drop -> key file ({n} drops of 5-10 s, settle {SETTLE_MS} ms)"),
        latency.clone(),
    );
    summary(
        "drop -> key file, after the settle time",
        latency.iter().map(|l| l - SETTLE_MS as f64).collect(),
    );

    let clip = wav_bytes(&scratch, 7, 10.0);
    let inside = root.join("sq010/sh010/preview.wav");
    std::fs::write(&inside, &clip).unwrap();
    let json = serde_json::json!({"path": inside, "character": "sam"}).to_string();
    let _ = d.request("POST", "/preview?character=sam", "audio/wav", &clip);
    let mut bytes_ms = Vec::new();
    let mut path_ms = Vec::new();
    for _ in 0..if quick { 5 } else { 20 } {
        let t0 = Instant::now();
        let (code, _) = d.request("POST", "/preview?character=sam", "audio/wav", &clip);
        assert_eq!(code, 200);
        bytes_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        let t0 = Instant::now();
        let (code, _) = d.request("POST", "/preview", "application/json", json.as_bytes());
        assert_eq!(code, 200);
        path_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    summary("preview of a 10 s clip, WAV bytes in the body", bytes_ms);
    summary("preview of a 10 s clip, by path", path_ms);
    d.stop();
}

fn proc_cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after = stat.rsplit_once(')').unwrap().1;
    let f: Vec<&str> = after.split_whitespace().collect();
    // utime and stime are fields 14 and 15 (1-based, counting pid and comm): 11 and 12 here.
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0
}

fn proc_rss_mb(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: f64 = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    kb / 1024.0
}

fn inotify_watches(pid: u32) -> usize {
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fdinfo")) else {
        return 0;
    };
    fds.flatten()
        .filter_map(|e| std::fs::read_to_string(e.path()).ok())
        .map(|t| t.lines().filter(|l| l.starts_with("inotify wd:")).count())
        .sum()
}

fn idle(quick: bool) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("show");
    let t = Instant::now();
    for s in 0..100 {
        for h in 0..100 {
            let shot = root.join(format!("sq{s:03}/sh{h:04}"));
            std::fs::create_dir_all(shot.join("audio2rig/in")).unwrap();
            std::fs::create_dir_all(shot.join("publish/anim")).unwrap();
        }
    }
    println!(
        "10,000 shot folders made in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let cfg = dir.path().join("daemon.toml");
    std::fs::write(&cfg, config("native")).unwrap();
    let d = Daemon::start(&cfg);
    let pid = d.child.id();
    println!(
        "startup (watching and the first full scan) with 10,000 shot folders: {:.2} s, {} inotify watches",
        d.started_in.as_secs_f64(),
        inotify_watches(pid)
    );
    std::thread::sleep(Duration::from_secs(2));
    let window = Duration::from_secs(if quick { 5 } else { 30 });
    let c0 = proc_cpu_seconds(pid);
    let t0 = Instant::now();
    std::thread::sleep(window);
    let cpu = proc_cpu_seconds(pid) - c0;
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "idle, watching 10,000 shot folders: CPU {:.2}% of one core over {:.0} s, resident memory {:.1} MiB",
        100.0 * cpu / wall,
        wall,
        proc_rss_mb(pid)
    );
    d.stop();
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    latency_and_preview(quick);
    idle(quick);
}
