//! `audio2rig eval`: scores key files against a held-out publish, beside the built-in baselines,
//! prints the table and draws the plots.

use std::path::{Path, PathBuf};

use audio2rig_core::character::Character;
use audio2rig_core::dataset::Take;
use audio2rig_core::eval::{
    BaselineSet, Candidate, CandidateReport, Judge, baselines, ridge_split,
};
use audio2rig_core::formats::keys;
use audio2rig_core::metrics::Scores;
use audio2rig_core::{Error, Result};
use serde::Serialize;

use crate::show::takes;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Training publishes: version folders, or folders above them (the newest version of each
    /// shot is used). The baselines are fit on these.
    #[arg(long, required = true, num_args = 1..)]
    pub train: Vec<PathBuf>,
    /// The held-out publish (a version folder, or a folder with one publish under it).
    #[arg(long)]
    pub test: PathBuf,
    /// The training take that chooses ridge's penalty (a substring of its name; default: the
    /// last; a lone training take is cut in two and its second half chooses).
    #[arg(long)]
    pub validation: Option<String>,
    /// Key files (audio2rig-keys) to score.
    #[arg(long = "pred", num_args = 1..)]
    pub predictions: Vec<PathBuf>,
    /// Character config (TOML) with the face parts; default parts when absent.
    #[arg(long)]
    pub character: Option<PathBuf>,
    /// Folder for PNG plots of truth vs predictions.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Trained baselines to add beside the mean pose and ridge: `gru`, the direct-regression
    /// GRU (about 85 s of training on FACEGOOD's four takes).
    #[arg(long = "baseline", value_enum)]
    pub baselines: Vec<Baseline>,
    /// Seed of the trained baselines.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// A trained baseline of `eval` and `cv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Baseline {
    /// Log-mel -> three convolutions -> a bidirectional GRU -> the channels (value and velocity
    /// MSE, a fixed 400-step schedule).
    Gru,
}

/// `audio2rig eval`: the report as a table, or JSON.
pub fn run(args: EvalArgs, device: tch::Device) -> anyhow::Result<()> {
    let report = evaluate(&EvalOptions {
        train: args.train,
        test: args.test,
        validation: args.validation,
        predictions: args.predictions,
        character: args.character,
        plots: args.plots,
        baselines: BaselineSet {
            gru: args.baselines.contains(&Baseline::Gru).then(|| {
                audio2rig_core::baseline::GruConfig {
                    seed: args.seed,
                    ..Default::default()
                }
            }),
            device,
        },
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&report));
    }
    Ok(())
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Publishes the baselines (and the training mean) come from.
    pub train: Vec<PathBuf>,
    /// The publish to hold out (a version folder or a folder with exactly one publish under it).
    pub test: PathBuf,
    /// Which training take chooses ridge's penalty; default: the last one (the second half of a
    /// lone one).
    pub validation: Option<String>,
    /// Key files to score.
    pub predictions: Vec<PathBuf>,
    pub character: Option<PathBuf>,
    /// Where to write PNG plots (none when absent).
    pub plots: Option<PathBuf>,
    /// Trained baselines beside the mean pose and ridge.
    pub baselines: BaselineSet,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub test: String,
    pub frames: usize,
    pub channels: Vec<String>,
    pub train: Vec<String>,
    pub ridge_alpha: f64,
    pub ridge_validation: Vec<(f64, f64)>,
    pub candidates: Vec<CandidateReport>,
    pub plots: Vec<PathBuf>,
}

