//! `audio2rig demo`: the product's loop end to end on an embedded default, a small SYNTHETIC
//! character the project generates itself, so it runs anywhere without data. It starts the
//! daemon on a fresh show, publishes the training shots, waits for the first model, drops the
//! WAV of a shot the model never heard into that shot's `audio2rig/in/`, shows the key file, the
//! `.anim` and the daemon's status as they appear, stops the daemon, and scores the key file
//! on the held-out shot beside the baselines (a table in the cross-validation's format, and
//! plots).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use audio2rig_core::audio::write_wav;
use audio2rig_core::cv::{self, CvReport, CvRun};
use audio2rig_core::formats::keys;
use audio2rig_core::nets::TrainConfig;
use audio2rig_core::nets::bundle::Bundle;
use audio2rig_core::synthetic::{self, SAMPLE_RATE};
use indicatif::{ProgressBar, ProgressStyle};

use crate::commands::eval::{self, EvalOptions, EvalReport};
use crate::service::config::Config;
use crate::service::daemon::Daemon;
use crate::service::engine::Effort;
use crate::service::state::{DaemonOptions, Handle};
use crate::show::layout::{Layout, PublishRequest, keys_path, maya_anim_path, write_publish};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the synthetic show, results and plots go.
    #[arg(long, default_value = "audio2rig-demo")]
    pub out: PathBuf,
    /// Tiny networks and short schedules (seconds instead of minutes; the tests use it).
    #[arg(long)]
    pub quick: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// `audio2rig demo`: runs it, then prints the scores and where the results are.
pub fn run(args: DemoArgs, device: tch::Device) -> anyhow::Result<()> {
    println!(
        "audio2rig demo: a SYNTHETIC character (tone syllables, rule-made curves), not real data"
    );
    let outcome = run_demo(&DemoOptions {
        out: args.out,
        effort: if args.quick {
            Effort::Quick
        } else {
            Effort::Full
        },
        progress: !args.quiet,
        device: if device.is_cuda() {
            audio2rig_core::device::DeviceChoice::Cuda
        } else {
            audio2rig_core::device::DeviceChoice::Cpu
        },
        ..Default::default()
    })?;
    println!(
        "6. the key file scored on the held-out shot beside the baselines (the SYNTHETIC \
         truth)\n"
    );
    print!("{}", eval::table(&outcome.report));
    println!();
    print!("{}", outcome.table);
    println!(
        "model: {}\nkeys for the held-out shot's audio: {} and {}",
        outcome.model.display(),
        outcome.keys.display(),
        outcome.anim.display()
    );
    Ok(())
}

#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Where the synthetic show, the daemon's database and the results go.
    pub out: PathBuf,
    /// Training shots (one more is made and held out).
    pub shots: usize,
    pub seconds_per_shot: f64,
    /// The daemon's training effort: `full` (the measured defaults) or `quick` (the tests').
    pub effort: Effort,
    pub progress: bool,
    pub device: audio2rig_core::device::DeviceChoice,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            out: PathBuf::from("audio2rig-demo"),
            shots: 5,
            seconds_per_shot: 15.0,
            effort: Effort::Full,
            progress: true,
            device: audio2rig_core::device::DeviceChoice::Cpu,
        }
    }
}

pub const CHARACTER: &str = "synthetic_sam";
const FPS: f64 = 24.0;
const SEQ: &str = "sq010";
const START_FRAME: i64 = 1001;

/// The shot names of a synthetic show: `sh010`, `sh020`, ...
fn shot_name(i: usize) -> String {
    format!("sh{:03}", (i + 1) * 10)
}

/// Publishes synthetic shot `i` under `root` (seed `100 + i`) and returns its version folder.
fn publish_shot(root: &Path, i: usize, seconds: f64) -> anyhow::Result<PathBuf> {
    let shot = synthetic::shot(100 + i as u64, seconds, FPS, START_FRAME, 0.0);
    let scratch = root.join(".demo-audio");
    std::fs::create_dir_all(&scratch)?;
    let wav = scratch.join(format!("{}.wav", shot_name(i)));
    write_wav(&wav, &shot.audio, SAMPLE_RATE)?;
    let dir = write_publish(
        &Layout::new(root),
        &PublishRequest {
            seq: SEQ,
            shot: &shot_name(i),
            character: CHARACTER,
            version: None,
            anim: &shot.anim(),
            audio: Some(&wav),
            audio_start_frame: shot.start_frame as f64,
            emotion: shot.emotion.clone(),
            manner: None,
        },
    )?;
    Ok(dir)
}

