//! Counters the daemon keeps, rendered in Prometheus' text format at `/metrics`.

use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// A histogram with fixed buckets (seconds).
#[derive(Debug)]
pub struct Histogram {
    bounds: &'static [f64],
    inner: Mutex<HistogramInner>,
}

#[derive(Debug, Default)]
struct HistogramInner {
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Self {
        Histogram {
            bounds,
            inner: Mutex::new(HistogramInner {
                counts: vec![0; bounds.len()],
                ..Default::default()
            }),
        }
    }

    pub fn observe(&self, d: Duration) {
        let v = d.as_secs_f64();
        let mut h = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        for (i, b) in self.bounds.iter().enumerate() {
            if v <= *b {
                h.counts[i] += 1;
            }
        }
        h.sum += v;
        h.count += 1;
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let h = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        for (b, c) in self.bounds.iter().zip(&h.counts) {
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {c}");
        }
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {}", h.count);
        let _ = writeln!(out, "{name}_sum {}", h.sum);
        let _ = writeln!(out, "{name}_count {}", h.count);
    }
}

const LATENCY: &[f64] = &[
    0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 30.0, 60.0, 300.0,
];
const FAST: &[f64] = &[0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0];

/// Everything counted since the daemon started.
#[derive(Debug)]
pub struct Metrics {
    pub watch_events: AtomicU64,
    pub watch_overflows: AtomicU64,
    pub scans: AtomicU64,
    pub drops_enqueued: AtomicU64,
    pub drops_waiting: AtomicU64,
    pub drop_errors: AtomicU64,
    /// Requests refused by the API's guard (Host, token, content type).
    pub api_refused: AtomicU64,
    pub results_written: AtomicU64,
    pub publishes_recorded: AtomicU64,
    pub shots_ingested: AtomicU64,
    pub shots_invalid: AtomicU64,
    pub trainings: AtomicU64,
    pub models_promoted: AtomicU64,
    pub models_rejected: AtomicU64,
    pub previews: AtomicU64,
    pub preview_errors: AtomicU64,
    /// From a WAV first being seen to its key file written (settle time included).
    pub drop_latency: Histogram,
    /// Inference jobs: the work alone.
    pub infer_seconds: Histogram,
    pub preview_seconds: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            watch_events: AtomicU64::new(0),
            watch_overflows: AtomicU64::new(0),
            scans: AtomicU64::new(0),
            drops_enqueued: AtomicU64::new(0),
            drops_waiting: AtomicU64::new(0),
            drop_errors: AtomicU64::new(0),
            api_refused: AtomicU64::new(0),
            results_written: AtomicU64::new(0),
            publishes_recorded: AtomicU64::new(0),
            shots_ingested: AtomicU64::new(0),
            shots_invalid: AtomicU64::new(0),
            trainings: AtomicU64::new(0),
            models_promoted: AtomicU64::new(0),
            models_rejected: AtomicU64::new(0),
            previews: AtomicU64::new(0),
            preview_errors: AtomicU64::new(0),
            drop_latency: Histogram::new(LATENCY),
            infer_seconds: Histogram::new(FAST),
            preview_seconds: Histogram::new(FAST),
        }
    }
}

pub fn inc(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

impl Metrics {
    /// The counters and histograms, in Prometheus text format.
    pub fn render(&self, out: &mut String) {
        let counters: [(&str, &str, &AtomicU64); 16] = [
            (
                "audio2rig_watch_events_total",
                "File system events received.",
                &self.watch_events,
            ),
            (
                "audio2rig_watch_overflows_total",
                "Times events were lost and a full scan ran instead.",
                &self.watch_overflows,
            ),
            (
                "audio2rig_scans_total",
                "Full scans of the roots (startup, reconciliation, rescans).",
                &self.scans,
            ),
            (
                "audio2rig_drops_enqueued_total",
                "Dropped WAVs that became inference jobs.",
                &self.drops_enqueued,
            ),
            (
                "audio2rig_drops_waiting_total",
                "Dropped WAVs that had to wait for a model.",
                &self.drops_waiting,
            ),
            (
                "audio2rig_drop_errors_total",
                "Error files written for drops.",
                &self.drop_errors,
            ),
            (
                "audio2rig_results_written_total",
                "Key files written.",
                &self.results_written,
            ),
            (
                "audio2rig_api_refused_total",
                "API requests refused for their Host, token or content type.",
                &self.api_refused,
            ),
            (
                "audio2rig_publishes_recorded_total",
                "Publish versions recorded (new or changed).",
                &self.publishes_recorded,
            ),
            (
                "audio2rig_shots_ingested_total",
                "Publish versions that passed validation.",
                &self.shots_ingested,
            ),
            (
                "audio2rig_shots_invalid_total",
                "Publish versions that failed validation.",
                &self.shots_invalid,
            ),
            (
                "audio2rig_trainings_total",
                "Training runs finished.",
                &self.trainings,
            ),
            (
                "audio2rig_models_promoted_total",
                "Candidates the gate made active.",
                &self.models_promoted,
            ),
            (
                "audio2rig_models_rejected_total",
                "Candidates the gate rejected.",
                &self.models_rejected,
            ),
            (
                "audio2rig_previews_total",
                "Preview requests answered.",
                &self.previews,
            ),
            (
                "audio2rig_preview_errors_total",
                "Preview requests refused or failed.",
                &self.preview_errors,
            ),
        ];
        for (name, help, c) in counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
                c.load(Ordering::Relaxed)
            );
        }
        self.drop_latency.render(
            out,
            "audio2rig_drop_latency_seconds",
            "From a dropped WAV first seen to its key file written (settle time included).",
        );
        self.infer_seconds.render(
            out,
            "audio2rig_infer_seconds",
            "Inference jobs: decoding, the model and writing the results.",
        );
        self.preview_seconds
            .render(out, "audio2rig_preview_seconds", "POST /preview answers.");
    }
}
