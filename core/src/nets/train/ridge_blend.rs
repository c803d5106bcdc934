//! The ridge blend (`audio.ridge_share`, docs/networks.md "Ridge blend"): ridge cross-fitted
//! like the AudioNets (fold k on every take with audio but member k's held-out one), its penalty
//! chosen on those held-out takes, then refit on every take for inference
//! ([`crate::nets::ridge_head`]). Its share of the curve is the config's: the least-squares
//! share on the held-out takes came out 0.6-0.7 on FACEGOOD and lost up to 0.08 skill (one
//! AudioNet's held-out curve errs more than the ensemble's the key file is made from, so the
//! share fit there overrates ridge; docs/experiments.md, "Ridge blend").
//!
//! The normal equations come from sums over each take's design rows, built a chunk of frames
//! at a time: fold k's are every take's less its held-out take's, so no design matrix is ever
//! whole in memory, and the rows are multiplied once, not once per fold.

use tch::{Kind, Tensor};

use super::PartContext;
use super::key_rate::member_of;
use crate::Result;
use crate::baseline::RidgeConfig;
use crate::baseline::ridge::Moments;
use crate::infer::{PartDense, blend_ridge};
use crate::nets::bundle::{PartHeader, PartNets, RidgeBlend};
use crate::nets::data::{self, TakeTensors};
use crate::nets::ridge_head::{self, RidgeHead};

/// The weights a conditioned cast tries for the other members' takes in each member's ridge
/// fit (`audio.ridge_cast`): its own takes alone, a little of the others', or all of them alike
/// (one map, as outside casts). The held-out takes choose, with the penalty.
pub(crate) const BORROWS: [f64; 3] = [0.0, 0.25, 1.0];

