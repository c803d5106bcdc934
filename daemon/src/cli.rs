//! The command line: parsing, logging set-up, and dispatch to the subcommands ([`crate::commands`]).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::commands;

#[derive(Debug, Parser)]
#[command(
    name = "audio2rig",
    version,
    about = "Learns a show's facial animation style and keys new dialogue on the rig."
)]
pub struct Cli {
    /// More logging (-v debug, -vv trace).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Log as JSON lines instead of human-readable text.
    #[arg(long, global = true)]
    log_json: bool,
    /// Where networks run: cpu (default), cuda, or auto (cuda when libtorch sees a GPU).
    #[arg(long, global = true, value_enum, default_value = "cpu")]
    device: audio2rig_core::device::DeviceChoice,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The job queue: list, show, re-queue (retry) and cancel jobs.
    Jobs(commands::jobs::JobsArgs),
    /// The model store: list, show, activate (through the gate), roll back, export.
    Models(commands::models::ModelsArgs),
    /// The database itself: recover what can be read of a damaged one.
    Db(commands::db::DbCommandArgs),
    /// The main job end to end on a small SYNTHETIC character (no data needed).
    Demo(commands::demo::DemoArgs),
    /// Turn dense takes (FACEGOOD .npy + .wav, Live Link Face CSV) into publish folders.
    #[command(subcommand)]
    Import(commands::import::ImportCommand),
    /// Score key files against a held-out publish, beside the mean-pose and ridge baselines.
    Eval(commands::eval::EvalArgs),
    /// Leave-one-take-out cross-validation of the networks beside the baselines, over seeds.
    Cv(commands::cv::CvArgs),
    /// Watch the show's folders: learn from new publishes, key every dropped WAV (docs/daemon.md).
    Daemon(commands::daemon::DaemonArgs),
    /// What the daemon is doing: queue, models per character, last errors.
    Status(commands::status::StatusArgs),
    /// Publish a shot from a Maya .anim (or anim.json) and its WAV, as the Maya hook does.
    Publish(commands::publish::PublishArgs),
    /// Key files: export as Maya .anim, or sample the curves at every frame (JSON).
    Keys(commands::keys::KeysArgs),
    /// Character configs: check which channel of the publishes goes to which face part.
    Character(commands::character::CharacterArgs),
    /// Train every face part of a character from publish folders into one model bundle.
    Train(commands::train::TrainArgs),
    /// Keys from a WAV with a trained model (audio2rig-keys, optionally a Maya .anim).
    Infer(Box<commands::infer::InferArgs>),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose, cli.log_json);
    if matches!(
        cli.command,
        Command::Train(_)
            | Command::Infer(_)
            | Command::Cv(_)
            | Command::Eval(_)
            | Command::Demo(_)
            | Command::Daemon(_)
    ) {
        openmp_passive();
    }
    if let Command::Daemon(args) = &cli.command {
        // Its own runtime; the local offset is read while the process has one thread. It ends
        // the process itself.
        commands::daemon::run(args, cli.device)
    }
    match run(cli.command, cli.device) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", report(&err));
            ExitCode::FAILURE
        }
    }
}

