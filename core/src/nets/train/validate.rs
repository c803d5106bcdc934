//! Scores on a held-out take: the decoded curve keyed by the reduction rule, and, where KeyNet
//! trained, the key file's curves through KeyNet's keys with each slope source.

use super::PartContext;
use crate::curve;
use crate::formats::settings::{Settings, TangentFilter};
use crate::infer::{Keying, PartDense, channel_rule, part_keys};
use crate::metrics::{self, Scores, Series};
use crate::nets::bundle::{PartHeader, SlopeSource};
use crate::nets::data::TakeTensors;

/// One held-out take's scores.
pub(super) struct HeldOut {
    /// The decoded curve keyed by the reduction rule (the key file where KeyNet did not train).
    dense: Scores,
    /// KeyNet's keys with its own slopes, and with the decoded curve's; and how well each
    /// rebuilds the decoded curve (skill against it).
    keynet: Option<[(Scores, f64); 2]>,
}

impl HeldOut {
    /// Over several held-out takes: the dense scores, the key file's scores and the slope source
    /// that rebuilt the decoded curves better on average.
    pub(super) fn combine(held: &[HeldOut], keynet: bool) -> (Scores, Scores, SlopeSource) {
        let held: Vec<&HeldOut> = held.iter().collect();
        let dense = Self::dense_scores(&held);
        if !keynet {
            return (dense, dense, SlopeSource::Decoded);
        }
        let source = if Self::mean_rebuild(&held, true) >= Self::mean_rebuild(&held, false) {
            SlopeSource::Keynet
        } else {
            SlopeSource::Decoded
        };
        (dense, Self::keynet_scores(&held, source), source)
    }

    /// The mean over `held` of the decoded curves' scores, keyed by the reduction rule.
    pub(super) fn dense_scores(held: &[&HeldOut]) -> Scores {
        metrics::mean_scores(&held.iter().map(|h| h.dense).collect::<Vec<_>>())
    }

    /// The mean over `held` of KeyNet's keys' scores with the slopes from `source`.
    pub(super) fn keynet_scores(held: &[&HeldOut], source: SlopeSource) -> Scores {
        let i = usize::from(source == SlopeSource::Decoded);
        let keys: Vec<Scores> = held
            .iter()
            .filter_map(|h| h.keynet.as_ref().map(|k| k[i].0))
            .collect();
        metrics::mean_scores(&keys)
    }

    /// The mean rebuild skill of KeyNet's keys with its slopes (`keynet`) or the decoded curve's.
    pub(super) fn mean_rebuild(held: &[&HeldOut], keynet: bool) -> Option<f64> {
        let i = usize::from(!keynet);
        let v: Vec<f64> = held
            .iter()
            .filter_map(|h| h.keynet.as_ref().map(|k| k[i].1))
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// How many channels the take had to score (0: it lacks all of the part's).
    pub(super) fn channels(&self) -> usize {
        self.dense.channels
    }
}

/// Scores `dense` (the part's curves on held-out take `take`) against its truth.
pub(super) fn held_out_metrics(
    dense: &PartDense,
    header: &PartHeader,
    take: &TakeTensors,
    ctx: &PartContext,
) -> HeldOut {
    let n = take.frames;
    let start = take.start_frame as f64;
    // Only the channels the take has are scored (a cast's member may lack some).
    let kept = |series: Vec<Series>| -> Vec<Series> {
        series
            .into_iter()
            .zip(&take.has)
            .filter_map(|(s, &has)| has.then_some(s))
            .collect()
    };
    let mean: Vec<f64> = header
        .mean
        .iter()
        .zip(&take.has)
        .filter_map(|(&m, &has)| has.then_some(m))
        .collect();
    let truth: Vec<Series> = take
        .raw
        .iter()
        .zip(&take.key_frames)
        .map(|(v, k)| Series {
            values: v.clone(),
            key_frames: k.clone(),
        })
        .collect();
    let truth = kept(truth);
    // The rule's keys as the key file would have them (at the part's key rate).
    let dense_series: Vec<Series> = dense
        .values
        .iter()
        .zip(&dense.channels)
        .map(|(v, name)| {
            let keys = channel_rule(dense, &header.fallback, name, 1.0).reduce(v, start);
            Series {
                values: curve::sample(&keys, start, n),
                key_frames: keys.iter().map(|k| k.frame).collect(),
            }
        })
        .collect();
    let dense_scores = metrics::score(&truth, &kept(dense_series), &mean);
    if !header.has_key_net {
        return HeldOut {
            dense: dense_scores,
            keynet: None,
        };
    }
    let part = ctx.character.parts.iter().find(|p| p.name == header.name);
    let decoded: Vec<Series> = dense
        .values
        .iter()
        .map(|v| Series {
            values: v.clone(),
            key_frames: Vec::new(),
        })
        .collect();
    let decoded = kept(decoded);
    let keyed = |tangent: TangentFilter| -> (Scores, f64) {
        let settings = Settings {
            filters: Some(crate::formats::settings::Filters {
                tangent: Some(tangent),
                ..Default::default()
            }),
            ..Settings::default()
        };
        let series: Vec<Series> = part_keys(
            dense,
            header,
            part,
            &settings,
            take.start_frame,
            ctx.config.keys.min_spacing,
            Keying::KeyNet,
        )
        .into_iter()
        .map(|ch| Series {
            values: curve::sample(&ch.keys, start, n),
            key_frames: ch.keys.iter().map(|k| k.frame).collect(),
        })
        .collect();
        let series = kept(series);
        (
            metrics::score(&truth, &series, &mean),
            metrics::score(&decoded, &series, &mean).skill,
        )
    };
    HeldOut {
        dense: dense_scores,
        keynet: Some([keyed(TangentFilter::Model), keyed(TangentFilter::Clamped)]),
    }
}
