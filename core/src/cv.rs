//! Leave-one-take-out cross-validation of the networks beside the baselines (docs/design.md,
//! "Validation"). Every take with audio is held out once; for each seed the networks
//! train on the other takes exactly as `audio2rig train` would, key the held-out take's audio with
//! `audio2rig infer`'s defaults, and the key file is scored there with `audio2rig eval`'s judge,
//! beside ridge and the direct-regression GRU trained on the same takes.
//!
//! A change to the networks counts when it raises the mean skill without lowering the worst
//! fold; the seed spread says how much of a difference is noise.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::baseline::GruConfig;
use crate::character::Character;
use crate::dataset::Take;
use crate::eval::{BaselineSet, Candidate, Judge, baselines, gru_candidate, ridge_split};
use crate::infer::{InferOptions, Keying, Model};
use crate::metrics::Scores;
use crate::nets::{self, Progress, TrainConfig, TrainInput};
use crate::{Error, Result, plot};

/// The networks' key file (`infer`'s defaults).
pub const MODEL: &str = "model";
/// The networks' dense curve, a key on every frame (what the key file is reduced from).
pub const MODEL_DENSE: &str = "model dense";
pub const RIDGE: &str = "ridge";
pub const GRU: &str = "gru";

/// What to cross-validate.
pub struct CvOptions<'a> {
    pub character: &'a Character,
    pub takes: &'a [Take],
    /// The networks' config; its seed is replaced by each of `seeds`.
    pub config: TrainConfig,
    pub seeds: Vec<u64>,
    /// Train and score the networks (off: the baselines alone).
    pub model: bool,
    /// The GRU baseline (its seed replaced by each of `seeds`); none: not run.
    pub gru: Option<GruConfig>,
    /// Hold out only the takes whose names contain one of these (default: every take with audio).
    pub folds: Vec<String>,
    pub device: Device,
    /// Runs already made (by an interrupted run of the same options): not made again.
    pub done: Vec<CvRun>,
}

/// One candidate on one held-out take (and one seed, for the trained ones).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CvRun {
    pub fold: String,
    pub candidate: String,
    /// None for the deterministic candidates (ridge).
    pub seed: Option<u64>,
    pub scores: Scores,
    pub parts: BTreeMap<String, Scores>,
    /// Per channel (runs from before have none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub channels: BTreeMap<String, Scores>,
    /// Training wall seconds (the networks).
    pub seconds: Option<f64>,
}

/// A candidate over every fold and seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CvSummary {
    pub candidate: String,
    /// Means over every run (each fold weighs the same).
    pub skill: f64,
    pub corr: f64,
    pub jitter_ratio: f64,
    pub key_count_ratio: f64,
    pub key_f1: f64,
    /// Per fold, the skill averaged over the seeds.
    pub fold_skill: BTreeMap<String, f64>,
    /// The fold with the lowest skill, and that skill.
    pub worst_fold: (String, f64),
    /// Per seed, the skill averaged over the folds (one entry for a deterministic candidate).
    pub seed_skill: BTreeMap<String, f64>,
    /// max - min of `seed_skill`.
    pub seed_spread: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CvReport {
    pub takes: Vec<String>,
    pub folds: Vec<String>,
    pub seeds: Vec<u64>,
    pub config: TrainConfig,
    pub runs: Vec<CvRun>,
    pub summary: Vec<CvSummary>,
}

/// Runs the cross-validation; `progress` sees the networks' training and one message per run,
/// `record` every run as soon as it is scored (so that an interrupted run can resume).
pub fn run(
    opts: &CvOptions,
    progress: &mut dyn Progress,
    record: &mut dyn FnMut(&CvRun),
) -> Result<CvReport> {
    let folds = held_out(opts)?;
    let mut runs = Runs {
        opts,
        record,
        runs: Vec::new(),
    };
    let total = folds.len() * opts.seeds.len();
    for (fi, &held) in folds.iter().enumerate() {
        runs.fold(held, fi * opts.seeds.len(), total, progress)?;
    }
    let runs = runs.runs;
    let summary = summarise(&runs);
    Ok(CvReport {
        takes: opts.takes.iter().map(|t| t.name.clone()).collect(),
        folds: folds.iter().map(|&i| opts.takes[i].name.clone()).collect(),
        seeds: opts.seeds.clone(),
        config: opts.config.clone(),
        runs,
        summary,
    })
}

