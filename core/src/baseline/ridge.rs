//! Ridge regression from the log-mel windows to the controller values (regularisation chosen on a
//! validation take).

use tch::{Kind, Tensor};

use crate::dataset::{Take, channel_means};
use crate::{Error, Result};

/// Ridge regression settings.
#[derive(Debug, Clone)]
pub struct RidgeConfig {
    /// Mel frames each side of the frame's centre. +-130 ms scored best on the FACEGOOD validation
    /// take (0.229 against 0.221 at +-260 ms, 0.216 at +-400 ms): a linear map gains nothing from
    /// far context, which it can only average.
    pub context: usize,
    /// Every `stride`-th mel frame of the window is used (neighbours 10 ms apart are nearly the
    /// same; a stride keeps wide windows affordable).
    pub stride: usize,
    /// Candidate penalties, as multiples of the mean eigenvalue of the feature covariance.
    pub alphas: Vec<f64>,
}

impl Default for RidgeConfig {
    fn default() -> Self {
        RidgeConfig {
            context: 13,
            stride: 1,
            alphas: vec![1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0],
        }
    }
}

/// A fitted ridge regression.
pub struct Ridge {
    pub channels: Vec<String>,
    config: RidgeConfig,
    feature_mean: Tensor,
    feature_std: Tensor,
    target_mean: Tensor,
    weights: Tensor,
    /// The chosen penalty (multiple of the mean eigenvalue) and the validation skill of each tried.
    pub alpha: f64,
    pub validation: Vec<(f64, f64)>,
}

/// Rows per matrix product while summing [`Moments`] (a long design never doubles in memory).
const CHUNK: i64 = 4096;

/// The sums over a design's rows that [`Normal`] is made from (double): the takes' sums add,
/// and a fold that leaves a take out subtracts that take's, so no design matrix need be built
/// whole or twice. Also the networks' ridge head's ([`crate::nets::ridge_head`]).
pub(crate) struct Moments {
    rows: f64,
    sum_x: Tensor,
    sum_y: Tensor,
    xtx: Tensor,
    xty: Tensor,
}

impl Moments {
    pub(crate) fn new(features: i64, targets: i64) -> Self {
        let z = |shape: &[i64]| Tensor::zeros(shape, (Kind::Double, tch::Device::Cpu));
        Moments {
            rows: 0.0,
            sum_x: z(&[features]),
            sum_y: z(&[targets]),
            xtx: z(&[features, features]),
            xty: z(&[features, targets]),
        }
    }

    /// The sums of the rows `x` `[rows, features]` with their targets `y` `[rows, targets]`.
    pub(crate) fn of(x: &Tensor, y: &Tensor) -> Self {
        let mut m = Moments::new(x.size()[1], y.size()[1]);
        m.add_rows(x, y);
        m
    }

    /// Adds the rows `x` `[rows, features]` with their targets `y` `[rows, targets]`.
    pub(crate) fn add_rows(&mut self, x: &Tensor, y: &Tensor) {
        let n = x.size()[0];
        for start in (0..n).step_by(CHUNK as usize) {
            let len = CHUNK.min(n - start);
            let x = x.narrow(0, start, len).to_kind(Kind::Double);
            let y = y.narrow(0, start, len).to_kind(Kind::Double);
            let xt = x.transpose(0, 1);
            self.xtx += xt.matmul(&x);
            self.xty += xt.matmul(&y);
            self.sum_x += x.sum_dim_intlist(0, false, Kind::Double);
            self.sum_y += y.sum_dim_intlist(0, false, Kind::Double);
            self.rows += len as f64;
        }
    }

    /// `self + sign * other`.
    pub(crate) fn combined(&self, other: &Moments, sign: f64) -> Moments {
        Moments {
            rows: self.rows + sign * other.rows,
            sum_x: &self.sum_x + &other.sum_x * sign,
            sum_y: &self.sum_y + &other.sum_y * sign,
            xtx: &self.xtx + &other.xtx * sign,
            xty: &self.xty + &other.xty * sign,
        }
    }

