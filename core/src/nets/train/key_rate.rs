//! The animators' key rate (docs/networks.md, "Inference and the key file"): the density of the
//! reduction rule (`Reduction::with_density`) at which the rule's key count on the decoded curve
//! matches the animators' on the held-out takes. KeyNet keys as many frames as the rule puts on
//! the decoded curve, which tracks the motion and not the habit: one character may be keyed on
//! 1s and another on 2s, with the same decoded motion.

use super::PartContext;
use crate::infer::{PartDense, density_matching, rule_key_count};
use crate::nets::bundle::{KeyRate, PartHeader};
use crate::nets::data::TakeTensors;

/// The range a rate is held in: a few held-out takes must not make the key file bare or baked.
const RANGE: (f64, f64) = (0.5, 2.0);

/// One held-out take: the animators' key count and the decoded curves, over the channels the
/// take has (fallback channels aside: they hold the emotion pose).
struct Held {
    truth: usize,
    curves: Vec<Vec<f64>>,
    /// The take's member in a conditioned cast.
    member: Option<usize>,
}

/// The part's key rate from the AudioNets' held-out takes (`dense[i]` on `holdouts[i]`) that
/// carry the animator's keys, where KeyNet trained (the rate scales KeyNet's count only); `None`
/// otherwise.
pub(super) fn fit_key_rate(
    ctx: &PartContext,
    header: &PartHeader,
    dense: &[PartDense],
    tensors: &[TakeTensors],
    holdouts: &[usize],
) -> Option<KeyRate> {
    if !header.has_key_net {
        return None;
    }
    let held: Vec<Held> = dense
        .iter()
        .zip(holdouts)
        .filter(|&(_, &h)| ctx.takes[h].animator_keys)
        .map(|(d, &h)| {
            let take = &tensors[h];
            let kept: Vec<usize> = (0..header.channels.len())
                .filter(|&c| take.has[c] && !header.fallback.contains(&header.channels[c]))
                .collect();
            Held {
                truth: kept.iter().map(|&c| take.key_frames[c].len()).sum(),
                curves: kept.iter().map(|&c| d.rule_curves()[c].clone()).collect(),
                member: member_of(ctx, h),
            }
        })
        .collect();
    rate_of(&held, ctx.character.conditioned_members().len())
}

/// The conditioned cast's member whose take `take` is.
pub(super) fn member_of(ctx: &PartContext, take: usize) -> Option<usize> {
    let members = ctx.character.conditioned_members();
    let member = ctx.character.member(&ctx.takes[take]);
    members.iter().position(|m| m == member)
}

/// What the log says of the part's key rate.
pub(super) fn rate_message(ctx: &PartContext, rate: &KeyRate) -> String {
    let members: Vec<String> = ctx
        .character
        .conditioned_members()
        .iter()
        .zip(&rate.members)
        .map(|(m, r)| format!("{m} {r:.2}"))
        .collect();
    let each = if members.is_empty() {
        String::new()
    } else {
        format!(" ({})", members.join(", "))
    };
    format!(
        "part {}: key rate {:.2}{each}: the reduction rule at that density puts as many keys on \
         the decoded curves as the animators put on the held-out takes, and KeyNet keys as many",
        ctx.part, rate.all
    )
}

/// Over every take, and over each member's takes.
fn rate_of(held: &[Held], members: usize) -> Option<KeyRate> {
    let all = density_for(&held.iter().collect::<Vec<_>>())?;
    Some(KeyRate {
        all,
        members: (0..members)
            .map(|m| {
                let own: Vec<&Held> = held.iter().filter(|h| h.member == Some(m)).collect();
                density_for(&own).unwrap_or(all)
            })
            .collect(),
    })
}

/// The density in [`RANGE`] whose rule keys on `held`'s curves number closest to their truth
/// keys.
fn density_for(held: &[&Held]) -> Option<f64> {
    let truth: usize = held.iter().map(|h| h.truth).sum();
    if truth == 0 {
        return None;
    }
    Some(density_matching(truth, RANGE, 1.0, |d| {
        held.iter().map(|h| rule_key_count(&h.curves, d)).sum()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A speech-like curve: syllables of varying size with a little jitter.
    fn curve(seed: u64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|t| {
                let x = t as f64;
                let wobble = ((x * 0.37 + seed as f64).sin() * 43758.5).fract() * 0.004;
                0.3 * (x * 0.31).sin().max(0.0) * (1.0 + 0.5 * (x * 0.05).sin()) + wobble
            })
            .collect()
    }

    fn held(truth: usize, seed: u64, member: Option<usize>) -> Held {
        Held {
            truth,
            curves: vec![curve(seed, 400), curve(seed + 1, 400)],
            member,
        }
    }

    fn rule_count(h: &Held, d: f64) -> usize {
        rule_key_count(&h.curves, d)
    }

    #[test]
    fn the_rate_matches_the_truth_count_per_member_within_its_range() {
        let probe = held(0, 1, None);
        let (sparse, dense) = (rule_count(&probe, 0.7), rule_count(&probe, 1.5));
        assert!(sparse < dense, "{sparse} {dense}");
        // Member 0's animators key like the rule at 1.5, member 1's like it at 0.7; member 2
        // held nothing out.
        let takes = [held(dense, 1, Some(0)), held(sparse, 1, Some(1))];
        let r = rate_of(&takes, 3).unwrap();
        let close = |d: f64, want: usize| rule_count(&probe, d).abs_diff(want) * 20 <= want;
        assert!(close(r.members[0], dense), "{:?}", r);
        assert!(close(r.members[1], sparse), "{:?}", r);
        assert!(r.members[0] > r.all && r.all > r.members[1], "{:?}", r);
        assert_eq!(r.members[2], r.all);
        assert_eq!(r.of(Some(1)), r.members[1]);
        assert_eq!(r.of(None), r.all);
        // Far more keys than the rule gives at any density in range: the top of the range.
        let r = rate_of(&[held(100 * dense, 1, None)], 0).unwrap();
        assert_eq!((r.all, r.members.len()), (RANGE.1, 0));
        // No truth key: nothing to measure.
        assert!(rate_of(&[held(0, 1, None)], 0).is_none());
        assert!(rate_of(&[], 2).is_none());
    }
}