/// The takes to hold out (indexes into `opts.takes`), once the options are known to allow a run.
fn held_out(opts: &CvOptions) -> Result<Vec<usize>> {
    let with_audio: Vec<usize> = (0..opts.takes.len())
        .filter(|&i| !opts.takes[i].audio.is_empty())
        .collect();
    let folds: Vec<usize> = with_audio
        .iter()
        .copied()
        .filter(|&i| {
            opts.folds.is_empty()
                || opts
                    .folds
                    .iter()
                    .any(|f| opts.takes[i].name.contains(f.as_str()))
        })
        .collect();
    if with_audio.len() < 2 {
        return Err(Error::Invalid(format!(
            "cross-validation needs at least two takes with audio (one trains, one is held out), \
             got {}",
            with_audio.len()
        )));
    }
    if folds.is_empty() {
        return Err(Error::Invalid(format!(
            "no take with audio matches the folds {:?}",
            opts.folds
        )));
    }
    if opts.seeds.is_empty() {
        return Err(Error::Invalid(
            "cross-validation needs at least one seed".into(),
        ));
    }
    Ok(folds)
}

/// The runs made so far: those already done (`opts.done`) are taken as they are, new ones are
/// recorded as they are scored.
struct Runs<'a, 'o> {
    opts: &'a CvOptions<'o>,
    record: &'a mut dyn FnMut(&CvRun),
    runs: Vec<CvRun>,
}

/// One held-out take and what trains for it.
struct Fold<'a> {
    test: &'a Take,
    train: Vec<Take>,
    /// The training takes with audio (the baselines').
    audio_train: Vec<Take>,
    judge: Judge<'a>,
}

impl Runs<'_, '_> {
    fn done(&self, fold: &str, candidate: &str, seed: Option<u64>) -> Option<CvRun> {
        self.opts
            .done
            .iter()
            .find(|r| r.fold == fold && r.candidate == candidate && r.seed == seed)
            .cloned()
    }

    fn keep(&mut self, run: CvRun) {
        (self.record)(&run);
        self.runs.push(run);
    }

    /// Every run holding out take `held`: ridge, then per seed the GRU and the networks (`first`:
    /// the index of its first seed's run among all `total`).
    fn fold(
        &mut self,
        held: usize,
        first: usize,
        total: usize,
        progress: &mut dyn Progress,
    ) -> Result<()> {
        let opts = self.opts;
        let test = &opts.takes[held];
        let train: Vec<Take> = opts
            .takes
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != held)
            .map(|(_, t)| t.clone())
            .collect();
        let judge = Judge::new(&train, test, opts.character)?;
        // Ridge chooses its penalty on the last training take with audio, as `eval` does.
        let audio_train: Vec<Take> = train
            .iter()
            .filter(|t| !t.audio.is_empty())
            .cloned()
            .collect();
        let fold = Fold {
            test,
            train,
            audio_train,
            judge,
        };
        if let Some(r) = self.done(&test.name, RIDGE, None) {
            self.runs.push(r);
        } else {
            let (rest, validation) = ridge_split(fold.audio_train.clone(), None)?;
            let (candidates, _) =
                baselines(&rest, &validation, &fold.judge, &BaselineSet::default())?;
            if let Some(ridge) = candidates.iter().find(|c| c.name == RIDGE) {
                self.keep(score_run(&fold.judge, ridge, &test.name, None, None));
            }
        }
        for (si, &seed) in opts.seeds.iter().enumerate() {
            let at = format!(
                "run {}/{total}: {} held out, seed {seed}",
                first + si + 1,
                test.name
            );
            self.seed(&fold, seed, &at, progress)?;
        }
        Ok(())
    }

    /// The GRU's and the networks' runs of one fold with one seed.
    fn seed(
        &mut self,
        fold: &Fold,
        seed: u64,
        at: &str,
        progress: &mut dyn Progress,
    ) -> Result<()> {
        let (opts, test, judge) = (self.opts, fold.test, &fold.judge);
        if let Some(r) = self.done(&test.name, GRU, Some(seed)) {
            self.runs.push(r);
        } else if let Some(gru) = &opts.gru {
            progress.message(&format!("{at}: the GRU baseline"));
            let config = GruConfig {
                seed,
                ..gru.clone()
            };
            let started = std::time::Instant::now();
            let c = gru_candidate(&fold.audio_train, judge, &config, opts.device)?;
            let secs = started.elapsed().as_secs_f64();
            self.keep(score_run(judge, &c, &test.name, Some(seed), Some(secs)));
        }
        let made = [MODEL, MODEL_DENSE].map(|c| self.done(&test.name, c, Some(seed)));
        if let [Some(a), Some(b)] = made {
            self.runs.extend([a, b]);
        } else if opts.model {
            progress.message(&format!("{at}: the networks"));
            let started = std::time::Instant::now();
            let config = TrainConfig {
                seed,
                ..opts.config.clone()
            };
            let bundle = nets::train(
                &TrainInput {
                    character: opts.character,
                    takes: &fold.train,
                    publish_sha256: Vec::new(),
                    validation: None,
                    config,
                    parent: None,
                    device: opts.device,
                },
                progress,
            )?;
            let secs = started.elapsed().as_secs_f64();
            let model = Model::new(&bundle, opts.device)?;
            for (name, keying) in [(MODEL, Keying::Auto), (MODEL_DENSE, Keying::EveryFrame)] {
                let c = model_candidate(&model, test, name, keying)?;
                self.keep(score_run(judge, &c, &test.name, Some(seed), Some(secs)));
            }
        }
        let line: Vec<String> = self
            .runs
            .iter()
            .filter(|r| r.fold == test.name && r.seed.is_none_or(|s| s == seed))
            .map(|r| format!("{} {:.3}", r.candidate, r.scores.skill))
            .collect();
        progress.message(&format!("{at}: skill {}", line.join(", ")));
        Ok(())
    }
}