/// Scores the key files of `opts` (see the module docs).
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport> {
    let mut train = takes::load_all(&opts.train)?;
    let test = single(
        takes::load_all(std::slice::from_ref(&opts.test))?,
        &opts.test,
    )?;
    train.retain(|t| t.name != test.name);
    if train.is_empty() {
        return Err(Error::Invalid(
            "eval needs a training publish besides the held-out one".into(),
        ));
    }
    let (train, validation) =
        ridge_split(train, opts.validation.as_deref()).map_err(|e| match e {
            Error::Invalid(m) => Error::Invalid(format!("--validation {m}")),
            e => e,
        })?;
    let character = match &opts.character {
        Some(path) => Character::read(path)?,
        None => Character::new("default", test.fps),
    };
    let mut all_train = train.clone();
    all_train.push(validation.clone());
    let judge = Judge::new(&all_train, &test, &character)?;
    let (mut candidates, ridge) = baselines(&train, &validation, &judge, &opts.baselines)?;
    for path in &opts.predictions {
        let file = keys::read(path)?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into(),
        );
        candidates.push(Candidate::from_key_file(name, &file, test.fps));
    }
    let reports = candidates.iter().map(|c| judge.score(c)).collect();
    let mut plots = Vec::new();
    if let Some(dir) = &opts.plots {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(format!("eval_{}.png", test.name.replace('/', "_")));
        judge.plot(&path, &candidates, 6)?;
        plots.push(path);
    }
    Ok(EvalReport {
        test: test.name.clone(),
        frames: test.frame_count(),
        channels: judge.channels.clone(),
        train: all_train.iter().map(|t| t.name.clone()).collect(),
        ridge_alpha: ridge.alpha,
        ridge_validation: ridge.validation.clone(),
        candidates: reports,
        plots,
    })
}

fn single(mut takes: Vec<Take>, path: &Path) -> Result<Take> {
    match takes.len() {
        1 => Ok(takes.remove(0)),
        n => Err(Error::Invalid(format!(
            "{}: expected one held-out publish, found {n}",
            path.display()
        ))),
    }
}

/// The table a person reads: one row per candidate overall, then per part.
pub fn table(report: &EvalReport) -> String {
    let mut out = format!(
        "held out: {} ({} frames, {} moving channels); trained on {}\n",
        report.test,
        report.frames,
        report.channels.len(),
        report.train.join(", ")
    );
    let header = [
        "candidate",
        "part",
        "skill",
        "mae",
        "corr",
        "vel_mae",
        "jitter",
        "key_ratio",
        "key_f1",
    ];
    let mut rows: Vec<Vec<String>> = vec![header.iter().map(|s| s.to_string()).collect()];
    let row = |name: &str, part: &str, s: &Scores| {
        let f = |v: f64| {
            if v.is_finite() {
                format!("{v:.3}")
            } else {
                "-".into()
            }
        };
        vec![
            name.to_string(),
            part.to_string(),
            f(s.skill),
            f(s.mae),
            f(s.corr),
            f(s.vel_mae),
            f(s.jitter_ratio),
            f(s.key_count_ratio),
            f(s.key_f1),
        ]
    };
    for c in &report.candidates {
        rows.push(row(&c.name, "all", &c.overall));
    }
    let parts: Vec<&String> = report
        .candidates
        .first()
        .map(|c| c.parts.keys().collect())
        .unwrap_or_default();
    if parts.len() > 1 {
        for part in parts {
            for c in &report.candidates {
                if let Some(s) = c.parts.get(part) {
                    rows.push(row(&c.name, part, s));
                }
            }
        }
    }
    let widths: Vec<usize> = (0..header.len())
        .map(|i| rows.iter().map(|r| r[i].len()).max().unwrap_or(0))
        .collect();
    for r in &rows {
        let cells: Vec<String> = r
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, (cell, w))| {
                if i < 2 {
                    format!("{cell:<w$}")
                } else {
                    format!("{cell:>w$}")
                }
            })
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    for c in &report.candidates {
        if !c.missing_channels.is_empty() {
            out.push_str(&format!(
                "{}: {} moving channels not animated (scored as still): {}\n",
                c.name,
                c.missing_channels.len(),
                c.missing_channels.join(", ")
            ));
        }
    }
    out.push_str(&format!(
        "ridge penalty {} (chosen on the validation take)\n",
        report.ridge_alpha
    ));
    for p in &report.plots {
        out.push_str(&format!("plot: {}\n", p.display()));
    }
    out
}
