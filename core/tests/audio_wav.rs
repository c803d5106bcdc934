//! WAV decoding and resampling: every supported format, the resampler's passband, stopband and
//! alignment, and every kind of bad input.

use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

use audio2rig_core::Error;
use audio2rig_core::audio::{Audio, decode_wav_bytes, load_wav};

/// Writes a WAV with hound; `signal(frame, channel)` in [-1, 1].
fn write_wav(
    path: &Path,
    rate: u32,
    channels: u16,
    bits: u16,
    float: bool,
    frames: usize,
    signal: impl Fn(usize, usize) -> f64,
) {
    let spec = hound::WavSpec {
        channels,
        sample_rate: rate,
        bits_per_sample: bits,
        sample_format: if float {
            hound::SampleFormat::Float
        } else {
            hound::SampleFormat::Int
        },
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    let full = ((1i64 << (bits - 1)) - 1) as f64;
    for f in 0..frames {
        for c in 0..channels as usize {
            let x = signal(f, c);
            if float {
                w.write_sample(x as f32).unwrap();
            } else {
                w.write_sample((x * full).round() as i32).unwrap();
            }
        }
    }
    w.finalize().unwrap();
}

fn sine(freq: f64, rate: u32, amp: f64) -> impl Fn(usize) -> f64 {
    move |n| amp * (TAU * freq * n as f64 / f64::from(rate)).sin()
}

/// Amplitude of the component at `freq` over `x[from..to]` (least-squares sin/cos projection).
fn amplitude_at(x: &[f32], rate: f64, freq: f64, from: usize, to: usize) -> f64 {
    let (mut s, mut c) = (0.0, 0.0);
    for (n, &v) in x.iter().enumerate().take(to).skip(from) {
        let ph = TAU * freq * n as f64 / rate;
        s += f64::from(v) * ph.sin();
        c += f64::from(v) * ph.cos();
    }
    2.0 * (s * s + c * c).sqrt() / (to - from) as f64
}

fn rms(x: &[f32]) -> f64 {
    (x.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

/// (bits, float, amplitude tolerance): 8-bit carries ~0.4 % quantisation noise.
const FORMATS: [(u16, bool, f64); 5] = [
    (8, false, 0.01),
    (16, false, 1e-3),
    (24, false, 1e-3),
    (32, false, 1e-3),
    (32, true, 1e-3),
];

#[test]
fn every_format_48k_stereo_1khz_becomes_16k_mono_1khz() {
    let dir = tempfile::tempdir().unwrap();
    let frames = 48_000; // 1 s
    for (bits, float, tol) in FORMATS {
        let path = dir.path().join(format!("tone_{bits}_{float}.wav"));
        let tone = sine(1000.0, 48_000, 1.0);
        // Different levels per channel, so the test sees an average, not one channel.
        write_wav(&path, 48_000, 2, bits, float, frames, |n, c| {
            tone(n) * if c == 0 { 0.6 } else { 0.2 }
        });
        let a = load_wav(&path).unwrap();
        assert_eq!(
            (a.sample_rate, a.source_rate, a.source_channels),
            (16_000, 48_000, 2)
        );
        assert_eq!(a.samples.len(), 16_000, "{bits}-bit float={float}");
        assert!((a.duration_seconds() - 1.0).abs() < 1e-9);
        let amp = amplitude_at(&a.samples, 16_000.0, 1000.0, 500, 15_500);
        assert!(
            (amp - 0.4).abs() < 0.4 * tol + 2e-4,
            "{bits}-bit {float}: amplitude {amp}"
        );
        // All of the signal is the 1 kHz tone (RMS of a sine = amplitude / sqrt 2).
        let r = rms(&a.samples[500..15_500]);
        assert!((r - amp / 2f64.sqrt()).abs() < 0.4 * tol + 1e-3, "rms {r}");
    }
}

#[test]
fn every_format_at_16k_mono_decodes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    for (bits, float, _) in FORMATS {
        let path = dir.path().join(format!("ramp_{bits}_{float}.wav"));
        let steps = [-1.0, -0.5, -0.25, 0.0, 0.125, 0.5, 0.75];
        write_wav(&path, 16_000, 1, bits, float, steps.len(), |n, _| steps[n]);
        let a = load_wav(&path).unwrap();
        let full = ((1i64 << (bits - 1)) - 1) as f64;
        for (&got, &want) in a.samples.iter().zip(&steps) {
            let want = if float {
                want
            } else {
                // What the writer stored, read back over the full range 2^(bits-1).
                (want * full).round() / (full + 1.0)
            };
            assert!(
                (f64::from(got) - want).abs() < 1e-7,
                "{bits}-bit: {got} vs {want}"
            );
        }
    }
}

#[test]
fn many_channels_are_averaged() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("six.wav");
    write_wav(&path, 16_000, 6, 16, false, 100, |_, c| 0.1 * c as f64);
    let a = load_wav(&path).unwrap();
    assert_eq!(a.source_channels, 6);
    assert!(a.samples.iter().all(|&s| (s - 0.25).abs() < 1e-4));
}

#[test]
fn high_passband_tone_survives_44k1() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hi.wav");
    let tone = sine(7500.0, 44_100, 0.5);
    write_wav(&path, 44_100, 1, 16, false, 44_100, |n, _| tone(n));
    let a = load_wav(&path).unwrap();
    assert_eq!(a.samples.len(), 16_000);
    let amp = amplitude_at(&a.samples, 16_000.0, 7500.0, 500, 15_500);
    assert!(
        (amp - 0.5).abs() < 0.01,
        "7.5 kHz came out at amplitude {amp}"
    );
}

