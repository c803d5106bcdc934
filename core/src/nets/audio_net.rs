//! AudioNet: the encoder, then a dense head to the C-VAE's latent and (`residual`, `direct`
//! output) a head straight onto the values; and the ensemble of AudioNets a part keeps.

use tch::{Tensor, nn};

use super::config::{AudioNetConfig, AudioOutput};
use super::cvae::Cvae;
use super::dropout::Dropout;
use super::encoder::Encoder;

/// One AudioNet's output for a batch of frames.
pub struct AudioOut {
    /// `[.., latent]`: what the C-VAE's decoder reads (with the emotion condition).
    pub latent: Tensor,
    /// `[.., channels]` normalised values from the head straight onto them (`residual` and
    /// `direct` output).
    pub residual: Option<Tensor>,
    pub output: AudioOutput,
    /// A conditioned cast's gain and offset per member and channel on the direct head (see
    /// [`MemberHead`]).
    pub member: Option<MemberHead>,
}

/// `audio.member_head`: the direct head's values of member m are `r * (1 + k gain[m]) + k
/// bias[m]`, both `[members, channels]` and zero at the start, so that a member's amplitude and
/// rest pose need not reach the shared head through the decoder alone; `k` is
/// `audio.member_head_rate` (how much faster than the other variables they move).
#[derive(Debug)]
pub struct MemberHead {
    gain: Tensor,
    bias: Tensor,
    rate: f64,
}

impl MemberHead {
    fn shallow_clone(&self) -> Self {
        MemberHead {
            gain: self.gain.shallow_clone(),
            bias: self.bias.shallow_clone(),
            rate: self.rate,
        }
    }

    /// `r` `[.., channels]` under condition `c`, whose last columns are the member's one-hot.
    fn apply(&self, r: &Tensor, c: &Tensor) -> Tensor {
        let m = super::condition::member_columns(c, self.gain.size()[0]);
        r * (m.matmul(&self.gain) * self.rate + 1.0) + m.matmul(&self.bias) * self.rate
    }
}

impl AudioOut {
    /// The part's normalised values under condition `c` (see [`AudioOutput`]).
    pub fn values(&self, cvae: &Cvae, c: &Tensor) -> Tensor {
        let residual = match (&self.residual, &self.member) {
            (Some(r), Some(head)) => Some(head.apply(r, c)),
            (r, _) => r.as_ref().map(Tensor::shallow_clone),
        };
        match (self.output, &residual) {
            (AudioOutput::Direct, Some(r)) => {
                if f64::try_from(c.abs().max()).is_ok_and(|m| m == 0.0) {
                    r.shallow_clone()
                } else {
                    // The difference first: exactly 0 on the frames the mix leaves neutral. In a
                    // conditioned cast the member's one-hot is never zero: the decoder's
                    // difference carries the member's style onto the shared head.
                    let delta =
                        cvae.decode(&self.latent, c) - cvae.decode(&self.latent, &c.zeros_like());
                    r + delta
                }
            }
            (_, Some(r)) => cvae.decode(&self.latent, c) + r,
            (_, None) => cvae.decode(&self.latent, c),
        }
    }
}

/// AudioNet: audio -> the C-VAE latent (and the residual), per frame.
#[derive(Debug)]
pub struct AudioNet {
    pub encoder: Encoder,
    hidden: nn::Linear,
    out: nn::Linear,
    residual: Option<nn::Linear>,
    member: Option<MemberHead>,
    /// Member columns the GRU reads beside the audio (0: none; `audio.member_input`).
    member_input: i64,
    output: AudioOutput,
    dropout: f64,
}