/// Publishes `shots` synthetic shots under `root` and returns their version folders.
pub fn publish_synthetic_show(
    root: &Path,
    shots: usize,
    seconds: f64,
) -> anyhow::Result<Vec<PathBuf>> {
    (0..shots).map(|i| publish_shot(root, i, seconds)).collect()
}

/// What the demo made.
pub struct DemoOutcome {
    pub bundle: Bundle,
    /// The active model, exported from the daemon's store.
    pub model: PathBuf,
    pub keys: PathBuf,
    pub anim: PathBuf,
    pub report: EvalReport,
    /// The same scores as the cross-validation prints them.
    pub table: String,
}

/// The daemon's config for the demo show: quick timings, the demo's character, drops keyed for
/// it (the held-out shot has no publish of its own).
fn daemon_config(effort: Effort) -> String {
    let effort = effort.as_str();
    format!(
        r#"# The demo's daemon (docs/daemon.md has every key).
roots = ["show"]
database = "audio2rig.db"
default_character = "{CHARACTER}"
shutdown_timeout = "10s"

[watcher]
settle = "500ms"

[characters.{CHARACTER}]
fps = {FPS:.1}

[training]
quiet_period = "2s"
min_shots = 2
effort = "{effort}"

[api]
enabled = false
"#
    )
}

/// Runs the demo (see the module docs); prints what happens as it happens.
pub fn run_demo(opts: &DemoOptions) -> anyhow::Result<DemoOutcome> {
    if opts.out.exists() {
        std::fs::remove_dir_all(&opts.out)
            .with_context(|| format!("cannot clear {}", opts.out.display()))?;
    }
    let root = opts.out.join("show");
    std::fs::create_dir_all(&root)?;
    let config_path = opts.out.join("daemon.toml");
    std::fs::write(&config_path, daemon_config(opts.effort))?;
    let config = Config::load(&config_path)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let started = Instant::now();
    let outcome = runtime.block_on(async {
        println!(
            "1. the daemon starts, watching {} (config {})",
            root.display(),
            config_path.display()
        );
        let daemon = Daemon::start(
            config,
            DaemonOptions {
                device: opts.device,
                ..DaemonOptions::default()
            },
        )
        .await?;
        let h = daemon.handle();
        let result = drive(opts, &h, &root).await;
        println!("5. the daemon stops");
        daemon.stop().await;
        result
    })?;
    let (model, bundle, key_path, anim_path) = outcome;
    println!(
        "   the whole loop took {:.0} s",
        started.elapsed().as_secs_f64()
    );

    // Score the key file on the held-out shot (its truth kept outside the show).
    let heldout_root = opts.out.join("heldout");
    let test = publish_shot(&heldout_root, opts.shots, opts.seconds_per_shot)?;
    let train: Vec<PathBuf> = (0..opts.shots)
        .map(|i| root.join(SEQ).join(shot_name(i)))
        .collect();
    let report = eval::evaluate(&EvalOptions {
        train,
        test,
        validation: None,
        predictions: vec![key_path.clone()],
        character: None,
        plots: Some(opts.out.join("plots")),
        baselines: audio2rig_core::eval::BaselineSet::default(),
    })?;
    let cv_report = as_cv_report(&report, &key_path);
    let table = cv::table(&cv_report);
    cv::plot(&cv_report, &opts.out.join("plots/cv.png"))?;
    Ok(DemoOutcome {
        bundle,
        model,
        keys: key_path,
        anim: anim_path,
        report,
        table,
    })
}

