//! Band-limited sample-rate conversion of a whole mono clip.
//!
//! rubato's synchronous FFT resampler: for a fixed ratio it is both the fastest and the highest
//! quality option rubato offers (overlap-add with a windowed-sinc anti-alias filter applied in the
//! frequency domain), and `process_all` trims the filter delay so output sample `n` sits at time
//! `n / rate_out` exactly like input sample `n * rate_in / rate_out`.

use rubato::audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler, WindowFunction};

use crate::error::{Error, Result};

/// Output FFT block of at least this many samples. The filter's cutoff approaches the output
/// Nyquist as the block grows: 1024 puts it at about 0.99 x Nyquist (7.9 kHz for 16 kHz out),
/// so speech up to ~7.5 kHz passes flat while content above 8 kHz is removed, not aliased.
const MIN_BLOCK_OUT: usize = 1024;

/// Resamples `samples` (mono) from `from` Hz to `to` Hz; output length is
/// `ceil(len * to / from)`. Fails only for a zero rate.
pub fn resample(samples: &[f32], from: u32, to: u32) -> Result<Vec<f32>> {
    let fail =
        |e: &dyn std::fmt::Display| Error::Invalid(format!("resampling {from} Hz to {to} Hz: {e}"));
    if from == 0 || to == 0 {
        return Err(fail(&"sample rates must be positive"));
    }
    if from == to {
        return Ok(samples.to_vec());
    }
    if samples.is_empty() {
        return Ok(Vec::new());
    }
    let (from, to) = (from as usize, to as usize);
    let g = gcd(from, to);
    // With FixedSync::Both the block is a whole number of the smallest blocks that keep the
    // ratio exact (from/g in, to/g out); pick enough of them for the cutoff above.
    let blocks = MIN_BLOCK_OUT.div_ceil(to / g).max(1);
    let chunk_in = blocks * (from / g);
    let mut resampler = Fft::<f32>::new_custom(
        from,
        to,
        chunk_in,
        1,
        1,
        WindowFunction::BlackmanHarris2,
        FixedSync::Both,
    )
    .map_err(|e| fail(&e))?;
    let input = InterleavedSlice::new(samples, 1, samples.len()).map_err(|e| fail(&e))?;
    let out = resampler
        .process_all(&input, samples.len(), None)
        .map_err(|e| fail(&e))?;
    Ok(out.take_data())
}

fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}
