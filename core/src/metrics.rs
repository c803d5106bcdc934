//! The metrics of docs/design.md, "Metrics" (a contract: `eval` and the benchmarks report exactly
//! these).

use serde::{Deserialize, Deserializer, Serialize};

/// One channel of a take as the metrics see it: its value at every frame and its key frames.
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub values: Vec<f64>,
    pub key_frames: Vec<f64>,
}

/// Scores of a prediction against the truth over a set of channels.
///
/// Read back from JSON (model bundles keep their validation scores): a metric that was NaN or
/// infinite is written as null and reads back as NaN.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Scores {
    /// 1 - MSE / MSE of the training mean pose, pooled over channels and frames.
    #[serde(deserialize_with = "number_or_nan")]
    pub skill: f64,
    /// Mean absolute error, in value units.
    #[serde(deserialize_with = "number_or_nan")]
    pub mae: f64,
    /// Mean Pearson correlation over channels whose held-out std exceeds [`CORR_MIN_STD`]
    /// (NaN, written as null, when none does).
    #[serde(deserialize_with = "number_or_nan")]
    pub corr: f64,
    /// MAE of the per-frame differences.
    #[serde(deserialize_with = "number_or_nan")]
    pub vel_mae: f64,
    /// Mean |second difference| of the prediction over that of the truth (1: as smooth as the truth).
    #[serde(deserialize_with = "number_or_nan")]
    pub jitter_ratio: f64,
    /// Predicted keys / truth keys, summed over channels.
    #[serde(deserialize_with = "number_or_nan")]
    pub key_count_ratio: f64,
    /// F1 of key frames matched one-to-one within [`KEY_MATCH_FRAMES`].
    #[serde(deserialize_with = "number_or_nan")]
    pub key_f1: f64,
    /// The mean, over the channels `corr` reads, of the prediction's standard deviation over the
    /// truth's: 1 moves as much as the truth, below 1 too little (a style statistic: a cast's
    /// members differ in how far they move). Scores from before read NaN.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub amplitude_ratio: f64,
    /// The mean, over the same channels, of `|ln(std(p) / std(t))|` (the ratio floored at
    /// [`AMPLITUDE_FLOOR`]): 0 where every channel moves as far as its truth. Unlike the mean
    /// ratio, a channel that moves too much cannot hide one that moves too little.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub amplitude_error: f64,
    #[serde(default)]
    pub channels: usize,
    #[serde(default)]
    pub frames: usize,
}

fn nan() -> f64 {
    f64::NAN
}

