//! The calibration lines (`audio.calibrate`, docs/networks.md, "Calibration"): per channel that
//! follows the audio, the least-squares line from the held-out curves to the truth, once over
//! every held-out take and, in a conditioned cast, per member over its own. The shared weights of
//! a cast pull each member's motion towards the cast's, and the networks regress towards the mean
//! on takes they did not see; a member's own line undoes what its held-out takes show of both.

use super::PartContext;
use super::key_rate::member_of;
use crate::infer::PartDense;
use crate::metrics;
use crate::nets::bundle::PartHeader;
use crate::nets::config::Calibrate;
use crate::nets::data::TakeTensors;

/// Fits `header.calibration` (and `member_calibration` in a conditioned cast) on the held-out
/// curves (value units) and applies each take's line to its curves. The held-out scores after it
/// are in-sample for these two numbers per channel.
pub(super) fn calibrate(
    ctx: &PartContext,
    header: &mut PartHeader,
    dense: &mut [PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
) {
    let mode = ctx.config.audio.calibrate;
    let max_gain = ctx.config.audio.calibrate_max_gain;
    let members = ctx.character.conditioned_members().len();
    if mode == Calibrate::Off || (mode == Calibrate::Cast && members == 0) {
        return;
    }
    let every: Vec<usize> = (0..holdouts.len()).collect();
    let pooled = lines(header, dense, tensors, holdouts, &every, max_gain);
    let member_lines: Vec<Vec<(f64, f64)>> = (0..members)
        .map(|m| {
            let own: Vec<usize> = every
                .iter()
                .copied()
                .filter(|&k| member_of(ctx, holdouts[k]) == Some(m))
                .collect();
            if own.is_empty() {
                pooled.clone()
            } else {
                lines(header, dense, tensors, holdouts, &own, max_gain)
            }
        })
        .collect();
    for (k, d) in dense.iter_mut().enumerate() {
        let line = member_of(ctx, holdouts[k]).map_or(&pooled, |m| &member_lines[m]);
        for (values, &(offset, gain)) in d.values.iter_mut().zip(line) {
            for v in values {
                *v = offset + gain * *v;
            }
        }
    }
    // In normalised units: (offset + gain * (mean + std * v) - mean) / std.
    let normalised = |line: &[(f64, f64)]| -> Vec<[f64; 2]> {
        line.iter()
            .enumerate()
            .map(|(ch, &(offset, gain))| {
                let (m, s) = (header.mean[ch], header.std[ch]);
                [(offset + (gain - 1.0) * m) / s, gain]
            })
            .collect()
    };
    // In a cast the pooled line serves a condition that names no member.
    header.calibration = normalised(&pooled);
    header.member_calibration = member_lines.iter().map(|l| normalised(l)).collect();
}

/// Per channel `(offset, gain)` in value units over the held-out curves `picked` (indices into
/// `dense` and `holdouts`), pooling the frames of the takes that have the channel. Fallback
/// channels, and channels no picked take has, keep the identity.
fn lines(
    header: &PartHeader,
    dense: &[PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
    picked: &[usize],
    max_gain: f64,
) -> Vec<(f64, f64)> {
    (0..header.channels.len())
        .map(|ch| {
            if header.fallback.contains(&header.channels[ch]) {
                return (0.0, 1.0);
            }
            let (mut pred, mut truth) = (Vec::new(), Vec::new());
            for &k in picked {
                let t = &tensors[holdouts[k]];
                if t.has[ch] {
                    pred.extend_from_slice(&dense[k].values[ch]);
                    truth.extend_from_slice(&t.raw[ch]);
                }
            }
            if pred.is_empty() {
                (0.0, 1.0)
            } else {
                bounded_line(&pred, &truth, max_gain)
            }
        })
        .collect()
}

/// The least-squares line `truth ~ offset + gain * pred` with the gain held within 0-`max_gain`
/// (the offset refit for it); a still `pred` keeps gain 1.
fn bounded_line(pred: &[f64], truth: &[f64], max_gain: f64) -> (f64, f64) {
    let (mp, mt) = (metrics::mean(pred), metrics::mean(truth));
    let (mut cov, mut var) = (0.0, 0.0);
    for (p, t) in pred.iter().zip(truth) {
        cov += (p - mp) * (t - mt);
        var += (p - mp).powi(2);
    }
    // A still prediction (up to rounding) has no line to fit.
    let gain = if var > 1e-12 * pred.len() as f64 {
        (cov / var).clamp(0.0, max_gain)
    } else {
        1.0
    };
    (mt - gain * mp, gain)
}

#[cfg(test)]
mod tests {
    use super::bounded_line;
    use crate::metrics::mean;

    #[test]
    fn the_line_shrinks_overshoot_and_amplifies_up_to_its_bound() {
        // The prediction moves twice as much as the truth, around an offset: gain 1/2.
        let truth: Vec<f64> = (0..50).map(|i| (i as f64 * 0.3).sin()).collect();
        let pred: Vec<f64> = truth.iter().map(|t| 0.4 + 2.0 * t).collect();
        let (offset, gain) = bounded_line(&pred, &truth, 1.0);
        assert!(
            (gain - 0.5).abs() < 1e-9 && (offset + 0.2).abs() < 1e-9,
            "{offset} {gain}"
        );
        // Half the motion: bound 1 leaves it (the mean moved onto the truth's), bound 2 doubles
        // it, bound 1.5 stops there.
        let small: Vec<f64> = truth.iter().map(|t| 1.0 + 0.5 * t).collect();
        let (offset, gain) = bounded_line(&small, &truth, 1.0);
        assert_eq!(gain, 1.0);
        assert!((offset - (mean(&truth) - mean(&small))).abs() < 1e-9);
        let (offset, gain) = bounded_line(&small, &truth, 2.0);
        assert!((gain - 2.0).abs() < 1e-9 && (offset + 2.0).abs() < 1e-9);
        assert_eq!(bounded_line(&small, &truth, 1.5).1, 1.5);
        // Anti-correlated: gain 0, the truth's mean.
        let anti: Vec<f64> = truth.iter().map(|t| -t).collect();
        assert_eq!(bounded_line(&anti, &truth, 2.0).1, 0.0);
        // A still prediction: gain 1.
        assert_eq!(bounded_line(&[0.3; 10], &truth[..10], 2.0).1, 1.0);
    }
}
