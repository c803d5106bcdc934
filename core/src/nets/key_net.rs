//! KeyNet: its own encoder reading the audio and the part's curve, then per channel a key logit and
//! in/out slopes.

use tch::{Tensor, nn};

use super::config::KeyNetConfig;
use super::dropout::Dropout;
use super::encoder::Encoder;

/// KeyNet: audio (and, with `curve_input`, the part's curve; in a conditioned cast, the member's
/// one-hot) -> per frame and channel a key logit, an in slope and an out slope (slopes in
/// normalised value units per frame).
#[derive(Debug)]
pub struct KeyNet {
    pub encoder: Encoder,
    curve: Option<nn::Conv1D>,
    hidden: nn::Linear,
    out: nn::Linear,
    channels: i64,
    /// The width of the member one-hot it reads (0 outside a conditioned cast).
    pub members: i64,
    dropout: f64,
}

impl KeyNet {
    /// `members`: the width of the member one-hot (0 outside a conditioned cast).
    pub fn new(p: &nn::Path, bands: i64, channels: i64, members: i64, cfg: &KeyNetConfig) -> Self {
        let curve = cfg.curve_input.then(|| {
            nn::conv1d(
                p / "curve",
                3 * channels,
                cfg.curve_hidden,
                5,
                nn::ConvConfig {
                    padding: 2,
                    ..Default::default()
                },
            )
        });
        let extra = if cfg.curve_input { cfg.curve_hidden } else { 0 } + members;
        let encoder = Encoder::new(&(p / "encoder"), bands, extra, &cfg.encoder);
        let hidden = nn::linear(
            p / "hidden",
            encoder.out_dim,
            cfg.head_hidden,
            Default::default(),
        );
        let out = nn::linear(p / "out", cfg.head_hidden, 3 * channels, Default::default());
        KeyNet {
            encoder,
            curve,
            hidden,
            out,
            channels,
            members,
            dropout: cfg.encoder.dropout,
        }
    }

    /// Audio `[batch, frames * rate, bands]`, the part's normalised curve `[batch, frames,
    /// channels]` (read only with `curve_input`) and the condition `[batch, frames, ..]` whose
    /// last `members` columns are the member's one-hot (read only in a conditioned cast) ->
    /// `[batch, frames, channels, 3]`: logit, in slope, out slope.
    pub fn forward(&self, x: &Tensor, curve: &Tensor, cond: &Tensor, drop: &Dropout) -> Tensor {
        let extra = self.extra(curve, cond);
        self.head(&self.encoder.forward(x, extra.as_ref(), drop), drop)
    }

    /// A whole take: features `[frames * rate, bands]`, curve `[frames, channels]` and
    /// condition `[frames, ..]` -> `[frames, channels, 3]` (no dropout; the encoder's
    /// [`Encoder::forward_take`]).
    pub fn forward_take(
        &self,
        features: &Tensor,
        curve: &Tensor,
        cond: &Tensor,
        frames: usize,
        rate: usize,
    ) -> Tensor {
        let extra = self
            .extra(&curve.unsqueeze(0), &cond.unsqueeze(0))
            .map(|e| e.squeeze_dim(0));
        self.encoder
            .forward_take(features, extra.as_ref(), frames, rate, &|h| {
                self.head(h, &Dropout::Off)
            })
    }

    /// The per-frame features beside the audio's, `[batch, frames, ..]`: the curve's and the
    /// member's one-hot, where the net reads them.
    fn extra(&self, curve: &Tensor, cond: &Tensor) -> Option<Tensor> {
        let mut extra: Vec<Tensor> = self
            .curve
            .iter()
            .map(|conv| {
                curve_features(curve)
                    .transpose(1, 2)
                    .apply(conv)
                    .relu()
                    .transpose(1, 2)
            })
            .collect();
        if self.members > 0 {
            extra.push(super::condition::member_columns(cond, self.members));
        }
        match extra.len() {
            0 => None,
            1 => extra.pop(),
            _ => Some(Tensor::cat(&extra, -1)),
        }
    }

    /// The heads on the encoder's output `[.., out_dim]` -> `[.., channels, 3]`.
    fn head(&self, h: &Tensor, drop: &Dropout) -> Tensor {
        let y = drop
            .apply(&h.apply(&self.hidden).relu(), self.dropout)
            .apply(&self.out);
        let mut size = y.size();
        size.pop();
        size.extend([self.channels, 3]);
        y.view(size.as_slice())
    }
}