    /// The standardised problem (population standard deviation, at least 1e-6) and its
    /// eigen-decomposition.
    pub(crate) fn normal(&self) -> Result<Normal> {
        let n = self.rows.max(1.0);
        let feature_mean = &self.sum_x / n;
        let target_mean = &self.sum_y / n;
        // Centred sums: X'X - n m m' and X'Y - n m t'.
        let centred = &self.xtx - feature_mean.outer(&feature_mean) * n;
        let feature_std = (centred.diagonal(0, 0, 1) / n)
            .clamp_min(0.0)
            .sqrt()
            .clamp_min(1e-6);
        let gram = centred / feature_std.outer(&feature_std);
        let xty = (&self.xty - feature_mean.outer(&target_mean) * n) / feature_std.unsqueeze(1);
        let (eigenvalues, eigenvectors) = gram.f_linalg_eigh("L")?;
        Ok(Normal {
            eigenvalues,
            eigenvectors,
            xty,
            feature_mean,
            feature_std,
            target_mean,
        })
    }
}

/// Eigen-decomposition of the standardised features' Gram matrix, from which every penalty's
/// solution is one matrix product away. Also the networks' ridge head's
/// ([`crate::nets::ridge_head`]).
pub(crate) struct Normal {
    eigenvalues: Tensor,
    eigenvectors: Tensor,
    xty: Tensor,
    pub(crate) feature_mean: Tensor,
    pub(crate) feature_std: Tensor,
    pub(crate) target_mean: Tensor,
}

impl Normal {
    pub(crate) fn mean_eigenvalue(&self) -> Result<f64> {
        Ok(self.eigenvalues.mean(Kind::Double).double_value(&[]))
    }

    /// The weights `[features, targets]` (on the standardised features) at penalty `lambda`.
    pub(crate) fn solve(&self, lambda: f64) -> Tensor {
        let inv = (&self.eigenvalues + lambda).reciprocal().unsqueeze(1);
        let vt_xty = self.eigenvectors.transpose(0, 1).matmul(&self.xty);
        self.eigenvectors.matmul(&(vt_xty * inv))
    }
}

impl Ridge {
    /// Fits on `train` to `channels`, choosing the penalty by skill on `validation` (fit on the
    /// training takes alone), then refits on training + validation with that penalty.
    pub fn fit(
        train: &[Take],
        validation: &Take,
        channels: &[String],
        config: RidgeConfig,
    ) -> Result<Self> {
        let _guard = tch::no_grad_guard();
        let means = channel_means(train);
        let (x_train, y_train) = design(train, channels, &config, &means)?;
        let (x_val, y_val) = design(std::slice::from_ref(validation), channels, &config, &means)?;
        let train_sums = Moments::of(&x_train, &y_train);
        let normal = train_sums.normal()?;
        let scale = normal.mean_eigenvalue()?;
        let train_mean =
            Tensor::from_slice(&channels.iter().map(|c| means[c]).collect::<Vec<f64>>());
        let still_sse = (&y_val.to_kind(Kind::Double) - &train_mean)
            .square()
            .sum(Kind::Double)
            .double_value(&[]);
        let mut validation_skill = Vec::new();
        for &alpha in &config.alphas {
            let w = normal.solve(alpha * scale);
            let pred = predict_with(
                &x_val,
                &normal.feature_mean,
                &normal.feature_std,
                &normal.target_mean,
                &w,
            );
            let sse = (pred - y_val.to_kind(Kind::Double))
                .square()
                .sum(Kind::Double)
                .double_value(&[]);
            validation_skill.push((alpha, 1.0 - sse / still_sse.max(1e-12)));
        }
        let &(alpha, best) = validation_skill
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .ok_or_else(|| Error::Invalid("ridge: no penalties to try".into()))?;
        tracing::info!(
            alpha,
            validation_skill = best,
            "ridge penalty chosen on {}",
            validation.name
        );
        let all = train_sums.combined(&Moments::of(&x_val, &y_val), 1.0);
        drop((x_train, y_train, x_val, y_val, normal, train_sums));
        let normal = all.normal()?;
        let weights = normal.solve(alpha * normal.mean_eigenvalue()?);
        Ok(Ridge {
            channels: channels.to_vec(),
            config,
            feature_mean: normal.feature_mean,
            feature_std: normal.feature_std,
            target_mean: normal.target_mean,
            weights,
            alpha,
            validation: validation_skill,
        })
    }

    /// Dense predictions `[channel][frame]` for a take's audio.
    pub fn predict(&self, take: &Take) -> Result<Vec<Vec<f64>>> {
        let _guard = tch::no_grad_guard();
        let x = features(take, &self.config)?;
        let pred = predict_with(
            &x,
            &self.feature_mean,
            &self.feature_std,
            &self.target_mean,
            &self.weights,
        );
        let pred = pred.transpose(0, 1).contiguous();
        let flat: Vec<f64> = Vec::<f64>::try_from(pred.flatten(0, -1))?;
        Ok(flat
            .chunks(take.frame_count().max(1))
            .map(<[f64]>::to_vec)
            .collect())
    }
}

