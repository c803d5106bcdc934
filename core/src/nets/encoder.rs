//! The audio encoder, one design used with its own weights by AudioNet and KeyNet (and the GRU
//! baseline): a convolution over the sub-frame log-mel, stride-2 stages down to the frame rate,
//! residual convolutions, one bidirectional GRU.

use std::ops::Range;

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
    /// The GRU's weights of each direction (forward, then reverse: input, hidden, their
    /// biases), the same tensors as `gru`'s, to run one direction alone (see [`Self::recur_in`]).
    directions: [Vec<Tensor>; 2],
    gru_hidden: i64,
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
        let directions = ["", "_reverse"].map(|suffix| match &gru {
            Some(_) => ["weight_ih", "weight_hh", "bias_ih", "bias_hh"]
                .iter()
                .map(|w| {
                    (p / "gru")
                        .get(&format!("{w}_l0{suffix}"))
                        .expect("nn::gru names a one-layer GRU's weights so")
                })
                .collect(),
            None => Vec::new(),
        });
        Encoder {
            first,
            stages,
            frame,
            gru,
            directions,
            gru_hidden: cfg.gru_hidden,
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
            &|x, _| self.convolve(&x[0], &Dropout::Off),
        );
        let mut inputs = vec![(&h, 1)];
        inputs.extend(extra.map(|e| (e, 1)));
        data::chunked_inputs(&inputs, frames, INFER_CHUNK, INFER_OVERLAP, &|x, kept| {
            head(&self.recur_in(x[0].shallow_clone(), x.get(1), kept))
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
        let len = h.size()[1] as usize;
        self.recur_in(h, extra, 0..len)
    }

    /// [`Self::recur`] whose output is only needed at the frames `kept`: the forward direction
    /// stops at the span's end and the reverse one starts at its start, since neither reads
    /// past those frames to give the span's values (a window's overlap each side is needed by
    /// one direction only; an eighth less of the GRU's work at inference). Frames outside the
    /// span come back as zeros in the direction that skipped them (on the CPU; a GPU runs the
    /// whole window).
    fn recur_in(&self, h: Tensor, extra: Option<&Tensor>, kept: Range<usize>) -> Tensor {
        let h = match extra {
            Some(e) => Tensor::cat(&[h, e.shallow_clone()], 2),
            None => h,
        };
        let Some(gru) = &self.gru else { return h };
        let len = h.size()[1];
        let (lo, hi) = (kept.start as i64, kept.end as i64);
        // A GPU keeps cuDNN's fused run of both directions, whose weights it flattens into one
        // buffer for that call (one direction alone was not tried there: no GPU here).
        if (lo == 0 && hi == len) || h.device().is_cuda() {
            return gru.seq(&h.contiguous()).0;
        }
        let state = Tensor::zeros([1, h.size()[0], self.gru_hidden], (h.kind(), h.device()));
        let run = |x: &Tensor, weights: &[Tensor]| {
            x.contiguous()
                .gru(&state, weights, true, 1, 0.0, false, false, true)
                .0
        };
        let forward = run(&h.narrow(1, 0, hi), &self.directions[0]);
        let reverse = run(&h.narrow(1, lo, len - lo).flip([1]), &self.directions[1]).flip([1]);
        Tensor::cat(
            &[
                forward.constant_pad_nd([0, 0, 0, len - hi]),
                reverse.constant_pad_nd([0, 0, lo, 0]),
            ],
            2,
        )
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
                data::chunked_inputs_in(&[(&x, rate)], frames, 16, overlap, 1, &|x, _| {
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

    /// Each direction run over only what the kept span needs gives the whole run's values
    /// inside the span (with and without extra features), and the take's windows through
    /// `forward_take` give what the whole windows through the bidirectional GRU give.
    #[test]
    fn the_gru_over_a_kept_span_gives_the_whole_runs_values_there() {
        let _turn = crate::nets::turn::seeded(7);
        let _guard = tch::no_grad_guard();
        let cfg = TrainConfig::tiny().audio.encoder;
        let width = *cfg.channels.last().unwrap();
        for extra in [0, 3] {
            let vs = nn::VarStore::new(Device::Cpu);
            let enc = Encoder::new(&vs.root(), 10, extra, &cfg);
            let h = Tensor::randn([4, 40, width], (Kind::Float, Device::Cpu));
            let e = (extra > 0).then(|| Tensor::randn([4, 40, extra], (Kind::Float, Device::Cpu)));
            let whole = enc.recur(h.shallow_clone(), e.as_ref());
            for kept in [8..32, 0..20, 25..40, 0..40] {
                let part = enc.recur_in(h.shallow_clone(), e.as_ref(), kept.clone());
                let (lo, n) = (kept.start as i64, kept.len() as i64);
                let gap =
                    f64::try_from((part.narrow(1, lo, n) - whole.narrow(1, lo, n)).abs().max())
                        .unwrap();
                assert!(gap < 1e-6, "extra {extra}, span {kept:?}: {gap}");
            }
        }
        // A take of several batches of windows, so that some batch keeps less than its windows.
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = Encoder::new(&vs.root(), 10, 0, &cfg);
        let rate = 4;
        let frames = (INFER_CHUNK * (data::INFER_BATCH + 5)) as i64;
        let x = Tensor::randn([frames * rate, 10], (Kind::Float, Device::Cpu));
        let fast = enc.forward_take(&x, None, frames as usize, rate as usize, &|y| {
            y.shallow_clone()
        });
        let h = enc.convolve(&x.unsqueeze(0), &Dropout::Off).squeeze_dim(0);
        let full = data::chunked_inputs(
            &[(&h, 1)],
            frames as usize,
            INFER_CHUNK,
            INFER_OVERLAP,
            &|y, _| enc.recur(y[0].shallow_clone(), None),
        );
        let gap = f64::try_from((fast - full).abs().max()).unwrap();
        assert!(gap < 1e-5, "forward_take against whole windows: {gap}");
    }
}
