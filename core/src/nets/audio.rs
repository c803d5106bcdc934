//! The audio side: one encoder design (convolutions over the sub-frame log-mel, stride-2 stages
//! down to the frame rate, residual convolutions, one bidirectional GRU), used with its own
//! weights by AudioNet (dense head -> the C-VAE's latent) and KeyNet (dense head -> per channel a
//! key logit and in/out slopes).

use tch::{Tensor, nn, nn::RNN};

use super::config::{AudioNetConfig, EncoderConfig, KeyNetConfig};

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
    pub fn new(p: &nn::Path, bands: i64, cfg: &EncoderConfig) -> Self {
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
                width,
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
                width
            },
        }
    }

    /// `x [batch, frames * rate, bands]` (normalised) -> `[batch, frames, out_dim]`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let mut h = x.transpose(1, 2).apply(&self.first).relu();
        for s in &self.stages {
            h = h.apply(s).relu();
        }
        for f in &self.frame {
            h = &h + h.dropout(self.dropout, train).apply(f).relu();
        }
        let h = h.transpose(1, 2).dropout(self.dropout, train);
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
        let encoder = Encoder::new(&(p / "encoder"), bands, &cfg.encoder);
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

    /// `[batch, frames * rate, bands]` -> `[batch, frames, latent]`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let h = self.encoder.forward(x, train);
        h.apply(&self.hidden)
            .relu()
            .dropout(self.dropout, train)
            .apply(&self.out)
    }
}

/// KeyNet: audio -> per frame and channel a key logit, an in slope and an out slope (slopes in
/// normalised value units per frame).
#[derive(Debug)]
pub struct KeyNet {
    pub encoder: Encoder,
    hidden: nn::Linear,
    out: nn::Linear,
    channels: i64,
    dropout: f64,
}

impl KeyNet {
    pub fn new(p: &nn::Path, bands: i64, channels: i64, cfg: &KeyNetConfig) -> Self {
        let encoder = Encoder::new(&(p / "encoder"), bands, &cfg.encoder);
        let hidden = nn::linear(
            p / "hidden",
            encoder.out_dim,
            cfg.head_hidden,
            Default::default(),
        );
        let out = nn::linear(p / "out", cfg.head_hidden, 3 * channels, Default::default());
        KeyNet {
            encoder,
            hidden,
            out,
            channels,
            dropout: cfg.encoder.dropout,
        }
    }

    /// `[batch, frames * rate, bands]` -> `[batch, frames, channels, 3]`: logit, in, out slope.
    pub fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let h = self.encoder.forward(x, train);
        let y = h
            .apply(&self.hidden)
            .relu()
            .dropout(self.dropout, train)
            .apply(&self.out);
        let s = y.size();
        y.view([s[0], s[1], self.channels, 3])
    }
}