/// Publishes, waits for the first model, drops the held-out shot's WAV and waits for its keys.
async fn drive(
    opts: &DemoOptions,
    h: &Handle,
    root: &Path,
) -> anyhow::Result<(PathBuf, Bundle, PathBuf, PathBuf)> {
    println!(
        "2. an animator publishes {} finished shots of {CHARACTER} ({} s each)",
        opts.shots, opts.seconds_per_shot
    );
    let (shots, seconds) = (opts.shots, opts.seconds_per_shot);
    let dir = root.to_path_buf();
    tokio::task::spawn_blocking(move || publish_synthetic_show(&dir, shots, seconds)).await??;
    let waiting = spinner(opts.progress, "waiting for the first model");
    let deadline = Duration::from_secs(1800);
    let waited = Instant::now();
    let active = loop {
        if let Some(m) = h.models.active(CHARACTER).await? {
            break m;
        }
        if waited.elapsed() > deadline {
            anyhow::bail!("no model after {} s", deadline.as_secs());
        }
        let status = crate::service::status::of_daemon(h).await?;
        waiting.set_message(format!(
            "waiting for the first model ({:.0} s): {}",
            waited.elapsed().as_secs_f64(),
            one_line(&crate::service::status::render(&status))
        ));
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    waiting.finish_and_clear();
    println!(
        "   model {CHARACTER} v{} is active after {:.0} s of training (held-out skill {:.3})",
        active.version,
        waited.elapsed().as_secs_f64(),
        active.metrics.skill
    );
    let stored = h.models.load_active(CHARACTER).await?;
    let model = opts.out.join(format!("{CHARACTER}.a2r"));
    std::fs::write(&model, &stored.bytes)?;
    let bundle = Bundle::from_bytes(&stored.bytes)?;
    println!("{}", crate::commands::train::summary(&bundle));

    // The held-out shot: its WAV dropped (with a sidecar saying where the sound starts).
    let held = synthetic::shot(100 + opts.shots as u64, seconds, FPS, START_FRAME, 0.0);
    let shot = shot_name(opts.shots);
    let layout = Layout::new(root);
    let drops = layout.drop_dir(SEQ, &shot);
    std::fs::create_dir_all(&drops)?;
    std::fs::write(
        drops.join(format!("{shot}.json")),
        format!(
            r#"{{"format": "audio2rig-settings", "version": 1, "start_frame": {START_FRAME}}}"#
        ),
    )?;
    let scratch = opts.out.join(format!("{shot}.wav.part"));
    write_wav(&scratch, &held.audio, SAMPLE_RATE)?;
    let wav = drops.join(format!("{shot}.wav"));
    std::fs::rename(&scratch, &wav)?;
    println!(
        "3. the animator drops a line the model never heard: {}",
        wav.display()
    );
    let results = layout.result_dir(SEQ, &shot);
    let key_path = keys_path(&results, &shot);
    let anim_path = maya_anim_path(&results, &shot);
    let keying = spinner(opts.progress, "keying");
    let dropped = Instant::now();
    while !key_path.exists() {
        if dropped.elapsed() > Duration::from_secs(300) {
            anyhow::bail!("no key file after 300 s: {}", key_path.display());
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    keying.finish_and_clear();
    let file = keys::read(&key_path)?;
    println!(
        "4. {:.1} s later: {} ({} channels, {} keys on frames {}-{})",
        dropped.elapsed().as_secs_f64(),
        key_path.display(),
        file.channels.len(),
        file.channels.iter().map(|c| c.keys.len()).sum::<usize>(),
        file.start_frame,
        file.end_frame
    );
    for c in &file.channels {
        println!("     {:<22} {:>4} keys ({})", c.name, c.keys.len(), c.part);
    }
    if let Ok(text) = std::fs::read_to_string(&anim_path) {
        println!("   {} begins:", anim_path.display());
        for line in text.lines().take(12) {
            println!("     {line}");
        }
    }
    println!("   audio2rig status:");
    let status = crate::service::status::render(&crate::service::status::of_daemon(h).await?);
    for line in status.lines() {
        println!("     {line}");
    }
    Ok((model, bundle, key_path, anim_path))
}

fn spinner(enabled: bool, message: &str) -> ProgressBar {
    let bar = if enabled {
        ProgressBar::new_spinner()
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("   {spinner} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.set_message(message.to_string());
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

/// The status report's job and model lines, on one line (for the spinner).
fn one_line(status: &str) -> String {
    status
        .lines()
        .filter(|l| l.contains("train") || l.contains("model") || l.contains("running"))
        .map(str::trim)
        .collect::<Vec<_>>()
        .join("; ")
        .chars()
        .take(110)
        .collect()
}

/// The eval report as one fold of a cross-validation (the key file as `model`).
fn as_cv_report(report: &EvalReport, key_path: &Path) -> CvReport {
    let file = key_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let runs: Vec<CvRun> = report
        .candidates
        .iter()
        .map(|c| CvRun {
            fold: report.test.clone(),
            candidate: if c.name == file {
                cv::MODEL.to_string()
            } else {
                c.name.clone()
            },
            seed: None,
            scores: c.overall,
            parts: c.parts.clone(),
            channels: c.channels.clone(),
            seconds: None,
        })
        .collect();
    CvReport {
        takes: report.train.clone(),
        folds: vec![report.test.clone()],
        seeds: Vec::new(),
        config: TrainConfig::default(),
        summary: cv::summarise(&runs),
        runs,
    }
}
