//! The ridge blend (`audio.ridge_share`, docs/networks.md "Ridge blend"): ridge cross-fitted
//! like the AudioNets (fold k on every take with audio but member k's held-out one), its penalty
//! chosen on those held-out takes, then refit on every take for inference
//! ([`crate::nets::ridge_head`]). Its share of the curve is the config's: the least-squares
//! share on the held-out takes came out 0.6-0.7 on FACEGOOD and lost up to 0.08 skill (one
//! AudioNet's held-out curve errs more than the ensemble's the key file is made from, so the
//! share fit there overrates ridge; docs/experiments.md, "Ridge blend").

use tch::{Kind, Tensor};

use super::PartContext;
use crate::Result;
use crate::baseline::RidgeConfig;
use crate::baseline::ridge::Normal;
use crate::infer::{PartDense, blend_ridge};
use crate::nets::bundle::{PartHeader, PartNets, RidgeBlend};
use crate::nets::data::{self, TakeTensors};
use crate::nets::ridge_head;

/// Fits the head, applies the blend to the held-out curves `dense` (member k's on `holdouts[k]`)
/// and sets the head's weights; returns the blend (`None`: the part has no head). The held-out
/// scores after it are in-sample for the penalty.
pub(super) fn fit_ridge_blend(
    ctx: &PartContext,
    nets: &PartNets,
    header: &PartHeader,
    dense: &mut [PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
) -> Result<Option<RidgeBlend>> {
    let Some(head) = &nets.ridge else {
        return Ok(None);
    };
    let _guard = tch::no_grad_guard();
    // The baseline's candidate penalties (multiples of the mean eigenvalue).
    let alphas = RidgeConfig::default().alphas;
    let rows: Vec<Option<(Tensor, Tensor)>> = tensors
        .iter()
        .map(|t| {
            t.features.as_ref().map(|f| {
                let x = ridge_head::windows(f, t.frames, ctx.rate);
                (x, targets(&t.raw))
            })
        })
        .collect();
    let stack = |skip: Option<usize>| -> Result<Normal> {
        let (xs, ys): (Vec<&Tensor>, Vec<&Tensor>) = rows
            .iter()
            .enumerate()
            .filter(|&(i, _)| Some(i) != skip)
            .filter_map(|(_, r)| r.as_ref().map(|(x, y)| (x, y)))
            .unzip();
        Normal::new(&Tensor::cat(&xs, 0), &Tensor::cat(&ys, 0))
    };
    // Per fold and penalty, ridge's held-out curve `[frames, channels]`.
    let mut held: Vec<Vec<Tensor>> = Vec::with_capacity(holdouts.len());
    for &h in holdouts {
        let normal = stack(Some(h))?;
        let scale = normal.mean_eigenvalue()?;
        let (x, _) = rows[h].as_ref().expect("held-out takes have audio");
        held.push(
            alphas
                .iter()
                .map(|a| ridge_head::predict_rows(&normal, a * scale, x))
                .collect(),
        );
    }
    // The penalty whose curves have the lowest mean of `1 - skill` over the held-out takes.
    let loss = |a: usize| -> f64 {
        holdouts
            .iter()
            .zip(&held)
            .map(|(&h, p)| {
                let (_, y) = rows[h].as_ref().expect("held-out takes have audio");
                let sse = ((&p[a] - y).square() * moving_mask(header, &tensors[h]))
                    .sum(Kind::Double)
                    .double_value(&[]);
                sse / variance(header, &tensors[h]).max(1e-12)
            })
            .sum()
    };
    let best = (0..alphas.len())
        .map(|a| (a, loss(a)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(a, _)| a);
    let blend = RidgeBlend {
        share: ctx.config.audio.ridge_share,
        alpha: alphas[best],
        smooth: ctx.config.audio.ridge_smooth,
    };
    for (d, p) in dense.iter_mut().zip(&held) {
        blend_ridge(d, &data::columns(&p[best]), &blend, &header.fallback);
    }
    let normal = stack(None)?;
    head.set(&normal, alphas[best] * normal.mean_eigenvalue()?);
    Ok(Some(blend))
}

/// `[frames, channels]` (double) from `[channels][frames]`.
fn targets(raw: &[Vec<f64>]) -> Tensor {
    let frames = raw.first().map_or(0, Vec::len) as i64;
    let flat: Vec<f64> = raw.iter().flatten().copied().collect();
    Tensor::from_slice(&flat)
        .view([raw.len() as i64, frames])
        .transpose(0, 1)
}

/// `[1, channels]` 1 on the channels the penalty is chosen on: the take has them, and they follow the
/// audio (not in the fallback).
fn moving_mask(header: &PartHeader, take: &TakeTensors) -> Tensor {
    let m: Vec<f64> = header
        .channels
        .iter()
        .zip(&take.has)
        .map(|(c, &has)| f64::from(u8::from(has && !header.fallback.contains(c))))
        .collect();
    Tensor::from_slice(&m).view([1, -1])
}

/// A take's squared deviation from the part's means over the channels of [`moving_mask`] (value
/// units): what its skill divides by.
fn variance(header: &PartHeader, t: &TakeTensors) -> f64 {
    (header.channels.iter().enumerate())
        .filter(|&(ch, name)| t.has[ch] && !header.fallback.contains(name))
        .map(|(ch, _)| {
            let m = header.mean[ch];
            t.raw[ch].iter().map(|v| (v - m).powi(2)).sum::<f64>()
        })
        .sum()
}
