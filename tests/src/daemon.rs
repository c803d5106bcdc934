//! Helpers for the daemon's end-to-end tests: a synthetic show in a temp folder with a quick
//! config, the real `audio2rig daemon` as a child process, and the daemon's HTTP client for its API.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use audio2rig_core::audio::write_wav;
use audio2rig_core::synthetic::{self, SAMPLE_RATE, Style};
use audio2rig_daemon::service::client;
use audio2rig_daemon::show::layout::{self, Layout, PublishRequest, write_publish};

pub const CHARACTER: &str = "sam";
pub const FPS: f64 = 24.0;

/// A show root, the daemon's config and database, all in one temp folder.
pub struct Show {
    pub dir: tempfile::TempDir,
    pub root: PathBuf,
    pub config: PathBuf,
    pub database: PathBuf,
}

impl Show {
    /// A show with the character `sam` and the quick timings of [`quick_config`], as they are.
    /// Another config goes through [`Show::with_config`] as a whole text: `quick_config(extra)`
    /// puts top-level keys in, and a table's keys go in by editing that table in the text (TOML
    /// refuses a table defined twice, and text appended at the end lands in the last table).
    pub fn new() -> Show {
        Self::with_config(&quick_config(""))
    }

    pub fn with_config(config: &str) -> Show {
        let dir = tempfile::tempdir().expect("a temp dir");
        let root = dir.path().join("show");
        std::fs::create_dir_all(&root).unwrap();
        let root = root.canonicalize().unwrap();
        let path = dir.path().join("daemon.toml");
        std::fs::write(&path, config).unwrap();
        Show {
            database: dir.path().join("audio2rig.db"),
            root,
            config: path,
            dir,
        }
    }

    pub fn layout(&self) -> Layout {
        Layout::new(&self.root)
    }

    /// Publishes a synthetic shot (`seconds` long, from `seed`) as the next version.
    pub fn publish(&self, seq: &str, shot: &str, seed: u64, seconds: f64) -> PathBuf {
        self.publish_as(seq, shot, CHARACTER, seed, seconds)
    }

    pub fn publish_as(
        &self,
        seq: &str,
        shot: &str,
        character: &str,
        seed: u64,
        seconds: f64,
    ) -> PathBuf {
        self.publish_styled(seq, shot, character, (seed, seconds), &Style::default())
    }

    /// [`Show::publish_as`], animated in `style` (a cast's members differ in theirs); `take` is
    /// the synthetic shot's (seed, seconds).
    pub fn publish_styled(
        &self,
        seq: &str,
        shot: &str,
        character: &str,
        (seed, seconds): (u64, f64),
        style: &Style,
    ) -> PathBuf {
        self.publish_with_audio_of(seq, shot, character, (seed, seconds), style, seed)
    }

    /// [`Show::publish_styled`] with the audio of the synthetic take `audio_seed` (as long): with
    /// another seed, a broken publish whose animation does not match its audio.
    pub fn publish_with_audio_of(
        &self,
        seq: &str,
        shot: &str,
        character: &str,
        (seed, seconds): (u64, f64),
        style: &Style,
        audio_seed: u64,
    ) -> PathBuf {
        self.publish_full(
            seq,
            shot,
            (character, None),
            (seed, seconds),
            style,
            audio_seed,
        )
    }

    /// [`Show::publish_styled`], the publish naming the manner the shot was animated in.
    pub fn publish_in_manner(
        &self,
        seq: &str,
        shot: &str,
        (character, manner): (&str, &str),
        (seed, seconds): (u64, f64),
        style: &Style,
    ) -> PathBuf {
        self.publish_full(
            seq,
            shot,
            (character, Some(manner)),
            (seed, seconds),
            style,
            seed,
        )
    }