#[test]
fn tone_above_new_nyquist_is_removed_not_aliased() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("alias.wav");
    let tone = sine(10_000.0, 48_000, 0.5);
    write_wav(&path, 48_000, 1, 16, false, 48_000, |n, _| tone(n));
    let a = load_wav(&path).unwrap();
    // Naive decimation would fold 10 kHz onto 6 kHz at full amplitude.
    let aliased = amplitude_at(&a.samples, 16_000.0, 6000.0, 500, 15_500);
    let left = rms(&a.samples[500..15_500]);
    assert!(aliased < 1e-4, "6 kHz alias at amplitude {aliased}");
    assert!(left < 1e-4, "residual rms {left}");
}

#[test]
fn upsampling_and_odd_rates_keep_tone_and_length() {
    let dir = tempfile::tempdir().unwrap();
    for rate in [8_000u32, 11_025, 22_050, 44_101, 96_000] {
        let path = dir.path().join(format!("r{rate}.wav"));
        let tone = sine(440.0, rate, 0.5);
        write_wav(&path, rate, 1, 16, false, rate as usize / 2, |n, _| tone(n));
        let a = load_wav(&path).unwrap();
        let want = (rate as usize / 2 * 16_000).div_ceil(rate as usize);
        assert_eq!(a.samples.len(), want, "{rate} Hz");
        let amp = amplitude_at(&a.samples, 16_000.0, 440.0, 800, want - 800);
        assert!((amp - 0.5).abs() < 2e-3, "{rate} Hz: amplitude {amp}");
    }
}

#[test]
fn resampling_keeps_events_in_place() {
    // Lip sync depends on it: the filter delay must be trimmed.
    let dir = tempfile::tempdir().unwrap();
    for rate in [48_000u32, 44_100, 8_000] {
        let path = dir.path().join(format!("click{rate}.wav"));
        let at = rate as usize / 2; // 0.5 s
        write_wav(&path, rate, 1, 16, false, rate as usize, |n, _| {
            if n == at { 0.9 } else { 0.0 }
        });
        let a = load_wav(&path).unwrap();
        let peak = a
            .samples
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
            .unwrap()
            .0;
        assert!(
            peak.abs_diff(8000) <= 1,
            "{rate} Hz: click at {peak}, want 8000"
        );
    }
}

#[test]
fn decodes_the_committed_fixture() {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/audio/mel_reference.wav");
    let a: Audio = load_wav(&path).unwrap();
    assert_eq!(
        (a.source_rate, a.source_channels, a.samples.len()),
        (16_000, 1, 4800)
    );
}

// ---- bad input --------------------------------------------------------------------------------

/// The fields of a 16-byte fmt chunk, every one under the test's control.
#[derive(Debug, Clone, Copy)]
struct Fmt {
    tag: u16,
    channels: u16,
    rate: u32,
    byte_rate: u32,
    block_align: u16,
    bits: u16,
}

/// A canonical 44-byte-header WAV with that fmt chunk, whose data chunk declares `declared` bytes
/// and holds `data`.
fn raw_wav(fmt: Fmt, declared: u32, data: &[u8]) -> Vec<u8> {
    let mut v = Vec::new();
    v.extend_from_slice(b"RIFF");
    v.extend_from_slice(&(36 + data.len() as u32).to_le_bytes());
    v.extend_from_slice(b"WAVEfmt ");
    v.extend_from_slice(&16u32.to_le_bytes());
    v.extend_from_slice(&fmt.tag.to_le_bytes());
    v.extend_from_slice(&fmt.channels.to_le_bytes());
    v.extend_from_slice(&fmt.rate.to_le_bytes());
    v.extend_from_slice(&fmt.byte_rate.to_le_bytes());
    v.extend_from_slice(&fmt.block_align.to_le_bytes());
    v.extend_from_slice(&fmt.bits.to_le_bytes());
    v.extend_from_slice(b"data");
    v.extend_from_slice(&declared.to_le_bytes());
    v.extend_from_slice(data);
    v
}

