//! Windows of mel frames centred on animation frames: the networks' audio input.

use super::mel::LogMel;

/// `n_frames * (2 * context + 1) * mel.bands` values, row-major `[frame][k][band]`.
///
/// Animation frame `i` covers `[i / fps, (i + 1) / fps)` seconds on the animation axis and is
/// centred at `c = audio_offset_seconds + (i + 0.5) / fps` seconds into the audio. Its window
/// holds the mel frames nearest to `c + k * hop` for `k` in `-context..=context` (mel frame
/// `round(c * mel.frames_per_second) + k`, halves rounded up), so context 26 spans about
/// +-260 ms. Mel frames outside the audio, and every frame when `c` is not finite (`fps <= 0`
/// or NaN), read as `mel.floor` (silence).
pub fn frame_windows(
    mel: &LogMel,
    fps: f64,
    n_frames: usize,
    audio_offset_seconds: f64,
    context: usize,
) -> Vec<f32> {
    let bands = mel.bands;
    let width = 2 * context + 1;
    let mut out = Vec::with_capacity(n_frames * width * bands);
    // Clamp to the data actually present, so a LogMel with a short `data` cannot cause a panic.
    let frames = mel.frames.min(mel.data.len() / bands.max(1)) as i64;
    let silence = |out: &mut Vec<f32>, n: usize| out.resize(out.len() + n * bands, mel.floor);
    for i in 0..n_frames {
        let centre = (audio_offset_seconds + (i as f64 + 0.5) / fps) * mel.frames_per_second;
        if !centre.is_finite() || fps.is_nan() || fps <= 0.0 {
            silence(&mut out, width);
            continue;
        }
        // `as` saturates, and the window is clamped below, so huge offsets are just silence.
        let nearest = (centre + 0.5).floor() as i64;
        let first = nearest.saturating_sub(context as i64);
        let end = nearest.saturating_add(context as i64 + 1);
        let lo = first.clamp(0, frames);
        let hi = end.clamp(0, frames);
        let before = (lo - first).clamp(0, width as i64) as usize;
        let inside = (hi - lo).max(0) as usize;
        silence(&mut out, before);
        // Consecutive mel frames are contiguous in `data`: one copy per animation frame.
        out.extend_from_slice(&mel.data[lo as usize * bands..(lo as usize + inside) * bands]);
        silence(&mut out, width - before - inside);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A LogMel whose band values encode (frame, band).
    fn ramp(frames: usize, bands: usize) -> LogMel {
        let data = (0..frames * bands)
            .map(|x| (x / bands) as f32 * 1000.0 + (x % bands) as f32)
            .collect();
        LogMel {
            frames,
            bands,
            data,
            frames_per_second: 100.0,
            floor: -23.0,
        }
    }

    /// The obvious per-element implementation, to check the block copies against.
    fn naive(mel: &LogMel, fps: f64, n: usize, off: f64, ctx: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for i in 0..n {
            let c = (off + (i as f64 + 0.5) / fps) * mel.frames_per_second;
            for k in -(ctx as i64)..=ctx as i64 {
                let t = (c + 0.5).floor() as i64 + k;
                for b in 0..mel.bands {
                    out.push(if t >= 0 && (t as usize) < mel.frames {
                        mel.data[t as usize * mel.bands + b]
                    } else {
                        mel.floor
                    });
                }
            }
        }
        out
    }

    #[test]
    fn centres_and_padding() {
        let mel = ramp(100, 3);
        // 30 fps: frame 0 centred at 16.67 ms -> mel frame 2; frame 1 at 50 ms -> mel frame 5.
        let w = frame_windows(&mel, 30.0, 2, 0.0, 2);
        assert_eq!(w.len(), 2 * 5 * 3);
        let firsts: Vec<f32> = w.chunks(3).map(|b| b[0]).collect();
        assert_eq!(
            firsts,
            [
                0.0, 1000.0, 2000.0, 3000.0, 4000.0, 3000.0, 4000.0, 5000.0, 6000.0, 7000.0
            ]
        );
        // Context reaching before the start is silence.
        let w = frame_windows(&mel, 30.0, 1, 0.0, 4);
        assert_eq!(&w[..6], &[-23.0; 6]);
        assert_eq!(w[6], 0.0);
    }

    #[test]
    fn matches_naive_everywhere() {
        let mel = ramp(57, 4);
        for &(fps, off) in &[
            (24.0, 0.0),
            (30.0, -0.2),
            (60.0, 0.31),
            (25.0, 0.555),
            (30.0, 10.0),
        ] {
            for ctx in [0, 1, 5, 26] {
                let n = 40;
                assert_eq!(
                    frame_windows(&mel, fps, n, off, ctx),
                    naive(&mel, fps, n, off, ctx)
                );
            }
        }
    }

    #[test]
    fn degenerate_inputs_are_silence() {
        let mel = ramp(10, 2);
        for fps in [0.0, -30.0, f64::NAN, f64::INFINITY] {
            let w = frame_windows(&mel, fps, 3, 0.0, 1);
            assert_eq!(w.len(), 3 * 3 * 2);
            // fps = inf puts every centre at the offset, which is a real time: not silence.
            if fps != f64::INFINITY {
                assert!(w.iter().all(|&v| v == -23.0), "fps {fps}");
            }
        }
        let empty = ramp(0, 2);
        assert!(
            frame_windows(&empty, 30.0, 2, 0.0, 1)
                .iter()
                .all(|&v| v == -23.0)
        );
        assert!(
            frame_windows(&mel, 30.0, 2, 1e300, 1)
                .iter()
                .all(|&v| v == -23.0)
        );
    }
}
