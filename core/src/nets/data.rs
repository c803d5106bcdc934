//! Training data of one face part as tensors: per take the normalised values, the emotion
//! condition, the audio features and the KeyNet targets; chunk sampling; chunked inference over a
//! whole take.

use std::ops::Range;

use tch::{Device, Kind, Tensor};

use crate::dataset::Take;

/// Inference runs over windows of `INFER_CHUNK + 2 * INFER_OVERLAP` frames, keeping the centre
/// `INFER_CHUNK` of each.
pub const INFER_CHUNK: usize = 96;
pub const INFER_OVERLAP: usize = 16;
/// At most this many windows per forward pass: a long take's intermediate tensors stay near
/// 20 MB each instead of growing with the take (a 30-minute take made 100 MB ones).
pub const INFER_BATCH: usize = 128;

/// A deterministic generator for chunk sampling and augmentation (SplitMix64).
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize % n.max(1)
    }
}

/// One take of one part, ready for the networks.
pub struct TakeTensors {
    pub name: String,
    pub start_frame: i64,
    pub frames: usize,
    /// `[frames * rate, bands]`, normalised; `None` for takes without audio.
    pub features: Option<Tensor>,
    /// `[frames, channels]`, normalised.
    pub values: Tensor,
    /// `[channels][frames]` raw values, for the metrics.
    pub raw: Vec<Vec<f64>>,
    /// `[channels]` truth key frames (on the take's frame axis).
    pub key_frames: Vec<Vec<f64>>,
    /// `[frames, emotions]`.
    pub cond: Tensor,
    /// `[frames, channels]` soft key labels in [0, 1].
    pub key_soft: Tensor,
    /// `[frames, channels]` 1 at the frame nearest each truth key.
    pub key_mask: Tensor,
    /// `[frames, channels, 2]` truth in/out slopes (normalised units): the key's at key frames,
    /// the curve's central difference elsewhere.
    pub slopes: Tensor,
    /// The C-VAE latent mean per frame `[frames, latent]`, once the C-VAE is trained.
    pub latent: Option<Tensor>,
    /// Per channel, whether the take has it (a cast's member may lack some of the cast's).
    pub has: Vec<bool>,
    /// `[frames, channels]` 1 where the take has the channel, 0 where not: the losses leave out
    /// what is not there. `None` when the take has every channel.
    pub present: Option<Tensor>,
}

impl TakeTensors {
    /// Another handle on the same tensors (for a training thread of its own).
    pub fn shallow_clone(&self) -> Self {
        let opt = |t: &Option<Tensor>| t.as_ref().map(Tensor::shallow_clone);
        TakeTensors {
            name: self.name.clone(),
            start_frame: self.start_frame,
            frames: self.frames,
            features: opt(&self.features),
            values: self.values.shallow_clone(),
            raw: self.raw.clone(),
            key_frames: self.key_frames.clone(),
            cond: self.cond.shallow_clone(),
            key_soft: self.key_soft.shallow_clone(),
            key_mask: self.key_mask.shallow_clone(),
            slopes: self.slopes.shallow_clone(),
            latent: opt(&self.latent),
            has: self.has.clone(),
            present: opt(&self.present),
        }
    }
}

/// What a part's targets are made of, the same for every take: its channels, their training
/// normalisation and the width of the soft key labels.
#[derive(Debug, Clone, Copy)]
pub struct PartTargets<'a> {
    pub channels: &'a [String],
    /// Each channel's training mean: values are normalised to `(v - mean) / std`.
    pub mean: &'a [f64],
    pub std: &'a [f64],
    /// The Gaussian sigma of the soft key labels, in frames (0: 1 at the key's frame alone).
    pub key_sigma: f64,
}