fn pcm16(rate: u32, channels: u16, data: &[u8]) -> Vec<u8> {
    let align = 2 * channels;
    let fmt = Fmt {
        tag: 1,
        channels,
        rate,
        byte_rate: rate * u32::from(align),
        block_align: align,
        bits: 16,
    };
    raw_wav(fmt, data.len() as u32, data)
}

/// Decodes `bytes` as `name`, expects an Error::Wav naming it whose reason contains `want`.
fn expect_wav_error(bytes: &[u8], name: &str, want: &str) {
    let err = decode_wav_bytes(bytes, Path::new(name)).expect_err(name);
    let msg = err.to_string();
    assert!(
        matches!(err, Error::Wav { .. }),
        "{name}: not Error::Wav: {msg}"
    );
    assert!(
        msg.contains(name),
        "{name}: message does not name the file: {msg}"
    );
    assert!(msg.contains(want), "{name}: expected {want:?} in: {msg}");
}

#[test]
fn empty_file() {
    expect_wav_error(&[], "empty.wav", "empty file (0 bytes)");
    // And through the file path.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty_on_disk.wav");
    std::fs::write(&path, b"").unwrap();
    let msg = load_wav(&path).unwrap_err().to_string();
    assert!(
        msg.contains("empty_on_disk.wav") && msg.contains("empty file"),
        "{msg}"
    );
}

#[test]
fn zero_length_audio() {
    expect_wav_error(&pcm16(16_000, 1, &[]), "silent.wav", "zero-length");
    // hound's own zero-sample file, with its WAVEFORMATEX header.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hound_empty.wav");
    write_wav(&path, 48_000, 2, 24, false, 0, |_, _| 0.0);
    let msg = load_wav(&path).unwrap_err().to_string();
    assert!(
        msg.contains("hound_empty.wav") && msg.contains("zero-length"),
        "{msg}"
    );
}

#[test]
fn truncated_data() {
    let data = vec![0u8; 2000];
    let mut bytes = pcm16(16_000, 1, &data);
    bytes.truncate(44 + 1234);
    expect_wav_error(
        &bytes,
        "cut.wav",
        "truncated: header declares 2000 bytes of samples, file has 1234",
    );
    // A streaming writer's "unknown length" placeholder is a truncation too.
    let bytes = raw_wav(
        Fmt {
            tag: 1,
            channels: 1,
            rate: 8_000,
            byte_rate: 8_000,
            block_align: 1,
            bits: 8,
        },
        u32::MAX,
        &[128; 100],
    );
    expect_wav_error(&bytes, "stream.wav", "truncated");
}

#[test]
fn truncated_inside_header() {
    let bytes = pcm16(16_000, 1, &[0; 20]);
    expect_wav_error(&bytes[..30], "short_fmt.wav", "truncated");
    expect_wav_error(&bytes[..6], "tiny.wav", "truncated");
    expect_wav_error(&bytes[..40], "no_data_len.wav", "truncated");
}

#[test]
fn not_a_wav() {
    expect_wav_error(b"ID3\x04\x00\x00 an mp3, say", "song.mp3", "not a WAV file");
    // The file's bytes are never quoted (an error file must not leak what a link points at).
    let msg = decode_wav_bytes(b"SECRET-PASSWORD", Path::new("x.wav"))
        .unwrap_err()
        .to_string();
    assert!(!msg.contains("SECR"), "{msg}");
    expect_wav_error(b"hello", "notes.txt", "not a WAV file");
    let mut avi = pcm16(16_000, 1, &[0; 8]);
    avi[8..12].copy_from_slice(b"AVI ");
    expect_wav_error(&avi, "movie.wav", "not a WAV file");
    let mut rifx = pcm16(16_000, 1, &[0; 8]);
    rifx[..4].copy_from_slice(b"RIFX");
    expect_wav_error(&rifx, "big_endian.wav", "RIFX");
}

