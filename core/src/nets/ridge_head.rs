//! The ridge head (`audio.ridge_share`, docs/networks.md "Ridge blend"): a ridge regression from a
//! window of the networks' own sub-frame log-mel around each frame to a part's values. The
//! part's curve takes a share of it: the two err differently (on FACEGOOD's worst fold ridge is
//! nearer the truth's amplitude, the networks' timing better), so a blend beats either alone.
//! A conditioned cast has one head per member (`audio.ridge_cast`, on by default), each fit mostly
//! on that member's own takes (`train::ridge_blend`): one linear map for every member pulls each
//! towards the others' amplitude (the synthetic cast's jaw-range ratio fell below the test's 1.3
//! with a share of 0.2). With `audio.ridge_cast` off it has none.
//!
//! Its weights are variables of the part's AudioNet store (not trained by gradient), so they
//! travel in the AudioNet blob of the bundle.

use tch::{Kind, Tensor, nn};

use crate::baseline::ridge::{Moments, Normal};

/// Animation frames each side of the frame in the window (+-4 at 30 fps is +-133 ms, the span
/// the baseline's ridge scored best with on FACEGOOD).
pub const CONTEXT: i64 = 4;
/// Every `SUB_STRIDE`-th sub-frame step of the window (neighbours a few ms apart are nearly the
/// same; it halves the normal equations' size).
pub const SUB_STRIDE: i64 = 2;
/// Frames per matrix product at inference, so that a long take's windows never sit in memory
/// at once.
const CHUNK: i64 = 4096;

/// The ridge weights of one part, the features' standardisation folded in: `x W + bias`.
pub struct RidgeHead {
    weights: Tensor,
    bias: Tensor,
}

/// The window width: features per frame.
pub fn width(rate: usize, bands: usize) -> i64 {
    let steps = (rate as i64 + SUB_STRIDE - 1) / SUB_STRIDE;
    (2 * CONTEXT + 1) * steps * bands as i64
}

impl RidgeHead {
    pub fn new(path: &nn::Path, rate: usize, bands: usize, channels: i64) -> Self {
        let width = width(rate, bands);
        RidgeHead {
            weights: path.zeros_no_train("weights", &[width, channels]),
            bias: path.zeros_no_train("bias", &[channels]),
        }
    }

    /// The solution of `normal` at penalty `lambda`, outside any store: `((x - mean) / std) W +
    /// target mean` as one matrix product and a bias (inference makes no pass over the windows
    /// but the product).
    pub(crate) fn solved(normal: &Normal, lambda: f64) -> Self {
        let w = normal.solve(lambda);
        let bias = &normal.target_mean
            - (&normal.feature_mean / &normal.feature_std)
                .unsqueeze(0)
                .matmul(&w)
                .squeeze_dim(0);
        RidgeHead {
            weights: (&w / normal.feature_std.unsqueeze(1)).to_kind(Kind::Float),
            bias: bias.to_kind(Kind::Float),
        }
    }

    /// Takes `solved`'s weights into this head's variables.
    pub(crate) fn set(&self, solved: &RidgeHead) {
        tch::no_grad(|| {
            for (dst, src) in [(&self.weights, &solved.weights), (&self.bias, &solved.bias)] {
                dst.shallow_clone().copy_(src);
            }
        });
    }

    /// `[frames, channels]` values (value units, float) for `[frames * rate, bands]` features:
    /// the design rows times the weights, without building the rows. Each frame's steps are
    /// multiplied once by every window offset's weights, and frame f sums offset k's product
    /// from frame f + k (the same sums as [`windows`] times the weights, 9 times less copying).
    pub fn predict(&self, features: &Tensor, frames: usize, rate: usize) -> Tensor {
        let _guard = tch::no_grad_guard();
        let padded = padded_steps(features, frames, rate);
        let (n, span, channels) = (frames as i64, 2 * CONTEXT + 1, self.bias.size()[0]);
        let step_width = padded.size()[1];
        // [steps * bands, span * channels]: offset k's weights in columns k C .. (k + 1) C.
        let by_offset = self
            .weights
            .view([span, step_width, channels])
            .permute([1, 0, 2])
            .reshape([step_width, span * channels]);
        let parts: Vec<Tensor> = (0..n)
            .step_by(CHUNK as usize)
            .map(|start| {
                let len = CHUNK.min(n - start);
                let y = padded
                    .narrow(0, start, len + 2 * CONTEXT)
                    .matmul(&by_offset);
                (0..span).fold(self.bias.unsqueeze(0).repeat([len, 1]), |sum, k| {
                    sum + y.narrow(0, k, len).narrow(1, k * channels, channels)
                })
            })
            .collect();
        Tensor::cat(&parts, 0)
    }
}

