//! Log-mel features against references computed independently: librosa's table for a fixture
//! (see fixtures/audio/make_mel_reference.py) and closed-form values for pure tones.

use std::f64::consts::{PI, TAU};
use std::path::PathBuf;

use audio2rig_core::audio::{MelConfig, MelExtractor, frame_windows, load_wav};

fn extractor() -> MelExtractor {
    MelExtractor::new(&MelConfig::default()).unwrap()
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/audio")
        .join(name)
}

#[test]
fn matches_librosa_reference() {
    let text = std::fs::read_to_string(fixture("mel_reference.json")).unwrap();
    let table: serde_json::Value = serde_json::from_str(&text).unwrap();
    let want: Vec<Vec<f64>> = serde_json::from_value(table["log_mel"].clone()).unwrap();
    let audio = load_wav(&fixture("mel_reference.wav")).unwrap();
    let mel = extractor().compute(&audio.samples);
    assert_eq!((mel.frames, mel.bands), (want.len(), 80));
    assert_eq!(mel.frames, 1 + 4800 / 160);
    let mut worst = 0.0f64;
    for (t, row) in want.iter().enumerate() {
        for (b, &w) in row.iter().enumerate() {
            let got = f64::from(mel.frame(t)[b]);
            // 1e-3 in the log domain is 0.1 % in power: a filterbank off by a bin, a wrong
            // normalisation or window misses by far more.
            assert!(
                (got - w).abs() < 1e-3,
                "frame {t} band {b}: {got} vs librosa {w}"
            );
            worst = worst.max((got - w).abs());
        }
    }
    // The fixture ends in digital silence: those frames are exactly the floor.
    let last = mel.frame(mel.frames - 1);
    assert!(last.iter().all(|&v| v == mel.floor));
    assert!((f64::from(mel.floor) - 1e-10f64.ln()).abs() < 1e-5);
    eprintln!("worst log-mel difference from librosa: {worst:.2e}");
}

// ---- closed-form pure tones -------------------------------------------------------------------

type C = (f64, f64);
fn cmul(a: C, b: C) -> C {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}
fn cadd(a: C, b: C) -> C {
    (a.0 + b.0, a.1 + b.1)
}
fn cscale(a: C, s: f64) -> C {
    (a.0 * s, a.1 * s)
}
fn cis(x: f64) -> C {
    (x.cos(), x.sin())
}

/// DTFT of an N-point rectangle, sum_{n<N} e^{-i w n}, in closed form (Dirichlet kernel).
fn dirichlet(w: f64, n: f64) -> C {
    let half = (w / 2.0).sin();
    let mag = if half.abs() < 1e-12 {
        n * ((w / 2.0 / PI).round() * PI * (n - 1.0)).cos()
    } else {
        (n * w / 2.0).sin() / half
    };
    cscale(cis(-w * (n - 1.0) / 2.0), mag)
}

/// DTFT of the N-point periodic Hann, `0.5 - 0.25 e^{i 2pi n/N} - 0.25 e^{-i 2pi n/N}`.
fn hann_dtft(w: f64, n: f64) -> C {
    let step = TAU / n;
    cadd(
        cscale(dirichlet(w, n), 0.5),
        cadd(
            cscale(dirichlet(w - step, n), -0.25),
            cscale(dirichlet(w + step, n), -0.25),
        ),
    )
}

/// Slaney mel scale, written out here again from the Auditory Toolbox definition.
fn slaney_mel(hz: f64) -> f64 {
    if hz < 1000.0 {
        3.0 * hz / 200.0
    } else {
        15.0 + 27.0 * (hz / 1000.0).ln() / 6.4f64.ln()
    }
}
fn slaney_hz(mel: f64) -> f64 {
    if mel < 15.0 {
        200.0 * mel / 3.0
    } else {
        1000.0 * 6.4f64.powf((mel - 15.0) / 27.0)
    }
}

/// The 82 corner frequencies of the default bank.
fn corners() -> Vec<f64> {
    let top = slaney_mel(8000.0);
    (0..82).map(|i| slaney_hz(top * i as f64 / 81.0)).collect()
}

/// Expected log-mel of `a sin(2 pi f t + phase)` for a frame whose window starts at sample `s0`:
/// the tone's two spectral lines through the Hann window's closed-form transform, then the
/// area-normalised triangles.
fn expected_tone_frame(a: f64, f: f64, phase: f64, s0: f64) -> Vec<f64> {
    let (sr, nfft, win) = (16_000.0, 512.0, 400.0);
    let w0 = TAU * f / sr;
    let ph = phase + w0 * s0;
    // sin(w0 n + ph) = (e^{i(w0 n+ph)} - e^{-i(w0 n+ph)}) / 2i
    let power: Vec<f64> = (0..257)
        .map(|k| {
            let wk = TAU * k as f64 / nfft;
            let pos = cmul(cis(ph), hann_dtft(wk - w0, win));
            let neg = cmul(cis(-ph), hann_dtft(wk + w0, win));
            let d = cadd(pos, cscale(neg, -1.0)); // times 1/(2i): magnitude / 2
            (a / 2.0).powi(2) * (d.0 * d.0 + d.1 * d.1)
        })
        .collect();
    let c = corners();
    (0..80)
        .map(|m| {
            let e: f64 = (0..257)
                .map(|k| {
                    let fk = k as f64 * sr / nfft;
                    let tri = ((fk - c[m]) / (c[m + 1] - c[m]))
                        .min((c[m + 2] - fk) / (c[m + 2] - c[m + 1]))
                        .max(0.0);
                    tri * 2.0 / (c[m + 2] - c[m]) * power[k]
                })
                .sum();
            e.max(1e-10).ln()
        })
        .collect()
}

