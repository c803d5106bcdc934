//! The emotion probe: how well the decoder's poses carry the emotion condition.

use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor, nn};

use super::PartContext;
use crate::Result;
use crate::nets::bundle::{EmotionProbe, PartNets};
use crate::nets::data::TakeTensors;

/// The emotion probe, where the takes carry at least two different dominant emotions.
pub(super) fn emotion_probe(
    nets: &PartNets,
    tensors: &[TakeTensors],
    held_out: usize,
    ctx: &PartContext,
) -> Result<Option<EmotionProbe>> {
    let emotions = ctx.character.emotions.len();
    let labels: Vec<Option<usize>> = tensors
        .iter()
        .map(|t| dominant_emotion(t, emotions))
        .collect();
    let mut classes: Vec<usize> = labels.iter().flatten().copied().collect();
    classes.sort_unstable();
    classes.dedup();
    if classes.len() < 2 {
        return Ok(None);
    }
    let k = classes.len() as i64;
    let class_of = |e: usize| classes.iter().position(|&c| c == e).unwrap_or(0) as i64;
    let gather = |train: bool| -> Option<(Tensor, Tensor)> {
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for (i, (t, l)) in tensors.iter().zip(&labels).enumerate() {
            if (i == held_out) == train {
                continue;
            }
            if let Some(e) = l {
                xs.push(t.values.shallow_clone());
                ys.push(Tensor::full(
                    [t.frames as i64],
                    class_of(*e),
                    (Kind::Int64, ctx.device),
                ));
            }
        }
        (!xs.is_empty()).then(|| (Tensor::cat(&xs, 0), Tensor::cat(&ys, 0)))
    };
    let Some((x_train, y_train)) = gather(true) else {
        return Ok(None);
    };
    let c = x_train.size()[1];
    // A softmax classifier on the real (normalised) frames.
    let vs = nn::VarStore::new(ctx.device);
    let lin = nn::linear(vs.root() / "probe", c, k, Default::default());
    let mut opt = nn::Adam::default().build(&vs, 0.05)?;
    for _ in 0..300 {
        let loss = x_train.apply(&lin).cross_entropy_for_logits(&y_train);
        opt.backward_step(&loss);
    }
    let accuracy = |x: &Tensor, y: &Tensor| -> f64 {
        tch::no_grad(|| {
            f64::try_from(
                x.apply(&lin)
                    .argmax(-1, false)
                    .eq_tensor(y)
                    .to_kind(Kind::Float)
                    .mean(Kind::Float),
            )
            .unwrap_or(f64::NAN)
        })
    };
    let real_accuracy = match gather(false) {
        Some((x, y)) => accuracy(&x, &y),
        None => accuracy(&x_train, &y_train),
    };
    // The emotion alone: a cast's member columns at zero (the cast's average).
    let n_cond = ctx.character.condition_len() as i64;
    let onehot = |e: usize, rows: i64| {
        let mut v = vec![0f32; n_cond as usize];
        v[e] = 1.0;
        Tensor::from_slice(&v)
            .to_device(ctx.device)
            .view([1, n_cond])
            .expand([rows, n_cond], false)
    };
    let samples = 1000i64;
    let (mut prior_ok, mut prior_n) = (0.0, 0.0);
    let (mut swap_ok, mut swap_n) = (0.0, 0.0);
    tch::no_grad(|| {
        for (ci, &e) in classes.iter().enumerate() {
            let z = Tensor::randn([samples, nets.cvae.latent], (Kind::Float, ctx.device));
            let x = nets.cvae.decode(&z, &onehot(e, samples));
            let y = Tensor::full([samples], ci as i64, (Kind::Int64, ctx.device));
            prior_ok += accuracy(&x, &y) * samples as f64;
            prior_n += samples as f64;
        }
        // Swapped: every labelled take's frames (subsampled), decoded with each other emotion.
        for (t, l) in tensors.iter().zip(&labels) {
            let Some(own) = l else { continue };
            let idx = Tensor::arange_start_step(0, t.frames as i64, 4, (Kind::Int64, ctx.device));
            let x = t.values.index_select(0, &idx);
            let cond = t.cond.index_select(0, &idx);
            let (mu, _) = nets.cvae.encode(&x, &cond);
            let rows = mu.size()[0];
            for (ci, &e) in classes.iter().enumerate() {
                if e == *own {
                    continue;
                }
                let dec = nets.cvae.decode(&mu, &onehot(e, rows));
                let y = Tensor::full([rows], ci as i64, (Kind::Int64, ctx.device));
                swap_ok += accuracy(&dec, &y) * rows as f64;
                swap_n += rows as f64;
            }
        }
    });
    Ok(Some(EmotionProbe {
        emotions: classes
            .iter()
            .map(|&e| ctx.character.emotions[e].clone())
            .collect(),
        real_accuracy,
        prior_accuracy: prior_ok / prior_n.max(1.0),
        swapped_accuracy: swap_ok / swap_n.max(1.0),
    }))
}

/// A take's dominant emotion (None: neutral / unlabelled); a cast's member columns follow the
/// `emotions` and are not emotions.
fn dominant_emotion(t: &TakeTensors, emotions: usize) -> Option<usize> {
    let c = Vec::<f32>::try_from(t.cond.get(0).to_device(Device::Cpu)).ok()?;
    let (i, &w) = c[..emotions.min(c.len())]
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    (w > 0.0).then_some(i)
}