impl AudioNet {
    /// `members`: the conditioned cast's member columns at the end of the condition (0: none).
    pub fn new(
        p: &nn::Path,
        (bands, latent, channels): (i64, i64, i64),
        members: i64,
        cfg: &AudioNetConfig,
    ) -> Self {
        let member_input = if cfg.member_input { members } else { 0 };
        let encoder = Encoder::new(&(p / "encoder"), bands, member_input, &cfg.encoder);
        let hidden = nn::linear(
            p / "hidden",
            encoder.out_dim,
            cfg.head_hidden,
            Default::default(),
        );
        let out = nn::linear(p / "out", cfg.head_hidden, latent, Default::default());
        // Starts at zero: training begins from the decoder's poses (or the mean pose) alone.
        let residual = (cfg.output != AudioOutput::Decoded).then(|| {
            nn::linear(
                p / "residual",
                cfg.head_hidden,
                channels,
                nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                },
            )
        });
        let member = (cfg.member_head && members > 0 && residual.is_some()).then(|| MemberHead {
            gain: p.zeros("member_gain", &[members, channels]),
            bias: p.zeros("member_bias", &[members, channels]),
            rate: cfg.member_head_rate,
        });
        AudioNet {
            encoder,
            hidden,
            out,
            residual,
            member,
            member_input,
            output: cfg.output,
            dropout: cfg.encoder.dropout,
        }
    }

    /// The member columns of condition `cond` `[.., frames, condition]` that the GRU reads
    /// (`audio.member_input`), if it reads any.
    fn extra(&self, cond: &Tensor) -> Option<Tensor> {
        (self.member_input > 0).then(|| super::condition::member_columns(cond, self.member_input))
    }

    /// `[batch, frames * rate, bands]` under condition `cond` `[batch, frames, condition]` ->
    /// `[batch, frames, ..]`.
    pub fn forward(&self, x: &Tensor, cond: &Tensor, drop: &Dropout) -> AudioOut {
        let extra = self.extra(cond);
        self.head(&self.encoder.forward(x, extra.as_ref(), drop), drop)
    }

    /// A whole take's features `[frames * rate, bands]` -> `[frames, ..]` (no dropout; the
    /// encoder's [`Encoder::forward_take`]).
    pub fn forward_take(
        &self,
        features: &Tensor,
        frames: usize,
        rate: usize,
        cond: &Tensor,
    ) -> AudioOut {
        let latent_dim = self.out.ws.size()[0];
        let extra = self.extra(cond);
        let y = self
            .encoder
            .forward_take(features, extra.as_ref(), frames, rate, &|h| {
                let o = self.head(h, &Dropout::Off);
                match o.residual {
                    Some(r) => Tensor::cat(&[o.latent, r], -1),
                    None => o.latent,
                }
            });
        let width = y.size()[1];
        AudioOut {
            latent: y.narrow(1, 0, latent_dim),
            residual: (width > latent_dim).then(|| y.narrow(1, latent_dim, width - latent_dim)),
            output: self.output,
            member: self.member.as_ref().map(MemberHead::shallow_clone),
        }
    }

    /// The heads on the encoder's output `[.., out_dim]`.
    fn head(&self, h: &Tensor, drop: &Dropout) -> AudioOut {
        let h = drop.apply(&h.apply(&self.hidden).relu(), self.dropout);
        AudioOut {
            latent: h.apply(&self.out),
            residual: self.residual.as_ref().map(|r| h.apply(r)),
            output: self.output,
            member: self.member.as_ref().map(MemberHead::shallow_clone),
        }
    }
}

/// The AudioNets of a part, each trained on its own subset of the takes and seed; their values
/// are averaged before keying (docs/design.md, "The learning core").
#[derive(Debug)]
pub struct AudioEnsemble {
    pub members: Vec<AudioNet>,
}

impl AudioEnsemble {
    /// `members` AudioNets under one variable store: at its root for one (the layout of bundles
    /// from before ensembles), under `m0`, `m1`, ... otherwise.
    pub fn new(p: &nn::Path, sizes: (i64, i64, i64), cast: i64, cfg: &AudioNetConfig) -> Self {
        let members = match cfg.members.max(1) {
            1 => vec![AudioNet::new(p, sizes, cast, cfg)],
            n => (0..n)
                .map(|k| AudioNet::new(&(p / format!("m{k}")), sizes, cast, cfg))
                .collect(),
        };
        AudioEnsemble { members }
    }

    /// A whole take's normalised values `[frames, channels]` under condition `cond`
    /// `[frames, emotions]`: the members' mean.
    pub fn values_take(
        &self,
        cvae: &Cvae,
        features: &Tensor,
        frames: usize,
        rate: usize,
        cond: &Tensor,
    ) -> Tensor {
        let outs = self.outputs_take(features, frames, rate, cond);
        mean_values(&outs, cvae, cond)
    }

    /// Every member's output on a whole take, the members on threads of their own: one
    /// member's passes are too small to keep a second core busy, and inference speed (500x real
    /// time and more) is part of the product.
    ///
    /// `cond` `[frames, condition]`: what a cast's members read beside the audio
    /// (`audio.member_input`).
    pub fn outputs_take(
        &self,
        features: &Tensor,
        frames: usize,
        rate: usize,
        cond: &Tensor,
    ) -> Vec<AudioOut> {
        if self.members.len() == 1 {
            return self.outputs_take_serial(features, frames, rate, cond);
        }
        let members: Vec<SharedNet> = self
            .members
            .iter()
            .map(|m| SharedNet(m, features.shallow_clone(), cond.shallow_clone()))
            .collect();
        crate::parallel::map_in_order(&members, members.len(), |_, m| {
            // Grad mode is per thread in libtorch.
            let _guard = tch::no_grad_guard();
            m.0.forward_take(&m.1, frames, rate, &m.2)
        })
    }

    /// Every member's output on a whole take, one member after the other (the reference for
    /// [`Self::outputs_take`]'s threads).
    pub fn outputs_take_serial(
        &self,
        features: &Tensor,
        frames: usize,
        rate: usize,
        cond: &Tensor,
    ) -> Vec<AudioOut> {
        self.members
            .iter()
            .map(|m| m.forward_take(features, frames, rate, cond))
            .collect()
    }
}

/// An AudioNet, the take's features and its condition, for one of the threads that run the
/// members at once.
struct SharedNet<'a>(&'a AudioNet, Tensor, Tensor);