    fn publish_full(
        &self,
        seq: &str,
        shot: &str,
        (character, manner): (&str, Option<&str>),
        (seed, seconds): (u64, f64),
        style: &Style,
        audio_seed: u64,
    ) -> PathBuf {
        let s = synthetic::styled_shot(seed, seconds, FPS, 1001, 0.0, style);
        let anim = s.anim();
        let audio = synthetic::styled_shot(audio_seed, seconds, FPS, 1001, 0.0, style).audio;
        let scratch = self.dir.path().join("scratch");
        std::fs::create_dir_all(&scratch).unwrap();
        let wav = scratch.join(format!("{seq}_{shot}_{seed}_{audio_seed}.wav"));
        write_wav(&wav, &audio, SAMPLE_RATE).unwrap();
        write_publish(
            &self.layout(),
            &PublishRequest {
                manner,
                seq,
                shot,
                character,
                version: None,
                anim: &anim,
                audio: Some(&wav),
                audio_start_frame: s.start_frame as f64,
                emotion: s.emotion.clone(),
            },
        )
        .expect("publish")
    }

    pub fn drop_dir(&self, seq: &str, shot: &str) -> PathBuf {
        self.layout().drop_dir(seq, shot)
    }

    pub fn result_dir(&self, seq: &str, shot: &str) -> PathBuf {
        self.layout().result_dir(seq, shot)
    }

    /// A synthetic WAV's bytes.
    pub fn wav_bytes(&self, seed: u64, seconds: f64) -> Vec<u8> {
        let s = synthetic::shot(seed, seconds, FPS, 0, 0.0);
        let tmp = self.dir.path().join(format!("wav-{seed}-{seconds}.wav"));
        write_wav(&tmp, &s.audio, SAMPLE_RATE).unwrap();
        let bytes = std::fs::read(&tmp).unwrap();
        std::fs::remove_file(&tmp).unwrap();
        bytes
    }

    /// Drops a WAV the way a careful copy does: written beside, then renamed in.
    pub fn drop_wav(&self, seq: &str, shot: &str, name: &str, seed: u64, seconds: f64) -> PathBuf {
        let dir = self.drop_dir(seq, shot);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("{name}.wav"));
        let tmp = self.dir.path().join(format!("{name}.part"));
        std::fs::write(&tmp, self.wav_bytes(seed, seconds)).unwrap();
        std::fs::rename(&tmp, &path).unwrap();
        path
    }

    pub fn keys_path(&self, seq: &str, shot: &str, name: &str) -> PathBuf {
        layout::keys_path(&self.result_dir(seq, shot), name)
    }

    pub fn error_path(&self, seq: &str, shot: &str, name: &str) -> PathBuf {
        layout::error_path(&self.result_dir(seq, shot), name)
    }
}

impl Default for Show {
    fn default() -> Self {
        Show::new()
    }
}

/// The config the tests use: short settle, quiet period, lease and reconciliation; the API on a
/// free loopback port. `extra` goes at the top level (before the tables).
pub fn quick_config(extra: &str) -> String {
    quick_config_with(extra, "native")
}

/// `config` (from [`quick_config`]) on the database `url` (a `postgres://` server) instead of
/// the show's SQLite file.
pub fn on_database(config: &str, url: &str) -> String {
    config.replace(
        "database = \"audio2rig.db\"",
        &format!("database = \"{url}\""),
    )
}

pub fn quick_config_with(extra: &str, backend: &str) -> String {
    format!(
        r#"roots = ["show"]
database = "audio2rig.db"
shutdown_timeout = "10s"
{extra}

[watcher]
backend = "{backend}"
poll_interval = "300ms"
settle = "300ms"
reconcile_interval = "3s"

[characters.sam]
fps = 24.0

[training]
quiet_period = "800ms"
# A test that runs across 02:30 must not meet the nightly retrain of the defaults.
nightly = "off"
min_shots = 2
effort = "quick"
gate_tolerance = 1.0

[workers]
infer = 2

[queue]
lease = "2s"
max_attempts = 3

[api]
address = "127.0.0.1:0"
"#
    )
}

/// The daemon as a child process.
pub struct DaemonProc {
    pub child: Child,
    pub api: Option<SocketAddr>,
    log: Arc<Mutex<String>>,
}

impl DaemonProc {
    /// Starts `audio2rig daemon --config <config>` and waits for its API line.
    pub fn start(config: &Path) -> DaemonProc {
        Self::start_with(config, &[])
    }

