//! Loss terms and scores on normalised tensors.

use tch::{Device, Kind, Tensor};

/// Skill (R^2 against the training mean) in raw units from normalised prediction and truth.
pub(super) fn normalised_skill(pred: &Tensor, truth: &Tensor, std: &[f64]) -> f64 {
    let var = Tensor::from_slice(&std.iter().map(|s| (s * s) as f32).collect::<Vec<_>>())
        .to_device(pred.device());
    let sse = f64::try_from(((pred - truth).square() * &var).sum(Kind::Double)).unwrap_or(f64::NAN);
    let sst = f64::try_from((truth.square() * &var).sum(Kind::Double)).unwrap_or(f64::NAN);
    1.0 - sse / sst.max(1e-12)
}

/// The mean of `err` over the entries `present` marks (1 where the take has the channel), or
/// over all of them.
pub(crate) fn masked_mean(err: &Tensor, present: Option<&Tensor>) -> Tensor {
    match present {
        None => err.mean(Kind::Float),
        Some(m) => (err * m).sum(Kind::Float) / m.sum(Kind::Float).clamp_min(1.0),
    }
}

/// `1 - Pearson correlation` per channel over all frames of the batch, averaged over channels
/// (channels that stay flat in the batch count as uncorrelated but carry no gradient).
pub(super) fn correlation_loss(pred: &Tensor, truth: &Tensor) -> Tensor {
    let c = *pred.size().last().unwrap_or(&1);
    let p = pred.reshape([-1, c]);
    let t = truth.reshape([-1, c]);
    let pc = &p - p.mean_dim(0, true, Kind::Float);
    let tc = &t - t.mean_dim(0, true, Kind::Float);
    let cov = (&pc * &tc).mean_dim(0, false, Kind::Float);
    let sp = (pc.square().mean_dim(0, false, Kind::Float) + 1e-6).sqrt();
    let st = (tc.square().mean_dim(0, false, Kind::Float) + 1e-6).sqrt();
    (-(cov / (sp * st)) + 1.0).mean(Kind::Float)
}

/// The squared gap between the standard deviations of `pred` and `truth` per channel over all
/// frames of the batch, averaged over channels.
pub(super) fn amplitude_loss(pred: &Tensor, truth: &Tensor) -> Tensor {
    let c = *pred.size().last().unwrap_or(&1);
    let sd = |x: &Tensor| {
        let x = x.reshape([-1, c]);
        ((&x - x.mean_dim(0, true, Kind::Float))
            .square()
            .mean_dim(0, false, Kind::Float)
            + 1e-6)
            .sqrt()
    };
    (sd(pred) - sd(truth)).square().mean(Kind::Float)
}

/// (variance / mean variance)^power per channel, normalised to mean 1.
pub(crate) fn channel_weights(std: &[f64], power: f64, device: Device) -> Tensor {
    let var: Vec<f64> = std.iter().map(|s| s * s).collect();
    let mean = var.iter().sum::<f64>() / var.len().max(1) as f64;
    let w: Vec<f64> = var
        .iter()
        .map(|v| (v / mean.max(1e-12)).powf(power))
        .collect();
    let wm = w.iter().sum::<f64>() / w.len().max(1) as f64;
    Tensor::from_slice(
        &w.iter()
            .map(|x| (x / wm.max(1e-12)) as f32)
            .collect::<Vec<_>>(),
    )
    .to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_masked_mean_leaves_out_what_is_not_there() {
        let err = Tensor::from_slice(&[1f32, 100.0, 3.0, 100.0]).view([2, 2]);
        let present = Tensor::from_slice(&[1f32, 0.0, 1.0, 0.0]).view([2, 2]);
        let mean = |p| f64::try_from(masked_mean(&err, p)).unwrap();
        assert_eq!(mean(Some(&present)), 2.0);
        assert_eq!(mean(None), 51.0);
        // Nothing present: 0, not a division by zero.
        assert_eq!(mean(Some(&present.zeros_like())), 0.0);
    }

    #[test]
    fn the_amplitude_loss_sees_scale_not_offset_or_timing() {
        let t = Tensor::from_slice(&[0f32, 1.0, 0.0, -1.0]).view([1, 4, 1]);
        let loss = |p: &Tensor| f64::try_from(amplitude_loss(p, &t)).unwrap();
        assert!(loss(&(&t + 3.0)) < 1e-9);
        assert!(loss(&t.flip([1])) < 1e-9);
        // Half the motion: the std gap (0.707 - 0.354) squared.
        assert!(
            (loss(&(&t * 0.5)) - 0.125).abs() < 1e-4,
            "{}",
            loss(&(&t * 0.5))
        );
    }
}