// SAFETY: `Tensor` is not `Sync` because a tensor can be written in place. `SharedNet` is only
// used by `outputs_take`, whose threads run `forward_take` without gradients: every op there
// reads the weights and the features and writes new tensors, and libtorch's reference counts
// are atomic, so concurrent reads of the same weights and features are sound.
unsafe impl Sync for SharedNet<'_> {}
// SAFETY: as above; `Tensor` itself is `Send`.
unsafe impl Send for SharedNet<'_> {}

/// The mean over members' outputs of their values under `cond`.
pub fn mean_values(outs: &[AudioOut], cvae: &Cvae, cond: &Tensor) -> Tensor {
    let sum = outs
        .iter()
        .map(|o| o.values(cvae, cond))
        .reduce(|a, b| a + b)
        .expect("an ensemble has at least one member");
    sum / outs.len() as f64
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, nn};

    use super::*;
    use crate::nets::{TrainConfig, data};

    #[test]
    fn the_member_head_scales_and_shifts_each_members_values_only() {
        let opts = (Kind::Float, Device::Cpu);
        let head = MemberHead {
            // Two members, two channels: member 0 moves channel 0 twice as far, member 1 shifts
            // channel 1 by 0.5.
            gain: Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).view([2, 2]),
            bias: Tensor::from_slice(&[0.0f32, 0.0, 0.0, 0.5]).view([2, 2]),
            rate: 1.0,
        };
        let r = Tensor::from_slice(&[0.3f32, -0.2]).view([1, 2]);
        // The condition: one emotion weight, then the member's one-hot.
        let cond = |row: [f32; 3]| Tensor::from_slice(&row).view([1, 3]).to_kind(opts.0);
        let at = |c: &Tensor| Vec::<f32>::try_from(head.apply(&r, c).view([-1])).unwrap();
        assert_eq!(at(&cond([0.7, 1.0, 0.0])), [0.6, -0.2]);
        assert_eq!(at(&cond([0.7, 0.0, 1.0])), [0.3, 0.3]);
        // Member columns at zero (the emotion probe): the shared head as it is.
        assert_eq!(at(&cond([0.7, 0.0, 0.0])), [0.3, -0.2]);
        // At rate 2 the same variables move twice as far.
        let fast = MemberHead { rate: 2.0, ..head };
        let at = |c: &Tensor| Vec::<f32>::try_from(fast.apply(&r, c).view([-1])).unwrap();
        let near = |got: Vec<f32>, want: [f32; 2]| {
            assert!(
                got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6),
                "{got:?}"
            );
        };
        near(at(&cond([0.7, 1.0, 0.0])), [0.9, -0.2]);
        near(at(&cond([0.7, 0.0, 1.0])), [0.3, 0.8]);
    }

    #[test]
    fn members_on_threads_give_what_they_give_one_after_the_other() {
        let _turn = crate::nets::turn::seeded(5);
        let mut cfg = TrainConfig::tiny().audio;
        cfg.members = 3;
        let vs = nn::VarStore::new(Device::Cpu);
        let ensemble = AudioEnsemble::new(&vs.root(), (80, 4, 6), 0, &cfg);
        // Long enough for several windows, and for more than one batch of them.
        let frames = (data::INFER_BATCH + 3) * data::INFER_CHUNK;
        let features = Tensor::randn([(frames * 4) as i64, 80], (Kind::Float, Device::Cpu));
        let _guard = tch::no_grad_guard();
        let cond = Tensor::zeros([frames as i64, 1], (Kind::Float, Device::Cpu));
        let threaded = ensemble.outputs_take(&features, frames, 4, &cond);
        let serial = ensemble.outputs_take_serial(&features, frames, 4, &cond);
        assert_eq!(threaded.len(), 3);
        for (t, s) in threaded.iter().zip(&serial) {
            assert_eq!(t.latent.size(), vec![frames as i64, 4]);
            assert!(t.latent.equal(&s.latent));
        }
        // The members differ (each has its own weights), so the comparison above means something.
        assert!(!threaded[0].latent.equal(&threaded[1].latent));
    }

    /// With `audio.member_input` the GRU reads the member's one-hot: the same audio gives each
    /// member its own curve before any head. Without it the condition is not read there.
    #[test]
    fn the_member_input_reaches_the_encoder_only_when_asked() {
        let _turn = crate::nets::turn::seeded(7);
        let _guard = tch::no_grad_guard();
        let frames = 40;
        let features = Tensor::randn([(frames * 4) as i64, 80], (Kind::Float, Device::Cpu));
        // One emotion column, then two members' one-hot.
        let member = |m: usize| {
            let c = Tensor::zeros([frames as i64, 3], (Kind::Float, Device::Cpu));
            let _ = c.narrow(1, 1 + m as i64, 1).fill_(1.0);
            c
        };
        for input in [false, true] {
            let mut cfg = TrainConfig::tiny().audio;
            cfg.member_input = input;
            let vs = nn::VarStore::new(Device::Cpu);
            let net = AudioNet::new(&vs.root(), (80, 4, 6), 2, &cfg);
            let a = net.forward_take(&features, frames, 4, &member(0)).latent;
            let b = net.forward_take(&features, frames, 4, &member(1)).latent;
            assert_eq!(a.size(), vec![frames as i64, 4]);
            assert_eq!(!a.equal(&b), input, "member_input {input}");
        }
    }
}
