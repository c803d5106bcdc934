//! Network speed: per-step costs (micro mode, `NETS_BENCH=micro`).
use std::time::Instant;

use audio2rig_core::nets::audio_net::AudioNet;
use audio2rig_core::nets::config::TrainConfig;
use audio2rig_core::nets::dropout::{self, Dropout};
use audio2rig_core::nets::key_net::KeyNet;
use audio2rig_core::nets::ridge_head::RidgeHead;
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor, nn};

fn micro() {
    let threads: i32 = std::env::var("THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads);
    println!("threads {}", tch::get_num_threads());
    let cfg = TrainConfig::default();
    let vs = nn::VarStore::new(Device::Cpu);
    let net = AudioNet::new(&vs.root(), (80, 32, 25), 0, &cfg.audio);
    let mut opt = nn::Adam::default().build(&vs, 1e-3).unwrap();
    let x = Tensor::randn([16, 96 * 4, 80], (Kind::Float, Device::Cpu));
    // Outside a cast the condition is not read by AudioNet's encoder.
    let cond = Tensor::zeros([16, 96, 1], (Kind::Float, Device::Cpu));
    let drops = dropout::generator(1);
    for (name, train) in [("fwd", false), ("fwd+bwd", true)] {
        for i in 0..4 {
            let t = Instant::now();
            let drop = if train {
                Dropout::On(&drops)
            } else {
                Dropout::Off
            };
            let y = net.forward(&x, &cond, &drop);
            if train {
                opt.backward_step(&y.latent.square().mean(Kind::Float));
            }
            if i > 0 {
                println!("audionet {name}: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    // Parts
    let enc = &net.encoder;
    let t = Instant::now();
    for _ in 0..3 {
        let _ = tch::no_grad(|| enc.forward(&x, None, &Dropout::Off));
    }
    println!(
        "encoder fwd: {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / 3.0
    );
    let gru = nn::gru(
        vs.root() / "g2",
        128,
        128,
        nn::RNNConfig {
            bidirectional: true,
            batch_first: true,
            ..Default::default()
        },
    );
    let h = Tensor::randn([16, 96, 128], (Kind::Float, Device::Cpu));
    use tch::nn::RNN;
    let t = Instant::now();
    for _ in 0..3 {
        let _ = tch::no_grad(|| gru.seq(&h));
    }
    println!("gru fwd: {:.1} ms", t.elapsed().as_secs_f64() * 1e3 / 3.0);
    let h2 = h.set_requires_grad(true);
    let t = Instant::now();
    for _ in 0..3 {
        let (o, _) = gru.seq(&h2);
        o.sum(Kind::Float).backward();
    }
    println!(
        "gru fwd+bwd: {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / 3.0
    );
    let conv = nn::conv1d(
        vs.root() / "c",
        80,
        64,
        5,
        nn::ConvConfig {
            padding: 2,
            ..Default::default()
        },
    );
    let xc = Tensor::randn([16, 80, 384], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let t = Instant::now();
    for _ in 0..3 {
        let o = xc.apply(&conv);
        o.sum(Kind::Float).backward();
    }
    println!(
        "conv0 fwd+bwd: {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / 3.0
    );
    let kvs = nn::VarStore::new(Device::Cpu);
    let k = KeyNet::new(&kvs.root(), 80, 26, 0, &cfg.keys);
    let curve = Tensor::randn(
        [x.size()[0], x.size()[1] / 4, 26],
        (Kind::Float, Device::Cpu),
    );
    // Six emotion weights (KeyNet of a single character does not read them).
    let cond = Tensor::zeros(
        [x.size()[0], x.size()[1] / 4, 6],
        (Kind::Float, Device::Cpu),
    );
    let t = Instant::now();
    for _ in 0..3 {
        let y = k.forward(&x, &curve, &cond, &Dropout::On(&drops));
        y.sum(Kind::Float).backward();
    }
    println!(
        "keynet fwd+bwd: {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / 3.0
    );
    // The ridge head over a 33-minute take at 30 fps (FACEGOOD's mouth: 40 channels), against
    // real time: its share of `infer`'s budget.
    let frames = 33 * 60 * 30;
    let rvs = nn::VarStore::new(Device::Cpu);
    let head = RidgeHead::new(&rvs.root(), 4, 80, 40);
    let features = Tensor::randn([frames as i64 * 4, 80], (Kind::Float, Device::Cpu));
    for i in 0..3 {
        let t = Instant::now();
        let _ = head.predict(&features, frames, 4);
        let secs = t.elapsed().as_secs_f64();
        if i > 0 {
            println!(
                "ridge head, 33 min take: {:.0} ms ({:.0}x real time)",
                secs * 1e3,
                frames as f64 / 30.0 / secs
            );
        }
    }
}

fn main() {
    micro();
}