/// The held-out take keyed from its audio as `audio2rig infer` keys a WAV (its defaults, the
/// audio's first frame at the take's audio start).
fn model_candidate(model: &Model, test: &Take, name: &str, keying: Keying) -> Result<Candidate> {
    let opts = InferOptions {
        start_frame: test.audio_start_frame.round() as i64,
        keying,
        // A cast's model keys the take for its own character, in its own manner.
        character: (!test.character.is_empty()).then(|| test.character.clone()),
        settings: crate::formats::settings::Settings {
            manner: test.manner.clone(),
            ..Default::default()
        },
        ..InferOptions::default()
    };
    let channels = model
        .infer(&test.audio, &opts)?
        .into_iter()
        .map(|c| (c.name, c.keys))
        .collect();
    Ok(Candidate {
        name: name.into(),
        channels,
    })
}

fn score_run(
    judge: &Judge,
    candidate: &Candidate,
    fold: &str,
    seed: Option<u64>,
    seconds: Option<f64>,
) -> CvRun {
    let report = judge.score(candidate);
    CvRun {
        fold: fold.to_string(),
        candidate: candidate.name.clone(),
        seed,
        scores: report.overall,
        parts: report.parts,
        channels: report.channels,
        seconds,
    }
}

fn mean(v: impl IntoIterator<Item = f64>) -> f64 {
    let (s, n) = v
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// Per candidate (in order of first appearance): means, per-fold and per-seed skill.
pub fn summarise(runs: &[CvRun]) -> Vec<CvSummary> {
    let mut names: Vec<&str> = Vec::new();
    for r in runs {
        if !names.contains(&r.candidate.as_str()) {
            names.push(&r.candidate);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let mine: Vec<&CvRun> = runs.iter().filter(|r| r.candidate == name).collect();
            let mut by_fold: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            let mut by_seed: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            for r in &mine {
                by_fold
                    .entry(r.fold.clone())
                    .or_default()
                    .push(r.scores.skill);
                let seed = r.seed.map_or_else(|| "-".to_string(), |s| s.to_string());
                by_seed.entry(seed).or_default().push(r.scores.skill);
            }
            let fold_skill: BTreeMap<String, f64> =
                by_fold.into_iter().map(|(k, v)| (k, mean(v))).collect();
            let seed_skill: BTreeMap<String, f64> =
                by_seed.into_iter().map(|(k, v)| (k, mean(v))).collect();
            let worst_fold = fold_skill
                .iter()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(k, v)| (k.clone(), *v))
                .unwrap_or_default();
            let (lo, hi) = seed_skill
                .values()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                });
            let m = |f: fn(&Scores) -> f64| mean(mine.iter().map(|r| f(&r.scores)));
            CvSummary {
                candidate: name.to_string(),
                skill: m(|s| s.skill),
                corr: m(|s| s.corr),
                jitter_ratio: m(|s| s.jitter_ratio),
                key_count_ratio: m(|s| s.key_count_ratio),
                key_f1: m(|s| s.key_f1),
                fold_skill,
                worst_fold,
                seed_skill,
                seed_spread: if hi >= lo { hi - lo } else { 0.0 },
            }
        })
        .collect()
}