/// Builds the part's tensors for a take, with its condition `cond`. A channel the take lacks
/// reads as its training mean (normalised 0) with no keys, and is marked absent (`present`).
pub fn take_tensors(
    take: &Take,
    features: Option<&Tensor>,
    cond: &[f32],
    part: &PartTargets,
    device: Device,
) -> TakeTensors {
    let PartTargets {
        channels,
        mean,
        std,
        key_sigma: sigma,
    } = *part;
    let n = take.frame_count();
    let c = channels.len();
    let mut values = vec![0f32; n * c];
    let mut raw = Vec::with_capacity(c);
    let mut key_frames = Vec::with_capacity(c);
    let mut soft = vec![0f32; n * c];
    let mut mask = vec![0f32; n * c];
    let mut slopes = vec![0f32; n * c * 2];
    let radius = (3.0 * sigma).ceil() as i64;
    for (ci, name) in channels.iter().enumerate() {
        match take.channel_index(name) {
            Some(i) => {
                for (f, &v) in take.values[i].iter().enumerate() {
                    values[f * c + ci] = ((v - mean[ci]) / std[ci]) as f32;
                }
                // Slope targets everywhere: the curve's central difference; key frames get the
                // key's own slopes below.
                let v = &take.values[i];
                for f in 0..n {
                    let d = match (f, n) {
                        (_, 1) => 0.0,
                        (0, _) => v[1] - v[0],
                        (f, n) if f == n - 1 => v[f] - v[f - 1],
                        (f, _) => (v[f + 1] - v[f - 1]) / 2.0,
                    };
                    let at = f * c + ci;
                    slopes[2 * at] = (d / std[ci]) as f32;
                    slopes[2 * at + 1] = (d / std[ci]) as f32;
                }
                raw.push(take.values[i].clone());
                let keys = &take.keys[i];
                key_frames.push(keys.iter().map(|k| k.frame).collect());
                for k in keys {
                    let r = k.frame - take.start_frame as f64;
                    let centre = r.round() as i64;
                    for t in centre - radius..=centre + radius {
                        if t < 0 || t as usize >= n {
                            continue;
                        }
                        let y = if sigma > 0.0 {
                            (-(t as f64 - r).powi(2) / (2.0 * sigma * sigma)).exp()
                        } else {
                            f64::from(u8::from(t == centre))
                        } as f32;
                        let at = t as usize * c + ci;
                        soft[at] = soft[at].max(y);
                    }
                    if centre >= 0 && (centre as usize) < n {
                        let at = centre as usize * c + ci;
                        mask[at] = 1.0;
                        slopes[2 * at] = (k.in_slope / std[ci]) as f32;
                        slopes[2 * at + 1] = (k.out_slope / std[ci]) as f32;
                    }
                }
            }
            None => {
                raw.push(vec![mean[ci]; n]);
                key_frames.push(Vec::new());
            }
        }
    }
    let has: Vec<bool> = channels
        .iter()
        .map(|name| take.channel_index(name).is_some())
        .collect();
    let nc = [n as i64, c as i64];
    let present = has.contains(&false).then(|| {
        let row: Vec<f32> = has.iter().map(|&h| f32::from(u8::from(h))).collect();
        Tensor::from_slice(&row)
            .view([1, c as i64])
            .expand(nc, false)
            .contiguous()
            .to_device(device)
    });
    let cond_rows: Vec<f32> = (0..n).flat_map(|_| cond.iter().copied()).collect();
    TakeTensors {
        name: take.name.clone(),
        start_frame: take.start_frame,
        frames: n,
        features: features.map(Tensor::shallow_clone),
        values: Tensor::from_slice(&values).view(nc).to_device(device),
        raw,
        key_frames,
        cond: Tensor::from_slice(&cond_rows)
            .view([n as i64, cond.len() as i64])
            .to_device(device),
        key_soft: Tensor::from_slice(&soft).view(nc).to_device(device),
        key_mask: Tensor::from_slice(&mask).view(nc).to_device(device),
        slopes: Tensor::from_slice(&slopes)
            .view([n as i64, c as i64, 2])
            .to_device(device),
        latent: None,
        has,
        present,
    }
}

/// A batch of chunks from the takes with audio.
pub struct Batch {
    /// `[batch, len * rate, bands]`
    pub features: Tensor,
    pub values: Tensor,
    pub cond: Tensor,
    pub key_soft: Tensor,
    pub key_mask: Tensor,
    pub slopes: Tensor,
    pub latent: Option<Tensor>,
    /// 1 where the chunk's take has the channel; `None` when every sampled take has all.
    pub present: Option<Tensor>,
}

