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
    /// `x` `[rows, features]`, `y` `[rows, targets]`.
    pub(crate) fn new(x: &Tensor, y: &Tensor) -> Result<Self> {
        let feature_mean = x.mean_dim(0, false, Kind::Double);
        let feature_std = x
            .std_dim(0, false, false)
            .to_kind(Kind::Double)
            .clamp_min(1e-6);
        let target_mean = y.mean_dim(0, false, Kind::Double);
        let xs = ((x.to_kind(Kind::Double) - &feature_mean) / &feature_std).to_kind(Kind::Float);
        let yc = (y.to_kind(Kind::Double) - &target_mean).to_kind(Kind::Float);
        let gram = xs.transpose(0, 1).matmul(&xs).to_kind(Kind::Double);
        let xty = xs.transpose(0, 1).matmul(&yc).to_kind(Kind::Double);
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
        let normal = Normal::new(&x_train, &y_train)?;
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
        let x_all = Tensor::cat(&[&x_train, &x_val], 0);
        let y_all = Tensor::cat(&[&y_train, &y_val], 0);
        drop((x_train, y_train, x_val, y_val, normal));
        let normal = Normal::new(&x_all, &y_all)?;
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