#[test]
fn weird_headers() {
    // 0 channels.
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 0,
                rate: 16_000,
                byte_rate: 32_000,
                block_align: 2,
                bits: 16,
            },
            4,
            &[0; 4],
        ),
        "ch0.wav",
        "zero channels",
    );
    // 0 Hz with a consistent byte rate gets past hound; it must still be refused.
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 1,
                rate: 0,
                byte_rate: 0,
                block_align: 2,
                bits: 16,
            },
            4,
            &[0; 4],
        ),
        "rate0.wav",
        "0 Hz",
    );
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 1,
                rate: 0,
                byte_rate: 32_000,
                block_align: 2,
                bits: 16,
            },
            4,
            &[0; 4],
        ),
        "rate0b.wav",
        "malformed",
    );
    expect_wav_error(
        &pcm16(100, 1, &[0; 4]),
        "rate100.wav",
        "unsupported sample rate",
    );
    expect_wav_error(
        &pcm16(4_000_000, 1, &[0; 4]),
        "rate4M.wav",
        "unsupported sample rate",
    );
    // A-law (tag 6) and ADPCM (tag 2) are not read.
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 6,
                channels: 1,
                rate: 8_000,
                byte_rate: 8_000,
                block_align: 1,
                bits: 8,
            },
            4,
            &[0; 4],
        ),
        "alaw.wav",
        "unsupported",
    );
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 2,
                channels: 1,
                rate: 8_000,
                byte_rate: 16_000,
                block_align: 2,
                bits: 16,
            },
            4,
            &[0; 4],
        ),
        "adpcm.wav",
        "unsupported",
    );
    // 64-bit float.
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 3,
                channels: 1,
                rate: 8_000,
                byte_rate: 64_000,
                block_align: 8,
                bits: 64,
            },
            8,
            &[0; 8],
        ),
        "f64.wav",
        "float",
    );
    // 12 bits, 0 bits, block align smaller than the sample.
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 1,
                rate: 8_000,
                byte_rate: 16_000,
                block_align: 2,
                bits: 12,
            },
            4,
            &[0; 4],
        ),
        "b12.wav",
        "malformed",
    );
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 1,
                rate: 8_000,
                byte_rate: 16_000,
                block_align: 2,
                bits: 0,
            },
            4,
            &[0; 4],
        ),
        "b0.wav",
        "malformed",
    );
    expect_wav_error(
        &raw_wav(
            Fmt {
                tag: 1,
                channels: 2,
                rate: 8_000,
                byte_rate: 8_000,
                block_align: 1,
                bits: 16,
            },
            4,
            &[0; 4],
        ),
        "align.wav",
        "malformed",
    );
    // Data not a whole number of frames.
    expect_wav_error(&pcm16(16_000, 2, &[0; 6]), "odd.wav", "malformed");
}

#[test]
fn non_finite_float_samples() {
    let mut data = Vec::new();
    for v in [0.0f32, 0.5, f32::NAN, 0.1] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let bytes = raw_wav(
        Fmt {
            tag: 3,
            channels: 1,
            rate: 16_000,
            byte_rate: 64_000,
            block_align: 4,
            bits: 32,
        },
        data.len() as u32,
        &data,
    );
    expect_wav_error(&bytes, "nan.wav", "not finite");
}

#[test]
fn missing_file_is_io_error_naming_it() {
    let err = load_wav(Path::new("/nonexistent/take_07.wav")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }));
    assert!(err.to_string().contains("take_07.wav"));
}

#[test]
fn no_prefix_or_corruption_panics() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.wav");
    let tone = sine(300.0, 22_050, 0.5);
    write_wav(&path, 22_050, 2, 24, false, 300, |n, _| tone(n));
    let good = std::fs::read(&path).unwrap();
    assert!(decode_wav_bytes(&good, &path).is_ok());
    // Every strict prefix is an error (the data chunk is last), never a panic.
    for len in 0..good.len() {
        let r = decode_wav_bytes(&good[..len], Path::new("prefix.wav"));
        assert!(r.is_err(), "prefix of {len} bytes decoded");
    }
    // Random byte corruption in and just after the header: any outcome but a panic.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for _ in 0..20_000 {
        let mut bad = good.clone();
        for _ in 0..3 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let at = (state % 80) as usize;
            bad[at] = (state >> 32) as u8;
        }
        if let Ok(a) = decode_wav_bytes(&bad, Path::new("fuzz.wav")) {
            assert!(a.samples.iter().all(|s| s.is_finite()));
        }
    }
}

/// Audio longer than a limit is refused from its header, before anything is decoded: 2 s of
/// 1 kHz audio (resampling to 16 kHz would multiply its samples by 16) against a 1 s limit.
#[test]
fn a_duration_limit_is_checked_from_the_header() {
    let bytes = pcm16(1_000, 1, &[0u8; 4_000]);
    let name = Path::new("long.wav");
    assert_eq!(
        decode_wav_bytes(&bytes, name).unwrap().samples.len(),
        32_000
    );
    let msg = audio2rig_core::audio::decode_wav_bytes_within(&bytes, name, 1.0)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("long.wav") && msg.contains("2 s of audio, longer than the 1 s allowed"),
        "{msg}"
    );
}