/// `[batch, frames, channels]` -> `[batch, frames, 3 * channels]`: the values, their central
/// difference and their second difference (ends repeated), both times 4 to bring them near the
/// values' magnitude.
fn curve_features(v: &Tensor) -> Tensor {
    let n = v.size()[1];
    if n < 2 {
        return Tensor::cat(&[v.shallow_clone(), v.zeros_like(), v.zeros_like()], 2);
    }
    let prev = Tensor::cat(&[v.narrow(1, 0, 1), v.narrow(1, 0, n - 1)], 1);
    let next = Tensor::cat(&[v.narrow(1, 1, n - 1), v.narrow(1, n - 1, 1)], 1);
    let velocity = (&next - &prev) * 2.0; // (next - prev) / 2 x 4
    let acceleration = (&next - v * 2.0 + &prev) * 4.0;
    Tensor::cat(&[v.shallow_clone(), velocity, acceleration], 2)
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind};

    use super::*;
    use crate::nets::TrainConfig;

    #[test]
    fn curve_features_are_values_velocity_and_acceleration() {
        let v = Tensor::from_slice(&[0f32, 1.0, 4.0, 9.0]).view([1, 4, 1]);
        let f = curve_features(&v);
        assert_eq!(f.size(), vec![1, 4, 3]);
        let row = |t: i64| Vec::<f32>::try_from(f.get(0).get(t)).unwrap();
        // Frame 1: value 1, central difference (4 - 0) / 2 = 2, second difference 2 (both x4).
        assert_eq!(row(1), vec![1.0, 8.0, 8.0]);
        // Ends repeat their sample: frame 0 sees (1 - 0) / 2 and 1 - 0 + 0.
        assert_eq!(row(0), vec![0.0, 2.0, 4.0]);
    }

    #[test]
    fn keynet_output_depends_on_the_curve_only_when_it_reads_it() {
        let _turn = crate::nets::turn::seeded(3);
        let x = Tensor::randn([1, 32 * 4, 80], (Kind::Float, Device::Cpu));
        let a = Tensor::zeros([1, 32, 5], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([1, 32, 5], (Kind::Float, Device::Cpu));
        for curve_input in [true, false] {
            let mut cfg = TrainConfig::tiny().keys;
            cfg.curve_input = curve_input;
            let vs = nn::VarStore::new(Device::Cpu);
            let net = KeyNet::new(&vs.root(), 80, 5, 0, &cfg);
            let cond = Tensor::zeros([1, 32, 2], (Kind::Float, Device::Cpu));
            let diff = f64::try_from(
                (net.forward(&x, &a, &cond, &Dropout::Off)
                    - net.forward(&x, &b, &cond, &Dropout::Off))
                .abs()
                .max(),
            )
            .unwrap();
            assert_eq!(
                diff > 1e-6,
                curve_input,
                "curve_input {curve_input}: {diff}"
            );
        }
    }

    #[test]
    fn a_take_shorter_than_a_window_gives_what_one_batch_gives() {
        let _turn = crate::nets::turn::seeded(7);
        let _guard = tch::no_grad_guard();
        let frames = 40;
        let x = Tensor::randn([frames * 4, 80], (Kind::Float, Device::Cpu));
        let curve = Tensor::randn([frames, 5], (Kind::Float, Device::Cpu));
        // 2 emotion weights, then the one-hot of 2 members (the second speaks).
        let cond = Tensor::from_slice(&[0.3f32, 0.0, 0.0, 1.0])
            .view([1, 4])
            .expand([frames, 4], false);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = KeyNet::new(&vs.root(), 80, 5, 2, &TrainConfig::tiny().keys);
        let take = net.forward_take(&x, &curve, &cond, frames as usize, 4);
        let batch = net.forward(
            &x.unsqueeze(0),
            &curve.unsqueeze(0),
            &cond.unsqueeze(0),
            &Dropout::Off,
        );
        assert_eq!(take.size(), vec![frames, 5, 3]);
        assert!(take.allclose(&batch.squeeze_dim(0), 1e-5, 1e-5, false));
    }

    #[test]
    fn a_cast_keynet_reads_the_member_and_only_the_member_columns() {
        let _turn = crate::nets::turn::seeded(4);
        let x = Tensor::randn([1, 32 * 4, 80], (Kind::Float, Device::Cpu));
        let curve = Tensor::randn([1, 32, 5], (Kind::Float, Device::Cpu));
        let cfg = TrainConfig::tiny().keys;
        let vs = nn::VarStore::new(Device::Cpu);
        let net = KeyNet::new(&vs.root(), 80, 5, 2, &cfg);
        // Condition: 3 emotion weights, then the one-hot of 2 members.
        let cond = |row: [f32; 5]| {
            Tensor::from_slice(&row)
                .view([1, 1, 5])
                .expand([1, 32, 5], false)
        };
        let y = |row| net.forward(&x, &curve, &cond(row), &Dropout::Off);
        let gap = |a: Tensor, b: Tensor| f64::try_from((a - b).abs().max()).unwrap();
        let first = y([0.0, 0.0, 0.0, 1.0, 0.0]);
        assert!(gap(first.shallow_clone(), y([0.0, 0.0, 0.0, 0.0, 1.0])) > 1e-6);
        assert_eq!(gap(first, y([1.0, 0.5, 0.0, 1.0, 0.0])), 0.0);
    }
}
