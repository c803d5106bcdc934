//! The eval harness: a prediction (a key file's curves, or a baseline keyed by the reduction rule)
//! scored against a held-out take with every metric of docs/design.md ("Metrics"), overall and per
//! face part.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use tch::Device;

use crate::baseline::{GruBaseline, GruConfig, Ridge, RidgeConfig};
use crate::character::Character;
use crate::curve::{self, Key, Reduction};
use crate::dataset::{Take, channel_means, moving_channels};
use crate::formats::keys::KeyFile;
use crate::metrics::{self, Scores, Series};
use crate::plot;
use crate::{Error, Result};

/// Something to score: keys per channel on the held-out take's frame axis.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub name: String,
    pub channels: BTreeMap<String, Vec<Key>>,
}

impl Candidate {
    /// A key file's curves, moved to `fps` if it was written at another rate.
    pub fn from_key_file(name: impl Into<String>, file: &KeyFile, fps: f64) -> Self {
        let channels = file
            .channels
            .iter()
            .map(|c| {
                let keys = if file.fps == fps {
                    c.keys.clone()
                } else {
                    curve::retime_keys(&c.keys, file.fps, fps)
                };
                (c.name.clone(), keys)
            })
            .collect();
        Candidate {
            name: name.into(),
            channels,
        }
    }

    /// Dense curves keyed by the reduction rule, as an animator would get them from a dense tool.
    pub fn from_dense(
        name: impl Into<String>,
        channels: &[String],
        dense: &[Vec<f64>],
        start_frame: i64,
    ) -> Self {
        let reduction = Reduction::default();
        let channels = channels
            .iter()
            .zip(dense)
            .map(|(c, values)| (c.clone(), reduction.reduce(values, start_frame as f64)))
            .collect();
        Candidate {
            name: name.into(),
            channels,
        }
    }
}

/// The scores of one candidate.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateReport {
    pub name: String,
    pub overall: Scores,
    pub parts: BTreeMap<String, Scores>,
    /// Per judged channel: the style statistics (amplitude, key count) channel by channel.
    pub channels: BTreeMap<String, Scores>,
    /// Moving channels the candidate does not animate (scored as held at the training mean).
    pub missing_channels: Vec<String>,
}

/// What an evaluation is measured over: the held-out take, the channels that move in training and
/// their training means, and the face parts.
pub struct Judge<'a> {
    pub test: &'a Take,
    pub channels: Vec<String>,
    pub train_mean: BTreeMap<String, f64>,
    pub character: &'a Character,
}

impl<'a> Judge<'a> {
    pub fn new(train: &[Take], test: &'a Take, character: &'a Character) -> Result<Self> {
        let channels: Vec<String> = moving_channels(train)
            .into_iter()
            .filter(|c| test.channel_index(c).is_some())
            .collect();
        if channels.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: none of the channels that move in training is in the held-out take",
                test.name
            )));
        }
        Ok(Judge {
            test,
            channels,
            train_mean: channel_means(train),
            character,
        })
    }

    fn part_name(&self, channel: &str) -> String {
        self.character
            .part_of(channel)
            .map_or_else(|| "other".to_string(), |p| p.name.clone())
    }

    /// The candidate's curve per judged channel, sampled at every frame of the held-out take.
    pub fn sampled(&self, candidate: &Candidate) -> Vec<Series> {
        let n = self.test.frame_count();
        self.channels
            .iter()
            .map(|c| match candidate.channels.get(c) {
                Some(keys) => Series {
                    values: curve::sample(keys, self.test.start_frame as f64, n),
                    key_frames: keys.iter().map(|k| k.frame).collect(),
                },
                None => Series {
                    values: vec![self.train_mean[c]; n],
                    key_frames: Vec::new(),
                },
            })
            .collect()
    }

    pub fn truth(&self) -> Vec<Series> {
        self.channels
            .iter()
            .map(|c| {
                let i = self
                    .test
                    .channel_index(c)
                    .expect("judged channels are in the test take");
                Series {
                    values: self.test.values[i].clone(),
                    key_frames: self.test.keys[i].iter().map(|k| k.frame).collect(),
                }
            })
            .collect()
    }

    pub fn score(&self, candidate: &Candidate) -> CandidateReport {
        let truth = self.truth();
        let pred = self.sampled(candidate);
        let means: Vec<f64> = self.channels.iter().map(|c| self.train_mean[c]).collect();
        let overall = metrics::score(&truth, &pred, &means);
        let mut by_part: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for (i, c) in self.channels.iter().enumerate() {
            by_part.entry(self.part_name(c)).or_default().push(i);
        }
        let parts = by_part
            .into_iter()
            .map(|(part, idx)| {
                let pick = |v: &[Series]| idx.iter().map(|&i| v[i].clone()).collect::<Vec<_>>();
                let m: Vec<f64> = idx.iter().map(|&i| means[i]).collect();
                (part, metrics::score(&pick(&truth), &pick(&pred), &m))
            })
            .collect();
        let channels = (self.channels.iter().enumerate())
            .map(|(i, c)| {
                let one = |v: &[Series]| [v[i].clone()];
                (
                    c.clone(),
                    metrics::score(&one(&truth), &one(&pred), &[means[i]]),
                )
            })
            .collect();
        let missing_channels = self
            .channels
            .iter()
            .filter(|c| !candidate.channels.contains_key(*c))
            .cloned()
            .collect();
        CandidateReport {
            name: candidate.name.clone(),
            overall,
            parts,
            channels,
            missing_channels,
        }
    }

    /// One PNG: truth and every candidate on the `count` channels that move most in the take.
    pub fn plot(&self, path: &Path, candidates: &[Candidate], count: usize) -> Result<()> {
        let truth = self.truth();
        let mut order: Vec<usize> = (0..truth.len()).collect();
        order.sort_by(|&a, &b| {
            metrics::std(&truth[b].values).total_cmp(&metrics::std(&truth[a].values))
        });
        let sampled: Vec<Vec<Series>> = candidates.iter().map(|c| self.sampled(c)).collect();
        let panels: Vec<plot::Panel> = order
            .iter()
            .take(count)
            .map(|&i| {
                let mut traces = vec![plot::Trace {
                    label: "truth",
                    values: &truth[i].values,
                    key_frames: &truth[i].key_frames,
                }];
                for (c, s) in candidates.iter().zip(&sampled) {
                    traces.push(plot::Trace {
                        label: &c.name,
                        values: &s[i].values,
                        key_frames: &s[i].key_frames,
                    });
                }
                plot::Panel {
                    channel: &self.channels[i],
                    traces,
                }
            })
            .collect();
        let title = format!("{}: truth vs predictions (dots are keys)", self.test.name);
        plot::write_png(path, &title, self.test.start_frame as f64, &panels)
    }
}

