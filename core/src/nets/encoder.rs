//! The audio encoder, one design used with its own weights by AudioNet and KeyNet (and the GRU
//! baseline): a convolution over the sub-frame log-mel, stride-2 stages down to the frame rate,
//! residual convolutions, one bidirectional GRU.

use tch::{Tensor, nn, nn::RNN};

use super::config::EncoderConfig;
use super::dropout::Dropout;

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
    pub fn forward(&self, x: &Tensor, extra: Option<&Tensor>, drop: &Dropout) -> Tensor {
        let mut h = x.transpose(1, 2).apply(&self.first).relu();
        for s in &self.stages {
            h = h.apply(s).relu();
        }
        for f in &self.frame {
            h = &h + drop.apply(&h, self.dropout).apply(f).relu();
        }
        let h = drop.apply(&h.transpose(1, 2), self.dropout);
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
