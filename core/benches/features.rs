//! Audio front-end throughput on one long take: WAV decode, resampling, log-mel (on threads,
//! and on one for the ratio), the networks' sub-frame log-mel and the per-frame windows, in audio
//! seconds per second of compute ("x real time").
//!
//! `cargo bench -p audio2rig-core --bench features`. Needs ../shared/data (skipped without it).

use std::hint::black_box;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use audio2rig_core::audio::{MelConfig, MelExtractor, decode_wav_bytes, frame_windows, resample};
use audio2rig_core::nets::features::subframe_mel;

const RUNS: usize = 7;

/// Median wall time of `RUNS` calls (after one warm-up).
fn time<T>(mut f: impl FnMut() -> T) -> Duration {
    black_box(f());
    let mut times: Vec<Duration> = (0..RUNS)
        .map(|_| {
            let t = Instant::now();
            black_box(f());
            t.elapsed()
        })
        .collect();
    times.sort();
    times[RUNS / 2]
}

fn report(what: &str, audio_seconds: f64, t: Duration) {
    println!(
        "{what:<50} {:>8.2} ms {:>9.0}x real time",
        t.as_secs_f64() * 1e3,
        audio_seconds / t.as_secs_f64()
    );
}

fn main() {
    let take = "1114_2_04";
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/facegood")
        .join(format!("{take}.wav"));
    if !path.exists() {
        println!("features bench skipped: {} not found", path.display());
        return;
    }
    if let Err(e) = run(&path, take) {
        println!("features bench failed: {e}");
    }
}

fn run(path: &Path, take: &str) -> Result<(), Box<dyn std::error::Error>> {
    let bytes = std::fs::read(path)?;
    let audio = decode_wav_bytes(&bytes, path)?;
    let secs = audio.duration_seconds();
    println!(
        "take {take}: {secs:.1} s, {} Hz, {} ch; median of {RUNS} runs (the log-mel on every core unless said)",
        audio.source_rate, audio.source_channels
    );

    // A 48 kHz stereo, 16-bit version of the same take, built in memory.
    let up = resample(&audio.samples, 16_000, 48_000)?;
    let mut wav48 = Cursor::new(Vec::new());
    {
        let spec = hound::WavSpec {
            channels: 2,
            sample_rate: 48_000,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::new(&mut wav48, spec)?;
        for &s in &up {
            let v = (s.clamp(-1.0, 1.0) * 32767.0) as i16;
            w.write_sample(v)?;
            w.write_sample(v / 2)?;
        }
        w.finalize()?;
    }
    let wav48 = wav48.into_inner();
    let name48 = Path::new("in-memory-48k-stereo.wav");

    let mut mel = MelExtractor::new(&MelConfig::default())?;
    let features = mel.compute(&audio.samples);
    let fps = 30.0;
    let n_frames = (secs * fps).floor() as usize;

    let t_decode16 = time(|| decode_wav_bytes(&bytes, path));
    let t_decode48 = time(|| decode_wav_bytes(&wav48, name48));
    let t_resample = time(|| resample(&up, 48_000, 16_000));
    let t_mel = time(|| mel.compute(&audio.samples));
    let t_mel1 = time(|| mel.compute_on(&audio.samples, 1));
    let t_win = time(|| frame_windows(&features, fps, n_frames, 0.0, 26));
    let rate = 4;
    let t_sub = time(|| subframe_mel(&features, fps, n_frames, 0.0, rate, features.floor));

    report("decode 16 kHz mono 16-bit", secs, t_decode16);
    report("decode + resample 48 kHz stereo 16-bit", secs, t_decode48);
    report(
        "  of which resample 48 -> 16 kHz (mono f32)",
        secs,
        t_resample,
    );
    report("log-mel (80 bands, 25 ms / 10 ms)", secs, t_mel);
    report("  the same on one thread", secs, t_mel1);
    report(
        &format!("frame windows ({n_frames} frames x 53 x 80)"),
        secs,
        t_win,
    );
    report(
        &format!("the networks' sub-frame log-mel ({n_frames} frames x {rate} x 80)"),
        secs,
        t_sub,
    );
    report("total 16 kHz: decode + log-mel", secs, t_decode16 + t_mel);
    report(
        "total 48 kHz stereo: decode + resample + log-mel",
        secs,
        t_decode48 + t_mel,
    );
    Ok(())
}