/// Fits the heads, applies the blend to the held-out curves `dense` (member k's on
/// `holdouts[k]`) and sets the heads' weights; returns the blend (`None`: the part has no head).
/// The held-out scores after it are in-sample for the penalty (and a cast's borrow).
pub(super) fn fit_ridge_blend(
    ctx: &PartContext,
    nets: &PartNets,
    header: &PartHeader,
    dense: &mut [PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
) -> Result<Option<RidgeBlend>> {
    if nets.ridge.is_empty() {
        return Ok(None);
    }
    let _guard = tch::no_grad_guard();
    // In a conditioned cast each member's takes are a group with a head of its own.
    let cast = !ctx.character.conditioned_members().is_empty();
    let group = |take: usize| cast.then(|| member_of(ctx, take)).flatten();
    // The baseline's candidate penalties (multiples of the mean eigenvalue).
    let alphas = RidgeConfig::default().alphas;
    let borrows: &[f64] = if cast { &BORROWS } else { &[1.0] };
    let targets: Vec<Tensor> = tensors.iter().map(|t| targets(&t.raw)).collect();
    // The sums over every take with audio, each group's, and each held-out take's own: a fold's
    // are the total less its held-out take's; in a cast, its group's less its held-out take's
    // plus the borrow times the other groups'.
    let width = ridge_head::width(ctx.rate, ctx.bands);
    let empty = || Moments::new(width, header.channels.len() as i64);
    let mut total = empty();
    let mut groups: Vec<Moments> = if cast {
        nets.ridge.iter().map(|_| empty()).collect()
    } else {
        Vec::new()
    };
    let mut own = Vec::with_capacity(holdouts.len());
    for (i, t) in tensors.iter().enumerate() {
        let Some(f) = &t.features else { continue };
        let m = ridge_head::moments(f, t.frames, ctx.rate, &targets[i]);
        total = total.combined(&m, 1.0);
        if let Some(g) = group(i).and_then(|g| groups.get_mut(g)) {
            *g = g.combined(&m, 1.0);
        }
        if holdouts.contains(&i) {
            own.push((i, m));
        }
    }
    // A member's sums with `borrow` of the others' (a take of no member: every take's, copied).
    let fitted = |g: Option<usize>, borrow: f64| -> Moments {
        match g.and_then(|g| groups.get(g)) {
            Some(mine) => mine.combined(&total.combined(mine, -1.0), borrow),
            None => total.combined(&empty(), 0.0),
        }
    };
    // Per fold, borrow and penalty, ridge's held-out curve `[frames, channels]`.
    let mut held: Vec<Vec<Vec<Tensor>>> = Vec::with_capacity(holdouts.len());
    for &h in holdouts {
        let (_, m) = own
            .iter()
            .find(|(i, _)| *i == h)
            .expect("held-out takes have audio");
        let t = &tensors[h];
        let f = t.features.as_ref().expect("held-out takes have audio");
        let mut per_borrow = Vec::with_capacity(borrows.len());
        for &b in borrows {
            let normal = if cast {
                fitted(group(h), b).combined(m, -1.0).normal()?
            } else {
                total.combined(m, -1.0).normal()?
            };
            let scale = normal.mean_eigenvalue()?;
            per_borrow.push(
                alphas
                    .iter()
                    .map(|a| RidgeHead::solved(&normal, a * scale).predict(f, t.frames, ctx.rate))
                    .collect(),
            );
        }
        held.push(per_borrow);
    }
    // The borrow and penalty whose curves have the lowest mean of `1 - skill` over the held-out
    // takes.
    let loss = |b: usize, a: usize| -> f64 {
        holdouts
            .iter()
            .zip(&held)
            .map(|(&h, p)| {
                let sse = ((&p[b][a] - &targets[h]).square() * moving_mask(header, &tensors[h]))
                    .sum(Kind::Double)
                    .double_value(&[]);
                sse / variance(header, &tensors[h]).max(1e-12)
            })
            .sum()
    };
    let (best_b, best_a) = (0..borrows.len())
        .flat_map(|b| (0..alphas.len()).map(move |a| (b, a)))
        .map(|ba| (ba, loss(ba.0, ba.1)))
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .map_or((0, 0), |(ba, _)| ba);
    let blend = RidgeBlend {
        share: ctx.config.audio.ridge_share,
        alpha: alphas[best_a],
        smooth: ctx.config.audio.ridge_smooth,
        borrow: cast.then_some(borrows[best_b]),
    };
    for (d, p) in dense.iter_mut().zip(&held) {
        blend_ridge(
            d,
            &data::columns(&p[best_b][best_a]),
            &blend,
            &header.fallback,
        );
    }
    for (g, head) in nets.ridge.iter().enumerate() {
        let normal = if cast {
            fitted(Some(g), borrows[best_b]).normal()?
        } else {
            total.normal()?
        };
        head.set(&RidgeHead::solved(
            &normal,
            alphas[best_a] * normal.mean_eigenvalue()?,
        ));
    }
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

/// Whether the penalty is chosen on channel `ch` of a take: the take has it, and it follows the
/// audio (not in the fallback).
fn scored(header: &PartHeader, take: &TakeTensors, ch: usize) -> bool {
    take.has[ch] && !header.fallback.contains(&header.channels[ch])
}

/// `[1, channels]`: 1 on the [`scored`] channels.
fn moving_mask(header: &PartHeader, take: &TakeTensors) -> Tensor {
    let m: Vec<f64> = (0..header.channels.len())
        .map(|ch| f64::from(u8::from(scored(header, take, ch))))
        .collect();
    Tensor::from_slice(&m).view([1, -1])
}

/// A take's squared deviation from the part's means over the [`scored`] channels (value
/// units): what its skill divides by.
fn variance(header: &PartHeader, t: &TakeTensors) -> f64 {
    (0..header.channels.len())
        .filter(|&ch| scored(header, t, ch))
        .map(|ch| {
            let m = header.mean[ch];
            t.raw[ch].iter().map(|v| (v - m).powi(2)).sum::<f64>()
        })
        .sum()
}