/// The table a person reads: skill per fold and seed, then per candidate the means, the worst
/// fold, the seed spread and, beside ridge, the margin on each fold.
pub fn table(report: &CvReport) -> String {
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            "-".into()
        }
    };
    let short = |name: &str| name.split('/').nth(1).unwrap_or(name).to_string();
    let mut out = String::new();
    out.push_str("skill per held-out take (key files; seeds in brackets)\n");
    let mut rows: Vec<Vec<String>> = vec![
        std::iter::once("candidate".to_string())
            .chain(report.folds.iter().map(|t| short(t)))
            .collect(),
    ];
    for s in &report.summary {
        let mut row = vec![s.candidate.clone()];
        for fold in &report.folds {
            let seeds: Vec<String> = report
                .runs
                .iter()
                .filter(|r| &r.fold == fold && r.candidate == s.candidate)
                .map(|r| f(r.scores.skill))
                .collect();
            row.push(match seeds.len() {
                0 => "-".into(),
                1 => seeds[0].clone(),
                _ => format!(
                    "{} ({})",
                    f(s.fold_skill.get(fold).copied().unwrap_or(f64::NAN)),
                    seeds.join(" ")
                ),
            });
        }
        rows.push(row);
    }
    out.push_str(&align(&rows));
    out.push('\n');
    let ridge = report.summary.iter().find(|s| s.candidate == RIDGE);
    let mut rows: Vec<Vec<String>> = vec![
        [
            "candidate",
            "skill",
            "corr",
            "jitter",
            "key_ratio",
            "key_f1",
            "worst fold",
            "seed spread",
            "vs ridge (worst fold)",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    ];
    for s in &report.summary {
        let vs_ridge = match ridge {
            Some(r) if s.candidate != RIDGE => {
                let worst = s
                    .fold_skill
                    .iter()
                    .filter_map(|(k, v)| r.fold_skill.get(k).map(|rv| (k, v - rv)))
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                match worst {
                    Some((k, d)) => format!("{:+.3} ({:+.3} {})", s.skill - r.skill, d, short(k)),
                    None => "-".into(),
                }
            }
            _ => "-".into(),
        };
        let seeds: Vec<String> = s.seed_skill.values().map(|v| f(*v)).collect();
        rows.push(vec![
            s.candidate.clone(),
            f(s.skill),
            f(s.corr),
            f(s.jitter_ratio),
            f(s.key_count_ratio),
            f(s.key_f1),
            format!("{} {}", f(s.worst_fold.1), short(&s.worst_fold.0)),
            if seeds.len() > 1 {
                format!("{} ({})", f(s.seed_spread), seeds.join(" "))
            } else {
                "-".into()
            },
            vs_ridge,
        ]);
    }
    out.push_str(&align(&rows));
    out
}

fn align(rows: &[Vec<String>]) -> String {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..cols)
        .map(|i| {
            rows.iter()
                .filter_map(|r| r.get(i))
                .map(|c| c.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for r in rows {
        let cells: Vec<String> = r
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    out
}

/// One PNG: skill per held-out take for every candidate, each seed a dot, the seed mean a line.
pub fn plot(report: &CvReport, path: &Path) -> Result<()> {
    let series: Vec<plot::FoldSeries> = report
        .summary
        .iter()
        .map(|s| plot::FoldSeries {
            label: s.candidate.clone(),
            points: report
                .folds
                .iter()
                .map(|fold| {
                    report
                        .runs
                        .iter()
                        .filter(|r| &r.fold == fold && r.candidate == s.candidate)
                        .map(|r| r.scores.skill)
                        .collect()
                })
                .collect(),
        })
        .collect();
    let folds: Vec<String> = report
        .folds
        .iter()
        .map(|t| t.split('/').nth(1).unwrap_or(t).to_string())
        .collect();
    plot::write_folds_png(
        path,
        "leave-one-take-out skill (dots: seeds, lines: their mean)",
        &folds,
        &series,
    )
}
