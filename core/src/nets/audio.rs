//! The audio side: one encoder design (convolutions over the sub-frame log-mel, stride-2 stages
//! down to the frame rate, residual convolutions, one bidirectional GRU), used with its own
//! weights by AudioNet (dense head -> the C-VAE's latent) and KeyNet (dense head -> per channel a
//! key logit and in/out slopes, reading the part's curve beside the audio).

use tch::{Tensor, nn, nn::RNN};

use super::config::{AudioNetConfig, EncoderConfig, KeyNetConfig};
use super::data::{self, INFER_CHUNK, INFER_OVERLAP};

#[derive(Debug)]
pub struct Encoder {
    first: nn::Conv1D,
    stages: Vec<nn::Conv1D>,
    frame: Vec<nn::Conv1D>,
    gru: Option<nn::GRU>,
    dropout: f64,
    pub out_dim: i64,
}

impl Encoder {
    /// `extra`: width of per-frame features that join the audio features before the GRU (0 =
    /// none).
    pub fn new(p: &nn::Path, bands: i64, extra: i64, cfg: &EncoderConfig) -> Self {
        let k = cfg.kernel;
        let conv = |name: String, i: i64, o: i64, k: i64, stride: i64| {
            nn::conv1d(
                p / name,
                i,
                o,
                k,
                nn::ConvConfig {
                    stride,
                    padding: k / 2,
                    ..Default::default()
                },
            )
        };
        let first = conv("first".into(), bands, cfg.channels[0], k, 1);
        let stages = cfg
            .channels
            .windows(2)
            .enumerate()
            .map(|(i, w)| conv(format!("stage{i}"), w[0], w[1], k, 2))
            .collect();
        let width = *cfg.channels.last().unwrap_or(&cfg.channels[0]);
        let frame = (0..cfg.frame_layers)
            .map(|i| conv(format!("frame{i}"), width, width, 3, 1))
            .collect();
        let gru = (cfg.gru_hidden > 0).then(|| {
            nn::gru(
                p / "gru",
                width + extra,
                cfg.gru_hidden,
                nn::RNNConfig {
                    bidirectional: true,
                    batch_first: true,
                    ..Default::default()
                },
            )
        });
        Encoder {
            first,
            stages,
            frame,
            gru,
            dropout: cfg.dropout,
            out_dim: if cfg.gru_hidden > 0 {
                2 * cfg.gru_hidden
            } else {
                width + extra
            },
        }
    }

    /// `x [batch, frames * rate, bands]` (normalised), `extra [batch, frames, extra]` ->
    /// `[batch, frames, out_dim]`.
    pub fn forward(&self, x: &Tensor, extra: Option<&Tensor>, train: bool) -> Tensor {
        let mut h = x.transpose(1, 2).apply(&self.first).relu();
        for s in &self.stages {
            h = h.apply(s).relu();
        }
        for f in &self.frame {
            h = &h + h.dropout(self.dropout, train).apply(f).relu();
        }
        let h = h.transpose(1, 2).dropout(self.dropout, train);
        let h = match extra {
            Some(e) => Tensor::cat(&[h, e.shallow_clone()], 2),
            None => h,
        };
        match &self.gru {
            Some(gru) => gru.seq(&h.contiguous()).0,
            None => h,
        }
    }
}

/// AudioNet: audio -> the C-VAE latent, per frame.
#[derive(Debug)]
pub struct AudioNet {
    pub encoder: Encoder,
    hidden: nn::Linear,
    out: nn::Linear,
    dropout: f64,
}

impl AudioNet {
    pub fn new(p: &nn::Path, bands: i64, latent: i64, cfg: &AudioNetConfig) -> Self {
        let encoder = Encoder::new(&(p / "encoder"), bands, 0, &cfg.encoder);
        let hidden = nn::linear(
            p / "hidden",
            encoder.out_dim,
            cfg.head_hidden,
            Default::default(),
        );
        let out = nn::linear(p / "out", cfg.head_hidden, latent, Default::default());
        AudioNet {
            encoder,
            hidden,
            out,
            dropout: cfg.encoder.dropout,
        }
    }

    /// A whole take's features `[frames * rate, bands]` -> `[frames, latent]` (no dropout), in
    /// the overlapping windows of [`data::chunked`].
    pub fn forward_take(&self, features: &Tensor, frames: usize, rate: usize) -> Tensor {
        data::chunked(features, frames, rate, INFER_CHUNK, INFER_OVERLAP, &|x| {
            self.forward(x, false)
        })
    }

    /// `[batch, frames * rate, bands]` -> `[batch, frames, latent]`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let h = self.encoder.forward(x, None, train);
        h.apply(&self.hidden)
            .relu()
            .dropout(self.dropout, train)
            .apply(&self.out)
    }
}

/// KeyNet: audio (and, with `curve_input`, the part's curve) -> per frame and channel a key
/// logit, an in slope and an out slope (slopes in normalised value units per frame).
#[derive(Debug)]
pub struct KeyNet {
    pub encoder: Encoder,
    curve: Option<nn::Conv1D>,
    hidden: nn::Linear,
    out: nn::Linear,
    channels: i64,
    dropout: f64,
}

impl KeyNet {
    pub fn new(p: &nn::Path, bands: i64, channels: i64, cfg: &KeyNetConfig) -> Self {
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
        let extra = if cfg.curve_input { cfg.curve_hidden } else { 0 };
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
            dropout: cfg.encoder.dropout,
        }
    }

    /// Audio `[batch, frames * rate, bands]` and the part's normalised curve `[batch, frames,
    /// channels]` (read only with `curve_input`) -> `[batch, frames, channels, 3]`: logit, in
    /// slope, out slope.
    pub fn forward(&self, x: &Tensor, curve: &Tensor, train: bool) -> Tensor {
        let extra = self.curve.as_ref().map(|conv| {
            curve_features(curve)
                .transpose(1, 2)
                .apply(conv)
                .relu()
                .transpose(1, 2)
        });
        let h = self.encoder.forward(x, extra.as_ref(), train);
        let y = h
            .apply(&self.hidden)
            .relu()
            .dropout(self.dropout, train)
            .apply(&self.out);
        let s = y.size();
        y.view([s[0], s[1], self.channels, 3])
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
        tch::manual_seed(3);
        let x = Tensor::randn([1, 32 * 4, 80], (Kind::Float, Device::Cpu));
        let a = Tensor::zeros([1, 32, 5], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([1, 32, 5], (Kind::Float, Device::Cpu));
        for curve_input in [true, false] {
            let mut cfg = TrainConfig::tiny().keys;
            cfg.curve_input = curve_input;
            let vs = nn::VarStore::new(Device::Cpu);
            let net = KeyNet::new(&vs.root(), 80, 5, &cfg);
            let diff = f64::try_from(
                (net.forward(&x, &a, false) - net.forward(&x, &b, false))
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
}
