//! `audio2rig cv`: leave-one-take-out cross-validation of the networks beside ridge and the GRU
//! baseline, over several seeds: a table, a JSON report and one plot (docs/networks.md).

use std::path::PathBuf;

use anyhow::Context;
use audio2rig_core::baseline::GruConfig;
use audio2rig_core::cv::{self, CvOptions};
use audio2rig_core::nets::TrainConfig;

use crate::commands::eval::Baseline;
use crate::commands::train::{Bars, Loaded, load_config, load_publishes};

#[derive(Debug, clap::Args)]
pub struct CvArgs {
    /// Publishes to cross-validate over: every take with audio is held out once.
    #[arg(long, required = true, num_args = 1..)]
    pub publishes: Vec<PathBuf>,
    /// Character config (TOML); default: the publishes' character with the default parts.
    #[arg(long)]
    pub character: Option<PathBuf>,
    /// Seeds of the trained candidates (the networks and the GRU baseline).
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub seeds: Vec<u64>,
    /// The networks' training config (JSON or TOML), as for `audio2rig train`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one field of the networks' config: `--set audio.schedule.epochs=20`.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub overrides: Vec<String>,
    /// Trained baselines beside ridge (`gru`); repeat or leave out.
    #[arg(long = "baseline", value_enum)]
    pub baselines: Vec<Baseline>,
    /// Only the baselines, not the networks.
    #[arg(long)]
    pub no_model: bool,
    /// Hold out only the takes whose names contain one of these (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub folds: Vec<String>,
    /// Very small networks and short schedules (smoke tests).
    #[arg(long)]
    pub tiny: bool,
    /// Where the report (cv.json, cv.txt, every run as it is made in runs.jsonl) and the plot
    /// (cv.png) go.
    #[arg(long, default_value = "audio2rig-cv")]
    pub out: PathBuf,
    /// Resume an interrupted run: the runs already in OUT/runs.jsonl (same options) are kept,
    /// not made again.
    #[arg(long)]
    pub resume: bool,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: CvArgs, device: tch::Device) -> anyhow::Result<()> {
    let base = if args.tiny {
        TrainConfig::tiny()
    } else {
        TrainConfig::default()
    };
    let config = load_config(base, args.config.as_deref(), &args.overrides)?;
    let Loaded {
        character, takes, ..
    } = load_publishes(&args.publishes, args.character.as_deref())?;
    let gru = args.baselines.contains(&Baseline::Gru).then(|| {
        let mut g = GruConfig::default();
        if args.tiny {
            g.steps = 20;
        }
        g
    });
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let log = args.out.join("runs.jsonl");
    let done: Vec<cv::CvRun> = if args.resume && log.exists() {
        std::fs::read_to_string(&log)?
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(serde_json::from_str)
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}: not a log of cv runs", log.display()))?
    } else {
        Vec::new()
    };
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .truncate(false)
        .open(&log)
        .with_context(|| format!("cannot write {}", log.display()))?;
    if !args.resume {
        file.set_len(0)?;
    }
    let mut record = |run: &cv::CvRun| {
        use std::io::Write as _;
        if let Ok(line) = serde_json::to_string(run) {
            let _ = writeln!(file, "{line}");
        }
    };
    let report = cv::run(
        &CvOptions {
            character: &character,
            takes: &takes,
            config,
            seeds: args.seeds,
            model: !args.no_model,
            gru,
            folds: args.folds,
            device,
            done,
        },
        &mut Bars::new(!args.quiet),
        &mut record,
    )?;
    let table = cv::table(&report);
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(args.out.join("cv.json"), &json)?;
    std::fs::write(args.out.join("cv.txt"), &table)?;
    let plot = args.out.join("cv.png");
    cv::plot(&report, &plot)?;
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
        println!(
            "report: {}, plot: {}",
            args.out.join("cv.json").display(),
            plot.display()
        );
    }
    Ok(())
}