/// The prediction `[rows, targets]` (double) of weights `w` solved on standardised features.
pub(crate) fn predict_with(
    x: &Tensor,
    mean: &Tensor,
    std: &Tensor,
    target_mean: &Tensor,
    w: &Tensor,
) -> Tensor {
    ((x.to_kind(Kind::Double) - mean) / std).matmul(w) + target_mean
}

/// The take's features: `[frames, (2 context / stride + 1) * bands]`, float.
fn features(take: &Take, config: &RidgeConfig) -> Result<Tensor> {
    if take.audio.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: the take has no audio to regress from",
            take.name
        )));
    }
    let mel = take.log_mel()?;
    let windows = take.windows(&mel, config.context);
    let width = 2 * config.context + 1;
    let n = take.frame_count() as i64;
    let x = Tensor::from_slice(&windows).view([n, width as i64, mel.bands as i64]);
    let x = x.slice(1, 0, width as i64, config.stride.max(1) as i64);
    Ok(x.reshape([n, -1]))
}

/// Stacked features and targets of several takes. A channel a take lacks reads as its mean.
fn design(
    takes: &[Take],
    channels: &[String],
    config: &RidgeConfig,
    means: &std::collections::BTreeMap<String, f64>,
) -> Result<(Tensor, Tensor)> {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for take in takes {
        xs.push(features(take, config)?);
        let n = take.frame_count();
        let mut y = Vec::with_capacity(n * channels.len());
        for f in 0..n {
            for c in channels {
                y.push(match take.channel_index(c) {
                    Some(i) => take.values[i][f],
                    None => means.get(c).copied().unwrap_or(0.0),
                });
            }
        }
        ys.push(Tensor::from_slice(&y).view([n as i64, channels.len() as i64]));
    }
    Ok((Tensor::cat(&xs, 0), Tensor::cat(&ys, 0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// Sums added chunk by chunk and take by take, less a take, make the normal equations of
    /// the rest built at once; the standardisation is the population one.
    #[test]
    fn moments_add_and_subtract_to_the_rest_s_normal_equations() {
        let _turn = crate::nets::turn::seeded(7);
        // Far from zero mean, as raw log-mel is: the centred sums must not lose it.
        let x = Tensor::randn([9000, 6], (Kind::Float, tch::Device::Cpu)) * 2.0 - 6.0;
        let y = x.narrow(1, 0, 2).to_kind(Kind::Double) * 0.5 + 1.0;
        let (a, b) = (x.narrow(0, 0, 5000), x.narrow(0, 5000, 4000));
        let (ya, yb) = (y.narrow(0, 0, 5000), y.narrow(0, 5000, 4000));
        let all = Moments::of(&a, &ya).combined(&Moments::of(&b, &yb), 1.0);
        let rest = all.combined(&Moments::of(&b, &yb), -1.0).normal().unwrap();
        let xd = a.to_kind(Kind::Double);
        let mean = xd.mean_dim(0, false, Kind::Double);
        let std = xd.std_dim(0, false, false);
        assert!(max_diff(&rest.feature_mean, &mean) < 1e-9);
        assert!(max_diff(&rest.feature_std, &std) < 1e-9);
        let xs = (&xd - &mean) / &std;
        let gram = xs.transpose(0, 1).matmul(&xs);
        let direct = Moments::of(&a, &ya).normal().unwrap();
        // Eigenvalues are the Gram's (sum of the diagonal = features x rows).
        let trace = gram.diagonal(0, 0, 1).sum(Kind::Double).double_value(&[]);
        let sum = rest.eigenvalues.sum(Kind::Double).double_value(&[]);
        assert!((sum - trace).abs() < 1e-6 * trace, "{sum} against {trace}");
        // The solution recovers y = 0.5 x0 + 1 through the standardisation.
        let w = rest.solve(1e-9);
        let pred = predict_with(
            &xd,
            &rest.feature_mean,
            &rest.feature_std,
            &rest.target_mean,
            &w,
        );
        assert!(max_diff(&pred, &ya) < 1e-6);
        assert!(max_diff(&direct.solve(1e-3), &rest.solve(1e-3)) < 1e-9);
    }
}