/// The design rows `[frames, width]` of one take (what [`RidgeHead::predict`] reads), float.
pub fn windows(features: &Tensor, frames: usize, rate: usize) -> Tensor {
    rows(&padded_steps(features, frames, rate), 0, frames as i64)
}

/// The sums of one take's design rows with its targets `y` `[frames, channels]`, built
/// [`CHUNK`] frames at a time (a long take's rows never sit in memory whole).
pub(crate) fn moments(features: &Tensor, frames: usize, rate: usize, y: &Tensor) -> Moments {
    let padded = padded_steps(features, frames, rate);
    let n = frames as i64;
    let width = padded.size()[1] * (2 * CONTEXT + 1);
    let mut m = Moments::new(width, y.size()[1]);
    for start in (0..n).step_by(CHUNK as usize) {
        let len = CHUNK.min(n - start);
        m.add_rows(&rows(&padded, start, len), &y.narrow(0, start, len));
    }
    m
}

/// Frames `start .. start + len` of the design rows, from [`padded_steps`].
fn rows(padded: &Tensor, start: i64, len: i64) -> Tensor {
    // unfold: [len, steps * bands, 2 CONTEXT + 1] -> frame-major window rows.
    padded
        .narrow(0, start, len + 2 * CONTEXT)
        .unfold(0, 2 * CONTEXT + 1, 1)
        .permute([0, 2, 1])
        .reshape([len, -1])
}

/// `[frames + 2 CONTEXT, steps * bands]`: each frame's kept sub-steps in one row, with
/// `CONTEXT` rows of zeros (the training mean of the normalised features) either side.
fn padded_steps(features: &Tensor, frames: usize, rate: usize) -> Tensor {
    let bands = features.size()[1];
    let (n, rate) = (frames as i64, rate as i64);
    let steps = features
        .view([n, rate, bands])
        .slice(1, 0, rate, SUB_STRIDE)
        .reshape([n, -1]);
    let pad = Tensor::zeros([CONTEXT, steps.size()[1]], (Kind::Float, features.device()));
    Tensor::cat(&[&pad, &steps.to_kind(Kind::Float), &pad], 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_holds_its_neighbours_frames_and_zeros_past_the_ends() {
        // 3 frames, rate 2 (one kept step each), 1 band: frame i's step 0 reads 10 i.
        let f = Tensor::from_slice(&[0f32, 1.0, 10.0, 11.0, 20.0, 21.0]).view([6, 1]);
        let x = windows(&f, 3, 2);
        assert_eq!(x.size(), [3, 2 * CONTEXT + 1]);
        assert_eq!(width(2, 1), 2 * CONTEXT + 1);
        let row = |i: i64| Vec::<f32>::try_from(x.get(i)).unwrap();
        let c = CONTEXT as usize;
        // The centre of frame 1's window is frame 1; its neighbours either side, then zeros.
        assert_eq!(&row(1)[c - 1..=c + 1], &[0.0, 10.0, 20.0]);
        assert_eq!(row(1)[c + 2], 0.0);
        assert_eq!(row(0)[c], 0.0);
        assert_eq!(row(2)[c - 2..=c], [0.0, 10.0, 20.0]);
    }

    #[test]
    fn the_head_learns_a_linear_map_and_predicts_it_in_chunks() {
        // Synthetic: a value that is 2x the band's level one frame later, recovered by the
        // head's least squares with a tiny penalty.
        let frames = 5000usize;
        let level: Vec<f32> = (0..frames)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let f = Tensor::from_slice(&level)
            .view([frames as i64, 1])
            .repeat([1, 2])
            .view([-1, 1]);
        let target: Vec<f64> = (0..frames)
            .map(|i| 2.0 * f64::from(level.get(i + 1).copied().unwrap_or(0.0)))
            .collect();
        let y = Tensor::from_slice(&target).view([frames as i64, 1]);
        let normal = moments(&f, frames, 2, &y).normal().unwrap();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let head = RidgeHead::new(&vs.root(), 2, 1, 1);
        head.set(&RidgeHead::solved(&normal, 1e-6));
        let pred = Vec::<f32>::try_from(head.predict(&f, frames, 2).view([-1])).unwrap();
        assert_eq!(pred.len(), frames);
        let worst = pred
            .iter()
            .zip(&target)
            .map(|(p, t)| (f64::from(*p) - t).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-2, "worst error {worst}");
    }
}