/// `batch` random chunks of `len` frames (takes weighted by their length; every take must have
/// features and at least `len` frames).
pub fn sample_batch(
    takes: &[&TakeTensors],
    rng: &mut Rng,
    batch: usize,
    len: usize,
    rate: usize,
) -> Batch {
    let weights: Vec<usize> = takes.iter().map(|t| t.frames + 1 - len).collect();
    let total: usize = weights.iter().sum();
    let mut parts: Vec<(&TakeTensors, i64)> = Vec::with_capacity(batch);
    for _ in 0..batch {
        let mut pick = rng.below(total);
        let mut which = 0;
        while pick >= weights[which] {
            pick -= weights[which];
            which += 1;
        }
        parts.push((takes[which], pick as i64));
    }
    let l = len as i64;
    let stack = |f: &dyn Fn(&TakeTensors) -> &Tensor, scale: i64| {
        Tensor::stack(
            &parts
                .iter()
                .map(|(t, s)| f(t).narrow(0, s * scale, l * scale))
                .collect::<Vec<_>>(),
            0,
        )
    };
    Batch {
        features: Tensor::stack(
            &parts
                .iter()
                .map(|(t, s)| {
                    t.features
                        .as_ref()
                        .expect("sampled takes have features")
                        .narrow(0, s * rate as i64, l * rate as i64)
                })
                .collect::<Vec<_>>(),
            0,
        ),
        values: stack(&|t| &t.values, 1),
        cond: stack(&|t| &t.cond, 1),
        key_soft: stack(&|t| &t.key_soft, 1),
        key_mask: stack(&|t| &t.key_mask, 1),
        slopes: stack(&|t| &t.slopes, 1),
        latent: parts
            .iter()
            .all(|(t, _)| t.latent.is_some())
            .then(|| stack(&|t| t.latent.as_ref().expect("checked"), 1)),
        present: parts.iter().any(|(t, _)| t.present.is_some()).then(|| {
            Tensor::stack(
                &parts
                    .iter()
                    .map(|(t, s)| match &t.present {
                        Some(p) => p.narrow(0, *s, l),
                        None => t.values.narrow(0, *s, l).ones_like(),
                    })
                    .collect::<Vec<_>>(),
                0,
            )
        }),
    }
}

/// Runs `f` over aligned inputs of a whole take, each `(tensor [frames * steps, d], steps per
/// frame)`, in overlapping windows of `chunk + 2 * overlap` frames batched together, keeping each
/// window's centre: a long take costs a few batched passes instead of one long sequential GRU
/// walk, and every frame sees context like in training. `f` gets the same window of each input,
/// `[b, len * steps, d]`, and the span of window frames that this batch keeps (every window's
/// kept frames lie inside it), and returns `[b, len, d']`, whose frames outside the span are
/// never read. Returns `[frames, d']`.
pub fn chunked_inputs(
    inputs: &[(&Tensor, usize)],
    frames: usize,
    chunk: usize,
    overlap: usize,
    f: &WindowFn,
) -> Tensor {
    chunked_inputs_in(inputs, frames, chunk, overlap, INFER_BATCH, f)
}

/// What [`chunked_inputs`] runs on each batch of windows: the windows of each input, and the
/// span of window frames the batch keeps.
pub type WindowFn<'a> = dyn Fn(&[Tensor], Range<usize>) -> Tensor + 'a;