/// An error and its causes on one line, as `{:#}` writes them, less each cause the line already
/// ends with: our error types write their source into their own message (a daemon's error file
/// or log gets the whole story from `to_string`), so `{:#}` said an OS error twice.
pub(crate) fn report(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

fn init_logging(verbose: u8, json: bool) {
    let default = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    if json {
        builder.json().init();
    } else {
        builder.init();
    }
}

/// OpenMP's wait policy for the commands that run the networks. libgomp (libtorch's OpenMP) spins its idle threads by default; on a shared 2-core machine
/// spinning threads slow training by 10-20x (measured: an AudioNet step 140 ms passive against
/// 3-5 s spinning). The wait policy is read when libgomp loads, before `main`, so the process
/// re-executes itself once with `OMP_WAIT_POLICY=PASSIVE` unless the variable is already set.
fn openmp_passive() {
    #[cfg(unix)]
    if std::env::var_os("OMP_WAIT_POLICY").is_none()
        && let Ok(exe) = std::env::current_exe()
    {
        use std::os::unix::process::CommandExt;
        let err = std::process::Command::new(exe)
            .args(std::env::args_os().skip(1))
            .env("OMP_WAIT_POLICY", "PASSIVE")
            .exec();
        tracing::warn!(target: "audio2rig_daemon::openmp", error = %err, "could not re-execute with OMP_WAIT_POLICY=PASSIVE");
    }
}

fn run(command: Command, device: audio2rig_core::device::DeviceChoice) -> anyhow::Result<()> {
    // Resolved up front so that `--device cuda` on a machine without one fails before any work.
    let device = device.resolve()?;
    tracing::debug!(?device, "compute device");
    match command {
        Command::Jobs(args) => commands::jobs::run(args),
        Command::Models(args) => commands::models::run(args),
        Command::Db(args) => commands::db::run(args),
        Command::Demo(args) => commands::demo::run(args, device),
        Command::Import(command) => commands::import::run(command),
        Command::Publish(args) => commands::publish::run(args),
        Command::Keys(args) => commands::keys::run(args),
        Command::Character(args) => commands::character::run(args),
        Command::Train(args) => commands::train::run(args, device),
        Command::Cv(args) => commands::cv::run(args, device),
        Command::Infer(args) => commands::infer::run(*args, device),
        Command::Daemon(_) => unreachable!("run before the dispatch"),
        Command::Status(args) => commands::status::run(args),
        Command::Eval(args) => commands::eval::run(args, device),
    }
}

#[cfg(test)]
mod tests {
    use audio2rig_core::device::DeviceChoice;
    use audio2rig_core::formats::settings::TangentFilter;
    use audio2rig_core::infer::Keying;

    use super::*;

    fn infer(extra: &[&str]) -> Result<Cli, clap::Error> {
        let base = [
            "audio2rig",
            "infer",
            "--model",
            "m.a2r",
            "--wav",
            "w.wav",
            "-o",
            "o",
        ];
        Cli::try_parse_from(base.iter().chain(extra))
    }

    #[test]
    fn choice_flags_take_their_spellings_and_nothing_else() {
        let cli = infer(&[]).unwrap();
        assert_eq!(cli.device, DeviceChoice::Cpu);
        let Command::Infer(args) = cli.command else {
            panic!("not infer")
        };
        assert_eq!((args.keying, args.tangents), (Keying::Auto, None));
        for (spelling, device) in [
            ("auto", DeviceChoice::Auto),
            ("cpu", DeviceChoice::Cpu),
            ("cuda", DeviceChoice::Cuda),
        ] {
            assert_eq!(infer(&["--device", spelling]).unwrap().device, device);
        }
        for (spelling, keying) in [
            ("auto", Keying::Auto),
            ("keynet", Keying::KeyNet),
            ("reduction", Keying::Reduction),
            ("every-frame", Keying::EveryFrame),
        ] {
            let Command::Infer(args) = infer(&["--keying", spelling]).unwrap().command else {
                panic!("not infer")
            };
            assert_eq!(args.keying, keying);
        }
        for (spelling, tangent) in [
            ("model", TangentFilter::Model),
            ("clamped", TangentFilter::Clamped),
            ("flat", TangentFilter::Flat),
            ("linear", TangentFilter::Linear),
        ] {
            let Command::Infer(args) = infer(&["--tangents", spelling]).unwrap().command else {
                panic!("not infer")
            };
            assert_eq!(args.tangents, Some(tangent));
        }
        for bad in [
            ["--device", "tpu"],
            ["--device", "CPU"],
            ["--keying", "key-net"],
            ["--keying", "every_frame"],
            ["--tangents", "step"],
        ] {
            let err = infer(&bad).unwrap_err();
            assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue, "{bad:?}");
        }
    }

    #[test]
    fn an_error_report_says_each_cause_once() {
        let missing = std::io::Error::from(std::io::ErrorKind::NotFound);
        let os = missing.to_string();
        let err = anyhow::Error::new(audio2rig_core::Error::io("fg/channel_names.npy", missing))
            .context("importing fg");
        let line = report(&err);
        assert_eq!(line, format!("importing fg: fg/channel_names.npy: {os}"));
        // `{:#}`, which the report replaces, said it twice.
        assert_eq!(format!("{err:#}").matches(&os).count(), 2);
    }
}