/// The trained baselines an evaluation includes beside the mean pose and ridge.
#[derive(Debug, Clone)]
pub struct BaselineSet {
    /// The direct-regression GRU, trained on every training take.
    pub gru: Option<GruConfig>,
    pub device: Device,
}

impl Default for BaselineSet {
    fn default() -> Self {
        BaselineSet {
            gru: None,
            device: Device::Cpu,
        }
    }
}

/// The takes ridge fits on and the one that chooses its penalty: the one whose name contains
/// `named`, or the last. A lone take is cut in two, its second half choosing (a character's
/// first shot: docs/networks.md, "One shot").
pub fn ridge_split(mut train: Vec<Take>, named: Option<&str>) -> Result<(Vec<Take>, Take)> {
    let at = match named {
        Some(name) => train
            .iter()
            .position(|t| t.name.contains(name))
            .ok_or_else(|| Error::Invalid(format!("{name}: no training take matches")))?,
        None => (train.len().checked_sub(1))
            .ok_or_else(|| Error::Invalid("ridge needs a training take".into()))?,
    };
    if train.len() == 1 {
        let mut halves = train[0].cut(2);
        let second = halves.remove(1);
        return Ok((halves, second));
    }
    let validation = train.remove(at);
    Ok((train, validation))
}

/// The built-in baselines, keyed by the reduction rule: the mean pose, ridge regression fit on
/// `train` with its penalty chosen on `validation`, and those of `set`.
pub fn baselines(
    train: &[Take],
    validation: &Take,
    judge: &Judge,
    set: &BaselineSet,
) -> Result<(Vec<Candidate>, Ridge)> {
    let all: Vec<Take> = train
        .iter()
        .chain(std::iter::once(validation))
        .cloned()
        .collect();
    let means = channel_means(&all);
    let n = judge.test.frame_count();
    let start = judge.test.start_frame;
    let still: Vec<Vec<f64>> = judge.channels.iter().map(|c| vec![means[c]; n]).collect();
    let ridge = Ridge::fit(train, validation, &judge.channels, RidgeConfig::default())?;
    let dense = ridge.predict(judge.test)?;
    let mut out = vec![
        Candidate::from_dense("mean pose", &judge.channels, &still, start),
        Candidate::from_dense("ridge", &judge.channels, &dense, start),
    ];
    if let Some(config) = &set.gru {
        out.push(gru_candidate(&all, judge, config, set.device)?);
    }
    Ok((out, ridge))
}

/// The GRU baseline trained on `train`, its curves on the judged take keyed by the reduction rule.
pub fn gru_candidate(
    train: &[Take],
    judge: &Judge,
    config: &GruConfig,
    device: Device,
) -> Result<Candidate> {
    let gru = GruBaseline::fit(train, &judge.channels, config, device)?;
    let dense = gru.predict(judge.test)?;
    Ok(Candidate::from_dense(
        "gru",
        &judge.channels,
        &dense,
        judge.test.start_frame,
    ))
}