/// [`chunked_inputs`], calling `f` on at most `batch` windows at a time.
pub fn chunked_inputs_in(
    inputs: &[(&Tensor, usize)],
    frames: usize,
    chunk: usize,
    overlap: usize,
    batch: usize,
    f: &WindowFn,
) -> Tensor {
    let window = chunk + 2 * overlap;
    if frames <= window {
        let whole: Vec<Tensor> = inputs.iter().map(|(t, _)| t.unsqueeze(0)).collect();
        return f(&whole, 0..frames).squeeze_dim(0);
    }
    let mut starts = Vec::new();
    let mut pieces = Vec::new();
    let mut s = 0;
    while s < frames {
        let w0 = s.saturating_sub(overlap).min(frames - window);
        let keep = chunk.min(frames - s);
        starts.push(w0);
        pieces.push((s - w0, keep));
        s += chunk;
    }
    let mut parts = Vec::with_capacity(starts.len());
    for (starts, pieces) in starts.chunks(batch.max(1)).zip(pieces.chunks(batch.max(1))) {
        let windows: Vec<Tensor> = inputs
            .iter()
            .map(|&(t, steps)| {
                let r = steps as i64;
                Tensor::stack(
                    &starts
                        .iter()
                        .map(|&w0| t.narrow(0, w0 as i64 * r, window as i64 * r))
                        .collect::<Vec<_>>(),
                    0,
                )
            })
            .collect();
        let lo = pieces.iter().map(|&(off, _)| off).min().unwrap_or(0);
        let hi = pieces
            .iter()
            .map(|&(off, keep)| off + keep)
            .max()
            .unwrap_or(window);
        let y = f(&windows, lo..hi);
        parts.extend(
            pieces
                .iter()
                .enumerate()
                .map(|(i, &(off, keep))| y.get(i as i64).narrow(0, off as i64, keep as i64)),
        );
    }
    Tensor::cat(&parts, 0)
}

/// `[frames, channels]` tensor -> `[channels][frames]` f64.
pub fn columns(t: &Tensor) -> Vec<Vec<f64>> {
    let t = t.to_kind(Kind::Double).to_device(Device::Cpu).contiguous();
    let size = t.size();
    let (n, c) = (size[0] as usize, size.get(1).copied().unwrap_or(1) as usize);
    let flat = Vec::<f64>::try_from(t.flatten(0, -1)).unwrap_or_default();
    (0..c)
        .map(|ci| (0..n).map(|f| flat[f * c + ci]).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunked_equals_one_pass_for_a_pointwise_function() {
        let frames = 50;
        let x = Tensor::arange((frames * 2 * 3) as i64, (Kind::Float, Device::Cpu))
            .view([(frames * 2) as i64, 3]);
        // A per-frame function: mean over each frame's two sub-steps.
        let f = |b: &Tensor| {
            let s = b.size();
            b.view([s[0], s[1] / 2, 2, 3])
                .mean_dim(2, false, Kind::Float)
        };
        let whole = f(&x.unsqueeze(0)).squeeze_dim(0);
        let pieces = chunked_inputs(&[(&x, 2)], frames, 8, 3, &|b, _| f(&b[0]));
        assert_eq!(pieces.size(), whole.size());
        assert!(pieces.allclose(&whole, 1e-6, 1e-6, false));
        // Windows taken a few at a time give the same frames as all at once.
        for batch in [1, 2, 5] {
            let batched = chunked_inputs_in(&[(&x, 2)], frames, 8, 3, batch, &|b, _| f(&b[0]));
            assert!(batched.allclose(&whole, 1e-6, 1e-6, false), "batch {batch}");
            // Frames outside the span a batch keeps are never read: NaN there changes nothing.
            let spanned = chunked_inputs_in(&[(&x, 2)], frames, 8, 3, batch, &|b, kept| {
                let y = f(&b[0]);
                let len = y.size()[1];
                let inside = Tensor::arange(len, (Kind::Int64, Device::Cpu))
                    .ge(kept.start as i64)
                    .logical_and(
                        &Tensor::arange(len, (Kind::Int64, Device::Cpu)).lt(kept.end as i64),
                    )
                    .view([1, len, 1]);
                y.where_self(&inside, &y.full_like(f64::NAN))
            });
            assert!(
                spanned.allclose(&whole, 1e-6, 1e-6, false),
                "batch {batch}: a NaN was kept"
            );
        }
        // With one window a batch, a window inside the take keeps only its centre.
        let spans = std::cell::RefCell::new(Vec::new());
        let _ = chunked_inputs_in(&[(&x, 2)], frames, 8, 3, 1, &|b, kept| {
            spans.borrow_mut().push(kept);
            f(&b[0])
        });
        let spans = spans.into_inner();
        assert_eq!(
            spans[0],
            0..8,
            "the first window starts at the take's start"
        );
        assert_eq!(spans[1], 3..11);
        assert_eq!(spans.len(), frames.div_ceil(8));
    }
}
