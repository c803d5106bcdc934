//! The C-VAE of a face part: a dense encoder (values, condition) -> (mu, logvar) of z and a dense
//! decoder (z, condition) -> values, on per-channel normalised values. The condition is the
//! emotion weight vector (one weight per emotion of the character).

use tch::{Kind, Tensor, nn};

use super::config::CvaeConfig;

#[derive(Debug)]
pub struct Cvae {
    enc1: nn::Linear,
    enc2: nn::Linear,
    mu: nn::Linear,
    logvar: nn::Linear,
    dec1: nn::Linear,
    dec2: nn::Linear,
    out: nn::Linear,
    pub channels: i64,
    pub cond: i64,
    pub latent: i64,
}

impl Cvae {
    pub fn new(p: &nn::Path, channels: i64, cond: i64, cfg: &CvaeConfig) -> Self {
        let h = cfg.hidden;
        let z = cfg.latent;
        let lin = |name: &str, i: i64, o: i64| nn::linear(p / name, i, o, Default::default());
        Cvae {
            enc1: lin("enc1", channels + cond, h),
            enc2: lin("enc2", h, h),
            mu: lin("mu", h, z),
            logvar: lin("logvar", h, z),
            dec1: lin("dec1", z + cond, h),
            dec2: lin("dec2", h, h),
            out: lin("out", h, channels),
            channels,
            cond,
            latent: z,
        }
    }

    /// `x [.., channels]`, `c [.., cond]` -> `(mu, logvar)`, each `[.., latent]`.
    pub fn encode(&self, x: &Tensor, c: &Tensor) -> (Tensor, Tensor) {
        let h = Tensor::cat(&[x, c], -1).apply(&self.enc1).elu();
        let h = h.apply(&self.enc2).elu();
        (h.apply(&self.mu), h.apply(&self.logvar).clamp(-12.0, 8.0))
    }

    /// `z [.., latent]`, `c [.., cond]` -> values `[.., channels]` (normalised).
    pub fn decode(&self, z: &Tensor, c: &Tensor) -> Tensor {
        let h = Tensor::cat(&[z, c], -1).apply(&self.dec1).elu();
        h.apply(&self.dec2).elu().apply(&self.out)
    }

    /// The training loss: mean squared reconstruction error per channel (over the entries
    /// `present` marks, where given: a cast's member may lack channels) plus `kl_weight` times
    /// the KL divergence to N(0, I) summed over latent dimensions (both averaged over frames).
    /// Returns (loss, reconstruction MSE, KL).
    pub fn loss(
        &self,
        x: &Tensor,
        c: &Tensor,
        present: Option<&Tensor>,
        kl_weight: f64,
    ) -> (Tensor, Tensor, Tensor) {
        let (mu, logvar) = self.encode(x, c);
        let eps = mu.randn_like();
        let z = &mu + (&logvar * 0.5).exp() * eps;
        let recon = match present {
            None => self.decode(&z, c).mse_loss(x, tch::Reduction::Mean),
            Some(m) => crate::nets::train::masked_mean(&(self.decode(&z, c) - x).square(), Some(m)),
        };
        let kl = ((mu.square() + logvar.exp() - &logvar - 1.0) * 0.5)
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float);
        let loss = &recon + &kl * kl_weight;
        (loss, recon, kl)
    }
}