fn number_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Channels stiller than this on the held-out take are left out of `corr` (their correlation is
/// mostly noise).
pub const CORR_MIN_STD: f64 = 0.02;
/// `amplitude_error` floors each channel's amplitude ratio here, so that a still prediction of a
/// moving channel counts as a large miss (ln 100 = 4.6), not an infinite one.
pub const AMPLITUDE_FLOOR: f64 = 0.01;
/// Two keys match when they are at most this many frames apart.
pub const KEY_MATCH_FRAMES: f64 = 2.0;

/// Scores `pred` against `truth`, channel by channel (same order, same lengths), with
/// `train_mean[c]` the training mean of channel c (the still face `skill` is measured against).
pub fn score(truth: &[Series], pred: &[Series], train_mean: &[f64]) -> Scores {
    assert_eq!(
        truth.len(),
        pred.len(),
        "truth and prediction must have the same channels"
    );
    assert_eq!(
        truth.len(),
        train_mean.len(),
        "one training mean per channel"
    );
    let mut sse = 0.0;
    let mut sse_mean = 0.0;
    let mut abs = 0.0;
    let mut vel_abs = 0.0;
    let mut jitter_pred = 0.0;
    let mut jitter_truth = 0.0;
    let (mut n, mut n_vel, mut n_acc) = (0usize, 0usize, 0usize);
    let mut corrs = Vec::new();
    let mut amplitudes = Vec::new();
    let (mut tp, mut pred_keys, mut truth_keys) = (0usize, 0usize, 0usize);
    for ((t, p), &mean) in truth.iter().zip(pred).zip(train_mean) {
        assert_eq!(
            t.values.len(),
            p.values.len(),
            "truth and prediction must cover the same frames"
        );
        for (&tv, &pv) in t.values.iter().zip(&p.values) {
            sse += (pv - tv).powi(2);
            sse_mean += (mean - tv).powi(2);
            abs += (pv - tv).abs();
            n += 1;
        }
        let (td, pd) = (diff(&t.values), diff(&p.values));
        for (a, b) in td.iter().zip(&pd) {
            vel_abs += (a - b).abs();
            n_vel += 1;
        }
        let (tdd, pdd) = (diff(&td), diff(&pd));
        jitter_truth += tdd.iter().map(|v| v.abs()).sum::<f64>();
        jitter_pred += pdd.iter().map(|v| v.abs()).sum::<f64>();
        n_acc += tdd.len();
        let truth_std = std(&t.values);
        if truth_std > CORR_MIN_STD {
            corrs.push(pearson(&t.values, &p.values));
            amplitudes.push(std(&p.values) / truth_std);
        }
        tp += matched_keys(&t.key_frames, &p.key_frames, KEY_MATCH_FRAMES);
        pred_keys += p.key_frames.len();
        truth_keys += t.key_frames.len();
    }
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
    let key_f1 = key_f1(tp, pred_keys, truth_keys);
    Scores {
        skill: 1.0 - ratio(sse, sse_mean),
        mae: ratio(abs, n as f64),
        corr: if corrs.is_empty() {
            f64::NAN
        } else {
            corrs.iter().sum::<f64>() / corrs.len() as f64
        },
        vel_mae: ratio(vel_abs, n_vel as f64),
        jitter_ratio: ratio(
            jitter_pred / n_acc.max(1) as f64,
            jitter_truth / n_acc.max(1) as f64,
        ),
        key_count_ratio: ratio(pred_keys as f64, truth_keys as f64),
        key_f1,
        amplitude_ratio: if amplitudes.is_empty() {
            f64::NAN
        } else {
            mean(&amplitudes)
        },
        amplitude_error: if amplitudes.is_empty() {
            f64::NAN
        } else {
            let errors: Vec<f64> = (amplitudes.iter())
                .map(|a| a.max(AMPLITUDE_FLOOR).ln().abs())
                .collect();
            mean(&errors)
        },
        channels: truth.len(),
        frames: truth.first().map_or(0, |t| t.values.len()),
    }
}

fn diff(v: &[f64]) -> Vec<f64> {
    v.windows(2).map(|w| w[1] - w[0]).collect()
}

/// The mean of each metric over several takes' scores (NaN metrics left out; frames summed).
pub fn mean_scores(scores: &[Scores]) -> Scores {
    let m = |f: fn(&Scores) -> f64| {
        let ok: Vec<f64> = scores.iter().map(f).filter(|v| v.is_finite()).collect();
        if ok.is_empty() { f64::NAN } else { mean(&ok) }
    };
    Scores {
        skill: m(|s| s.skill),
        mae: m(|s| s.mae),
        corr: m(|s| s.corr),
        vel_mae: m(|s| s.vel_mae),
        jitter_ratio: m(|s| s.jitter_ratio),
        key_count_ratio: m(|s| s.key_count_ratio),
        key_f1: m(|s| s.key_f1),
        amplitude_ratio: m(|s| s.amplitude_ratio),
        amplitude_error: m(|s| s.amplitude_error),
        channels: scores.iter().map(|s| s.channels).max().unwrap_or(0),
        frames: scores.iter().map(|s| s.frames).sum(),
    }
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Population standard deviation.
pub fn std(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Pearson correlation; 0 when the prediction is constant (a still channel explains nothing).
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let (ma, mb) = (mean(a), mean(b));
    let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        cov += (x - ma) * (y - mb);
        va += (x - ma).powi(2);
        vb += (y - mb).powi(2);
    }
    if va <= 0.0 || vb <= 0.0 {
        0.0
    } else {
        cov / (va * vb).sqrt()
    }
}

/// Lags the effective sample size sums over at most (about 20 s at 24 fps): motion slower than
/// that rests on a handful of samples whatever the sum's length.
const MAX_LAG: usize = 512;

/// How many independent samples the Pearson correlation of two autocorrelated series rests on
/// (Bretherton et al. 1999, eq. 30): N / (1 + 2 sum_k ra(k) rb(k)), over lags up to N/4 (at most
/// `MAX_LAG`), with the biased autocorrelation. Speech-driven motion, which forgets itself within
/// a syllable, keeps hundreds of samples a minute; a slow drift keeps a few, so chance alone
/// gives it a large correlation. Within 2..=N; N for a constant series.
pub fn effective_samples(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (ra, rb) = (autocorrelation(&a[..n]), autocorrelation(&b[..n]));
    let (Some(ra), Some(rb)) = (ra, rb) else {
        return n as f64;
    };
    let sum: f64 = ra.iter().zip(&rb).map(|(x, y)| x * y).sum();
    (n as f64 / (1.0 + 2.0 * sum)).clamp(2.0_f64.min(n as f64), n as f64)
}

/// The biased autocorrelation at lags 1..=min(N/4, MAX_LAG); none for a constant series.
fn autocorrelation(v: &[f64]) -> Option<Vec<f64>> {
    let m = mean(v);
    let d: Vec<f64> = v.iter().map(|x| x - m).collect();
    let var: f64 = d.iter().map(|x| x * x).sum();
    (var > 0.0).then(|| {
        (1..=(v.len() / 4).min(MAX_LAG))
            .map(|k| d.iter().zip(&d[k..]).map(|(x, y)| x * y).sum::<f64>() / var)
            .collect()
    })
}

/// F1 of `matched` keys out of `predicted` and `truth` keys (NaN when there are none at all).
pub fn key_f1(matched: usize, predicted: usize, truth: usize) -> f64 {
    if matched == 0 {
        return if predicted + truth == 0 {
            f64::NAN
        } else {
            0.0
        };
    }
    2.0 * matched as f64 / (predicted + truth) as f64
}

/// Size of the largest one-to-one matching of key frames within `tolerance`. Both lists are
/// sorted here; on sorted lists the greedy two-pointer walk is optimal for interval matching.
pub fn matched_keys(truth: &[f64], pred: &[f64], tolerance: f64) -> usize {
    let sorted = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v
    };
    let (t, p) = (sorted(truth), sorted(pred));
    let (mut i, mut j, mut matched) = (0, 0, 0);
    while i < t.len() && j < p.len() {
        if (t[i] - p[j]).abs() <= tolerance {
            matched += 1;
            i += 1;
            j += 1;
        } else if t[i] < p[j] {
            i += 1;
        } else {
            j += 1;
        }
    }
    matched
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_read_back_from_json_with_nan_as_null() {
        let s = Scores {
            skill: 0.25,
            mae: 0.1,
            corr: f64::NAN,
            vel_mae: 0.01,
            jitter_ratio: f64::INFINITY,
            key_count_ratio: 1.0,
            key_f1: 0.5,
            amplitude_ratio: 0.8,
            amplitude_error: 0.3,
            channels: 3,
            frames: 10,
        };
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"corr\":null"), "{text}");
        let back: Scores = serde_json::from_str(&text).unwrap();
        assert!(back.corr.is_nan() && back.jitter_ratio.is_nan());
        assert_eq!((back.skill, back.key_f1, back.channels), (0.25, 0.5, 3));
        assert_eq!(back.amplitude_ratio, 0.8);
        // Scores written before the amplitude statistics existed read them as NaN.
        let old = text
            .replace(",\"amplitude_ratio\":0.8", "")
            .replace(",\"amplitude_error\":0.3", "");
        assert!(!old.contains("amplitude"), "{old}");
        let back: Scores = serde_json::from_str(&old).unwrap();
        assert!(back.amplitude_ratio.is_nan() && back.amplitude_error.is_nan());
    }

    #[test]
    fn a_slow_drift_rests_on_few_samples_and_noise_on_all() {
        // A deterministic white noise (xorshift), 360 frames: 15 s at 24 fps.
        let mut x = 0x9E37_79B9_7F4A_7C15_u64;
        let mut noise = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let (a, b): (Vec<f64>, Vec<f64>) = (0..360).map(|_| (noise(), noise())).unzip();
        let n = effective_samples(&a, &b);
        assert!(
            (250.0..=360.0).contains(&n),
            "white noise keeps most samples: {n}"
        );
        // Two sines of the synthetic lid's 2.3 s period, of other phases.
        let sine = |phase: f64| -> Vec<f64> {
            (0..360)
                .map(|i| (std::f64::consts::TAU * i as f64 / 24.0 / 2.3 + phase).sin())
                .collect()
        };
        let n = effective_samples(&sine(0.0), &sine(1.7));
        assert!((2.0..10.0).contains(&n), "a slow sine keeps a handful: {n}");
        // ... where their correlation is large by chance alone.
        assert!(pearson(&sine(0.0), &sine(1.2)).abs() > 0.3);
        // One slow series against noise: the noise's short memory leaves most samples.
        assert!(effective_samples(&sine(0.0), &a) > 100.0);
        assert_eq!(effective_samples(&[0.5; 40], &a[..40]), 40.0);
    }

    fn series(values: &[f64], keys: &[f64]) -> Series {
        Series {
            values: values.to_vec(),
            key_frames: keys.to_vec(),
        }
    }

    #[test]
    fn perfect_prediction_scores_one_and_mean_pose_zero() {
        let truth = [series(&[0.0, 0.5, 1.0, 0.5, 0.0], &[0.0, 2.0, 4.0])];
        let perfect = score(&truth, &truth, &[0.4]);
        assert_eq!(perfect.skill, 1.0);
        assert_eq!(perfect.mae, 0.0);
        assert!((perfect.corr - 1.0).abs() < 1e-12);
        assert_eq!(perfect.jitter_ratio, 1.0);
        assert_eq!(perfect.key_f1, 1.0);
        assert_eq!(perfect.key_count_ratio, 1.0);
        let still = [series(&[0.4; 5], &[0.0, 4.0])];
        let mean_pose = score(&truth, &still, &[0.4]);
        assert_eq!(mean_pose.skill, 0.0);
        assert_eq!(mean_pose.corr, 0.0);
        assert_eq!(mean_pose.jitter_ratio, 0.0);
    }

    #[test]
    fn worked_example() {
        // Truth 0,1,0,1 (mean 0.5 in training); prediction 0,0.5,0.5,1.
        let truth = [series(&[0.0, 1.0, 0.0, 1.0], &[0.0, 1.0, 2.0, 3.0])];
        let pred = [series(&[0.0, 0.5, 0.5, 1.0], &[0.0, 3.0])];
        let s = score(&truth, &pred, &[0.5]);
        // SSE = 0.25 + 0.25 = 0.5; SSE of the mean pose = 4 x 0.25 = 1.
        assert!((s.skill - 0.5).abs() < 1e-12);
        assert!((s.mae - 0.25).abs() < 1e-12);
        // Velocities: truth 1,-1,1; prediction 0.5,0,0.5 -> |0.5|,|1|,|0.5| -> mean 2/3.
        assert!((s.vel_mae - 2.0 / 3.0).abs() < 1e-12);
        // Second differences: truth -2,2 (mean 2); prediction -0.5,0.5 (mean 0.5).
        assert!((s.jitter_ratio - 0.25).abs() < 1e-12);
        // Keys: 2 of 4 truth keys matched, 2 of 2 predicted: P 1, R 0.5, F1 2/3.
        assert!((s.key_f1 - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.key_count_ratio - 0.5).abs() < 1e-12);
        // Pearson of (0,1,0,1) and (0,.5,.5,1): cov 0.25/4... = 1/sqrt(2).
        assert!((s.corr - 0.5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn amplitude_error_counts_too_much_and_too_little_alike() {
        let truth = [
            series(&[0.0, 1.0, 0.0, 1.0], &[]),
            series(&[0.0, 1.0, 0.0, 1.0], &[]),
        ];
        // One channel moves twice as far, the other half as far: the mean ratio is 1.25 (and
        // close to 1 for less lopsided pairs); the error is ln 2 on each.
        let pred = [
            series(&[0.0, 2.0, 0.0, 2.0], &[]),
            series(&[0.0, 0.5, 0.0, 0.5], &[]),
        ];
        let s = score(&truth, &pred, &[0.5, 0.5]);
        assert!((s.amplitude_ratio - 1.25).abs() < 1e-12);
        assert!((s.amplitude_error - 2f64.ln()).abs() < 1e-12);
        assert!(score(&truth, &truth, &[0.5, 0.5]).amplitude_error.abs() < 1e-12);
        // A still prediction is floored, not infinite.
        let still = [series(&[0.5; 4], &[]), series(&[0.5; 4], &[])];
        let e = score(&truth, &still, &[0.5, 0.5]).amplitude_error;
        assert!((e - 100f64.ln()).abs() < 1e-12, "{e}");
    }

    #[test]
    fn key_matching_is_one_to_one() {
        // Two predicted keys near one truth key match it once.
        assert_eq!(matched_keys(&[10.0], &[9.0, 11.0], 2.0), 1);
        assert_eq!(matched_keys(&[10.0, 13.0], &[11.0, 12.0], 2.0), 2);
        assert_eq!(matched_keys(&[10.0], &[13.0], 2.0), 0);
    }

    #[test]
    fn still_channels_are_left_out_of_corr() {
        let truth = [
            series(&[0.0, 0.001, 0.0], &[]),
            series(&[0.0, 1.0, 0.0], &[]),
        ];
        let pred = [series(&[0.5, 0.0, 0.5], &[]), series(&[0.0, 1.0, 0.0], &[])];
        assert!((score(&truth, &pred, &[0.0, 0.3]).corr - 1.0).abs() < 1e-12);
    }
}
