//! Where tensors live: `--device auto|cpu|cuda`, CPU by default.

use crate::Error;

/// The user's choice of compute device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// CUDA when libtorch sees a GPU, else CPU.
    Auto,
    #[default]
    Cpu,
    Cuda,
}

impl DeviceChoice {
    /// Resolves the choice to a libtorch device; asking for CUDA where there is none is an error,
    /// not a silent fall back to CPU.
    pub fn resolve(self) -> Result<tch::Device, Error> {
        match self {
            DeviceChoice::Cpu => Ok(tch::Device::Cpu),
            DeviceChoice::Auto => Ok(tch::Device::cuda_if_available()),
            DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            DeviceChoice::Cuda => Err(Error::Invalid(
                "--device cuda: libtorch sees no CUDA device (the default set-up installs the CPU \
                 libtorch; use --device cpu or auto)"
                    .into(),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};

    /// A broken libtorch install shows here first: a tiny network must learn a linear map.
    #[test]
    fn libtorch_trains_a_tiny_network() {
        let _turn = crate::nets::turn::seeded(0);
        let device = DeviceChoice::Cpu.resolve().unwrap();
        let vs = nn::VarStore::new(device);
        let net = nn::seq()
            .add(nn::linear(vs.root() / "l1", 4, 16, Default::default()))
            .add_fn(|x| x.tanh())
            .add(nn::linear(vs.root() / "l2", 16, 1, Default::default()));
        let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
        let x = tch::Tensor::randn([256, 4], (tch::Kind::Float, device));
        let w = tch::Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.25]).view([4, 1]);
        let y = x.matmul(&w);
        let loss_at = |net: &dyn Module| {
            f64::try_from(net.forward(&x).mse_loss(&y, tch::Reduction::Mean)).unwrap()
        };
        let first = loss_at(&net);
        for _ in 0..200 {
            let loss = net.forward(&x).mse_loss(&y, tch::Reduction::Mean);
            opt.backward_step(&loss);
        }
        let last = loss_at(&net);
        assert!(last < first * 0.05, "loss fell only from {first} to {last}");
    }
}