    /// As [`DaemonProc::start`], with more arguments (`--log-json`, `-v`).
    pub fn start_with(config: &Path, args: &[&str]) -> DaemonProc {
        Self::spawn(config, args, &[])
    }

    /// As [`DaemonProc::start`], with arguments after `daemon` (`--role work`).
    pub fn start_with_args(config: &Path, daemon_args: &[&str]) -> DaemonProc {
        Self::spawn(config, &[], daemon_args)
    }

    fn spawn(config: &Path, args: &[&str], daemon_args: &[&str]) -> DaemonProc {
        let mut child = Command::new(crate::binary())
            .args(args)
            .args(["daemon", "--config"])
            .arg(config)
            .args(daemon_args)
            .env("RUST_LOG", "info,audio2rig_daemon=debug")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the daemon starts");
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        let out_log = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(addr) = line.split("API on http://").nth(1) {
                    let _ = tx.send(addr.trim().to_string());
                }
                out_log.lock().unwrap().push_str(&format!("{line}\n"));
            }
        });
        let stderr = child.stderr.take().unwrap();
        let err_log = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                err_log.lock().unwrap().push_str(&format!("{line}\n"));
            }
        });
        let api = rx
            .recv_timeout(Duration::from_secs(60))
            .ok()
            .and_then(|a| a.parse().ok());
        let mut d = DaemonProc { child, api, log };
        if d.api.is_none() {
            let status = d.child.try_wait();
            panic!(
                "the daemon did not report its API address ({status:?}); log:\n{}",
                d.log()
            );
        }
        d
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    pub fn get(&self, path: &str) -> (u16, String) {
        http(self.api.unwrap(), "GET", path, None, b"")
    }

    pub fn post(&self, path: &str, content_type: &str, body: &[u8]) -> (u16, String) {
        http(self.api.unwrap(), "POST", path, Some(content_type), body)
    }

    /// SIGKILL: no shutdown at all.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then waits (at most `within`) for the exit; returns whether it exited cleanly.
    pub fn terminate(&mut self, within: Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

impl Drop for DaemonProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The current key files in `dir` (`<name>.keys.json`, not its versions `<name>.vNNN.keys.json`).
pub fn key_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|r| {
            r.flatten()
                .filter(|e| {
                    let file = e.file_name().to_string_lossy().into_owned();
                    layout::keys_stem(&file)
                        .is_some_and(|stem| layout::split_result_version(stem).is_none())
                })
                .count()
        })
        .unwrap_or(0)
}

/// Waits until `done` holds, polling; panics with `what` (and the daemon's log) on timeout.
pub fn wait_for(
    what: &str,
    timeout: Duration,
    daemon: Option<&DaemonProc>,
    mut done: impl FnMut() -> bool,
) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if done() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!(
        "timed out after {timeout:?} waiting for: {what}\ndaemon log:\n{}",
        daemon.map(DaemonProc::log).unwrap_or_default()
    );
}

/// One HTTP/1.1 request over loopback, by the daemon's own client
/// (`audio2rig_daemon::service::client`); panics when there is no answer.
pub fn http(
    address: SocketAddr,
    method: &str,
    path: &str,
    content_type: Option<&str>,
    body: &[u8],
) -> (u16, String) {
    let headers: Vec<(&str, &str)> = content_type
        .map(|ct| ("Content-Type", ct))
        .into_iter()
        .collect();
    let response = client::send(
        address,
        &client::Request {
            headers: &headers,
            body,
            timeout: Duration::from_secs(60),
            ..client::Request::new(method, path)
        },
    )
    .expect("an HTTP response");
    (response.status, response.body)
}

/// The model versions of a character, as `audio2rig models list --json` would give them, read
/// straight from the status API: (active version, latest version).
pub fn models(daemon: &DaemonProc, character: &str) -> (Option<u64>, Option<u64>) {
    let (code, body) = daemon.get("/status");
    assert_eq!(code, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    let m = v["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["character"] == character)
        .cloned()
        .unwrap_or_default();
    (m["active_version"].as_u64(), m["latest_version"].as_u64())
}
