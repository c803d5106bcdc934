//! The audio encoder, one design used with its own weights by AudioNet and KeyNet (and the GRU
//! baseline): a convolution over the sub-frame log-mel, stride-2 stages down to the frame rate,
//! residual convolutions, one bidirectional GRU.

use tch::{Tensor, nn, nn::RNN};

use super::config::EncoderConfig;
use super::data::{self, INFER_CHUNK, INFER_OVERLAP};
use super::dropout::Dropout;

/// Frames per piece when a whole take's convolutions run (bounds the memory of a long take).
const CONV_PIECE: usize = 4096;

#[derive(Debug)]
pub struct Encoder {
    first: nn::Conv1D,
    stages: Vec<nn::Conv1D>,
    frame: Vec<nn::Conv1D>,
    gru: Option<nn::GRU>,
    dropout: f64,
    /// Frames each side of a frame that its convolution features read: the zero padding at a
    /// piece's edge changes no frame further in (see [`Self::forward_take`]).
    reach: usize,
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
            // The first convolution and the stride-2 stages each read k / 2 steps of their
            // input, which sum to k / 2 frames; each residual layer reads one frame more. One
            // frame spare.
            reach: (k / 2) as usize + cfg.frame_layers + 1,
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
        self.recur(self.convolve(x, drop), extra)
    }

    /// A whole take's features `[frames * rate, bands]` (and `extra [frames, extra]`) through
    /// the encoder and then `head` (per frame, `[batch, frames, out_dim] -> [batch, frames, d]`)
    /// -> `[frames, d]`, without dropout. The convolutions run once over the take, in long
    /// pieces that overlap by their reach (the same values as one pass); the GRU and the head run
    /// in the overlapping windows of [`data::chunked_inputs`], near the length of the chunks the
    /// GRU was trained on. Convolving each GRU window on its own redid the windows' overlap, a
    /// quarter of their work (about a tenth of `infer`'s wall time, docs/experiments.md); the
    /// head runs in the windows, so only its narrow output is kept for the whole take.
    pub fn forward_take(
        &self,
        features: &Tensor,
        extra: Option<&Tensor>,
        frames: usize,
        rate: usize,
        head: &dyn Fn(&Tensor) -> Tensor,
    ) -> Tensor {
        let h = data::chunked_inputs_in(
            &[(features, rate)],
            frames,
            CONV_PIECE,
            self.reach,
            1,
            &|x| self.convolve(&x[0], &Dropout::Off),
        );
        let mut inputs = vec![(&h, 1)];
        inputs.extend(extra.map(|e| (e, 1)));
        data::chunked_inputs(&inputs, frames, INFER_CHUNK, INFER_OVERLAP, &|x| {
            head(&self.recur(x[0].shallow_clone(), x.get(1)))
        })
    }

    /// The convolutions: `[batch, frames * rate, bands]` -> `[batch, frames, width]`.
    fn convolve(&self, x: &Tensor, drop: &Dropout) -> Tensor {
        let mut h = x.transpose(1, 2).apply(&self.first).relu();
        for s in &self.stages {
            h = h.apply(s).relu();
        }
        for f in &self.frame {
            h = &h + drop.apply(&h, self.dropout).apply(f).relu();
        }
        drop.apply(&h.transpose(1, 2), self.dropout)
    }

    /// The extra features joined, then the GRU: `[batch, frames, width]` -> `[batch, frames,
    /// out_dim]`.
    fn recur(&self, h: Tensor, extra: Option<&Tensor>) -> Tensor {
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

#[cfg(test)]
mod tests {
    use tch::{Device, Kind};

    use super::*;
    use crate::nets::TrainConfig;

    /// The convolutions over pieces that overlap by `reach` give one pass's values, and by less
    /// they do not: the reach is where the padding at a piece's edge stops mattering.
    #[test]
    fn convolutions_by_pieces_overlapping_by_their_reach_equal_one_pass() {
        let _turn = crate::nets::turn::seeded(6);
        let _guard = tch::no_grad_guard();
        let tiny = TrainConfig::tiny().audio.encoder;
        let layouts = [
            (4, tiny.channels.clone(), 5, 2),
            (1, vec![16], 3, 0),
            (2, vec![8, 12], 7, 1),
        ];
        for (rate, channels, kernel, frame_layers) in layouts {
            let cfg = EncoderConfig {
                channels,
                kernel,
                frame_layers,
                ..tiny.clone()
            };
            let vs = nn::VarStore::new(Device::Cpu);
            let enc = Encoder::new(&vs.root(), 10, 0, &cfg);
            let frames = 90;
            let x = Tensor::randn([(frames * rate) as i64, 10], (Kind::Float, Device::Cpu));
            let whole = enc.convolve(&x.unsqueeze(0), &Dropout::Off).squeeze_dim(0);
            let pieces = |overlap| {
                data::chunked_inputs_in(&[(&x, rate)], frames, 16, overlap, 1, &|x| {
                    enc.convolve(&x[0], &Dropout::Off)
                })
            };
            let gap = |t: Tensor| f64::try_from((t - &whole).abs().max()).unwrap();
            let layout = format!("rate {rate}, kernel {kernel}, {frame_layers} frame layers");
            assert!(gap(pieces(enc.reach)) < 1e-5, "{layout}");
            // The reach has one frame spare: one frame less is still exact, two less is not.
            assert!(gap(pieces(enc.reach - 1)) < 1e-5, "{layout}");
            assert!(gap(pieces(enc.reach - 2)) > 1e-4, "{layout}");
        }
    }
}
