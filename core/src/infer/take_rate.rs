//! The key rate on a new take (docs/networks.md, "Inference and the key file"). The rate was fitted on held-out
//! takes, each decoded by the one AudioNet that did not train on it; the key file is made from
//! the mean of every member's curve, which is smoother (their errors partly cancel), so the rule
//! at the fitted rate puts fewer keys on it than the animators would. On each take, the rule
//! keys each member's own curve at the fitted rate, and the mean curve is keyed at the density
//! that gives as many keys.

use super::rule_key_count;

/// The density in `range` at which `count` (keys, rising with the density) comes closest to
/// `target`, starting from `start`: secant steps on the logarithms (the rule's count is roughly
/// in proportion to the density on speech curves), within a bracket once the target is crossed,
/// so a few rule passes suffice. Stops within 0.5% of the target or after [`MAX_PASSES`].
/// Ties go to the first density tried.
pub(crate) fn density_matching(
    target: usize,
    range: (f64, f64),
    start: f64,
    mut count: impl FnMut(f64) -> usize,
) -> f64 {
    let (lo_end, hi_end) = (range.0.ln(), range.1.ln());
    // log(count / target), no key counting as half a key.
    let gap = |n: usize| (if n == 0 { 0.5 } else { n as f64 }).ln() - (target as f64).ln();
    let mut best = (usize::MAX, start);
    // The last point (log density, gap), and the latest below and above the target.
    let mut last: Option<(f64, f64)> = None;
    let mut below: Option<(f64, f64)> = None;
    let mut above: Option<(f64, f64)> = None;
    let mut x = start.ln().clamp(lo_end, hi_end);
    for _ in 0..MAX_PASSES {
        let n = count(x.exp());
        if n.abs_diff(target) < best.0 {
            best = (n.abs_diff(target), x.exp());
        }
        if n.abs_diff(target) * 200 <= target {
            break;
        }
        let g = gap(n);
        let side = if g < 0.0 { &mut below } else { &mut above };
        *side = Some((x, g));
        let next = match (below, above) {
            // False position inside the bracket, its middle where that would hug an end.
            (Some((xb, gb)), Some((xa, ga))) => {
                let (l, h) = (xb.min(xa), xb.max(xa));
                if h - l < 1e-4 {
                    break;
                }
                let guess = xb - gb * (xa - xb) / (ga - gb);
                let margin = 0.1 * (h - l);
                if guess > l + margin && guess < h - margin {
                    guess
                } else {
                    0.5 * (l + h)
                }
            }
            // One side seen: a secant step on the last two points (slope 1 to begin with: the
            // count in proportion to the density), towards the target.
            _ => {
                let slope = match last {
                    Some((x0, g0)) if (x - x0).abs() > 1e-9 => ((g - g0) / (x - x0)).max(0.1),
                    _ => 1.0,
                };
                (x - g / slope).clamp(lo_end, hi_end)
            }
        };
        if (next - x).abs() < 1e-9 {
            // Pinned at an end of the range.
            break;
        }
        last = Some((x, g));
        x = next;
    }
    best.1
}

/// The most rule passes [`density_matching`] makes.
const MAX_PASSES: usize = 10;

/// The density the rule keys `mean` (`[channel][frame]`, value units) at, so that it puts as many
/// keys on it as on each of `members`' curves at `rate`, on average; `rate` itself with fewer
/// than two members (one member's curve is what the rate was fitted on).
pub fn ensemble_rate(mean: &[Vec<f64>], members: &[Vec<Vec<f64>>], rate: f64) -> f64 {
    if members.len() < 2 {
        return rate;
    }
    let total: usize = members.iter().map(|m| rule_key_count(m, rate)).sum();
    let target = (total as f64 / members.len() as f64).round() as usize;
    if target == 0 {
        return rate;
    }
    // The mean is smoother than any member, so it wants more density, never much more than
    // the rate's own range allows.
    density_matching(target, (rate, 2.0 * rate), rate, |d| {
        rule_key_count(mean, d)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A speech-like curve: syllables of varying size, with jitter of `wobble`'s size.
    fn curve(seed: u64, n: usize, wobble: f64) -> Vec<f64> {
        (0..n)
            .map(|t| {
                let x = t as f64;
                let noise = (((x * 0.37 + seed as f64).sin() * 43758.5).fract() - 0.5) * wobble;
                0.3 * (x * 0.31).sin().max(0.0) * (1.0 + 0.5 * (x * 0.05).sin()) + noise
            })
            .collect()
    }

    use crate::infer::rule_key_count as count;

    #[test]
    fn the_search_lands_near_the_target_in_a_few_passes_and_stops_at_the_range() {
        let curves = vec![curve(1, 600, 0.01), curve(2, 600, 0.01)];
        for target_density in [0.6, 1.0, 1.7] {
            let target = count(&curves, target_density);
            let mut passes = 0;
            let d = density_matching(target, (0.5, 2.0), 1.0, |d| {
                passes += 1;
                count(&curves, d)
            });
            let got = count(&curves, d);
            assert!(
                got.abs_diff(target) * 50 <= target,
                "{target_density}: {got} vs {target}"
            );
            // Bisection over the range would take 12 passes to get as close.
            assert!(passes <= 8, "{target_density}: {passes} passes");
        }
        // Far more keys than any density in range gives: the top of the range.
        let many = 100 * count(&curves, 2.0);
        assert_eq!(
            density_matching(many, (0.5, 2.0), 1.0, |d| count(&curves, d)),
            2.0
        );
        // None at all: the bottom.
        let d = density_matching(1, (0.5, 2.0), 1.0, |d| count(&curves, d));
        assert_eq!(d, 0.5);
    }

    #[test]
    fn the_smoother_mean_of_the_members_is_keyed_as_densely_as_each_member() {
        // Three members: one motion, each with its own jitter; their mean is smoother.
        let n = 900;
        let members: Vec<Vec<Vec<f64>>> = (0..3).map(|k| vec![curve(10 + k, n, 0.03)]).collect();
        let mean: Vec<Vec<f64>> = vec![
            (0..n)
                .map(|t| members.iter().map(|m| m[0][t]).sum::<f64>() / 3.0)
                .collect(),
        ];
        let rate = 1.2;
        let per_member: f64 = members.iter().map(|m| count(m, rate) as f64).sum::<f64>() / 3.0;
        assert!(
            (count(&mean, rate) as f64) < 0.95 * per_member,
            "the mean is smoother"
        );
        let d = ensemble_rate(&mean, &members, rate);
        assert!(d > rate, "{d}");
        let got = count(&mean, d) as f64;
        assert!(
            (got - per_member).abs() <= 0.03 * per_member,
            "{got} vs {per_member}"
        );
        // One member: its curve is what the rate was fitted on.
        assert_eq!(ensemble_rate(&mean, &members[..1], rate), rate);
    }
}