#[test]
fn pure_tones_match_closed_form() {
    let mut ex = extractor();
    let c = corners();
    for (f, a) in [(2000.0, 0.5), (440.0, 0.8), (5123.4, 0.1), (7000.0, 0.3)] {
        let x: Vec<f32> = (0..16_000)
            .map(|n| (a * (TAU * f * n as f64 / 16_000.0 + 0.3).sin()) as f32)
            .collect();
        let mel = ex.compute(&x);
        for t in [20usize, 51, 77] {
            let want = expected_tone_frame(a, f, 0.3, (t * 160) as f64 - 200.0);
            let got = mel.frame(t);
            let peak = want.iter().cloned().fold(f64::MIN, f64::max);
            for (b, (&g, &w)) in got.iter().zip(&want).enumerate() {
                // Within 60 dB of the peak band the f32 FFT is accurate to well under 1e-3.
                if w > peak - 13.8 {
                    assert!(
                        (f64::from(g) - w).abs() < 1e-3,
                        "{f} Hz frame {t} band {b}: {g} vs {w}"
                    );
                }
            }
            // The tone's energy peaks in a band whose triangle covers its frequency.
            let best = (0..80).max_by(|&i, &j| got[i].total_cmp(&got[j])).unwrap();
            assert!(
                c[best] < f && f < c[best + 2],
                "{f} Hz peaks in band {best}"
            );
        }
    }
}

#[test]
fn on_bin_tone_has_the_hann_gain() {
    // A sine of amplitude A exactly on bin k: |X_k| = A * sum(w) / 2 = 100 A (sum of the
    // 400-point Hann is 200), the neighbouring bins follow the window's transform. Check the
    // band that holds bin 64 (2 kHz) against that hand-built sum.
    let a = 0.5f64;
    let x: Vec<f32> = (0..8000)
        .map(|n| (a * (TAU * 2000.0 * n as f64 / 16_000.0).cos()) as f32)
        .collect();
    let mel = extractor().compute(&x);
    let want = expected_tone_frame(a, 2000.0, std::f64::consts::FRAC_PI_2, 30.0 * 160.0 - 200.0);
    let peak_bin_power = (100.0 * a).powi(2);
    let pos = cscale(hann_dtft(0.0, 400.0), a / 2.0);
    assert!((pos.0.hypot(pos.1).powi(2) - peak_bin_power).abs() < 1e-9);
    for b in 0..80 {
        if want[b] > want.iter().cloned().fold(f64::MIN, f64::max) - 5.0 {
            assert!((f64::from(mel.frame(30)[b]) - want[b]).abs() < 1e-3);
        }
    }
}

#[test]
fn frames_are_centred_on_hops() {
    // A click at sample 1600 is loudest in the frame centred on it: frame 10.
    let mut x = vec![0.0f32; 4000];
    x[1600] = 1.0;
    let mel = extractor().compute(&x);
    assert_eq!(mel.frames, 26);
    let energy = |t: usize| mel.frame(t).iter().map(|v| v.exp()).sum::<f32>();
    let best = (0..mel.frames)
        .max_by(|&a, &b| energy(a).total_cmp(&energy(b)))
        .unwrap();
    assert_eq!(best, 10);
    // Frames whose window does not reach the click are silent: window is +-200 samples.
    // Frame 8 covers samples 1080..1480, frame 12 covers 1720..2120.
    assert!(mel.frame(8).iter().all(|&v| v == mel.floor));
    assert!(mel.frame(9).iter().any(|&v| v > mel.floor));
    assert!(mel.frame(11).iter().any(|&v| v > mel.floor));
    assert!(mel.frame(12).iter().all(|&v| v == mel.floor));
}

#[test]
fn edges_silence_and_short_clips() {
    let mut ex = extractor();
    let empty = ex.compute(&[]);
    assert_eq!((empty.frames, empty.data.len()), (0, 0));
    let silent = ex.compute(&[0.0; 1000]);
    assert_eq!(silent.frames, 7);
    assert!(silent.data.iter().all(|&v| v == silent.floor));
    let short = ex.compute(&[0.5; 50]);
    assert_eq!(short.frames, 1);
    assert!(short.data.iter().all(|v| v.is_finite()));
    assert!(short.data.iter().any(|&v| v > short.floor));
    // Reused buffers leave no trace between calls.
    let x: Vec<f32> = (0..3000)
        .map(|n| ((n * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    let once = ex.compute(&x);
    ex.compute(&[1.0; 777]);
    assert_eq!(ex.compute(&x), once);
}

#[test]
fn windows_over_real_features() {
    let audio = load_wav(&fixture("mel_reference.wav")).unwrap();
    let mel = extractor().compute(&audio.samples);
    let (fps, n, ctx) = (30.0, 9, 26);
    let w = frame_windows(&mel, fps, n, 0.0, ctx);
    assert_eq!(w.len(), n * 53 * 80);
    // Animation frame 4 is centred at 150 ms: mel frame 15 is the middle row of its window.
    let middle = &w[(4 * 53 + 26) * 80..(4 * 53 + 27) * 80];
    assert_eq!(middle, mel.frame(15));
    // An offset shifts the centre: 0.1 s later is 10 mel frames on.
    let later = frame_windows(&mel, fps, n, 0.1, ctx);
    assert_eq!(
        &later[(4 * 53 + 26) * 80..(4 * 53 + 27) * 80],
        mel.frame(25)
    );
}
