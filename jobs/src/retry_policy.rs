//! How long to wait before retrying a failed job: `min(initial * coefficient^(n-1), max)`, spread
//! by jitter so that jobs failing together (a full disk, a missing share) do not retry in lockstep.

use std::time::Duration;

use rand::Rng;
use serde::{Serialize, Serializer};

/// A job's retry budget and backoff; stored with each job so a restart with another config does
/// not change the rules for jobs already queued.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RetryPolicy {
    max_attempts: u32,
    #[serde(serialize_with = "as_millis")]
    initial_interval: Duration,
    #[serde(serialize_with = "as_millis")]
    max_interval: Duration,
    coefficient: f64,
    jitter: f64,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            max_attempts: 5,
            initial_interval: Duration::from_secs(1),
            max_interval: Duration::from_secs(600),
            coefficient: 2.0,
            jitter: 0.25,
        }
    }
}

impl RetryPolicy {
    pub fn builder() -> RetryPolicyBuilder {
        RetryPolicyBuilder(Self::default())
    }

    /// Attempts in all, the first one included.
    pub fn max_attempts(&self) -> u32 {
        self.max_attempts
    }

    pub fn initial_interval(&self) -> Duration {
        self.initial_interval
    }

    pub fn max_interval(&self) -> Duration {
        self.max_interval
    }

    pub fn coefficient(&self) -> f64 {
        self.coefficient
    }

    /// The fraction by which a delay is spread either way: 0.25 gives 75% to 125% of the delay.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// The delay after failed attempt `attempt` (1-based), before jitter.
    pub fn base_delay(&self, attempt: u32) -> Duration {
        let exponent = i32::try_from(attempt.saturating_sub(1)).unwrap_or(i32::MAX);
        let secs = self.initial_interval.as_secs_f64() * self.coefficient.powi(exponent);
        let max = self.max_interval.as_secs_f64();
        // powi overflows to infinity for large attempts; min() keeps it at the cap.
        Duration::from_secs_f64(if secs.is_finite() { secs.min(max) } else { max })
    }

    /// The delay after failed attempt `attempt`, with jitter.
    pub fn delay(&self, attempt: u32, rng: &mut impl Rng) -> Duration {
        let base = self.base_delay(attempt).as_secs_f64();
        let factor = if self.jitter > 0.0 {
            rng.gen_range(1.0 - self.jitter..=1.0 + self.jitter)
        } else {
            1.0
        };
        Duration::from_secs_f64((base * factor).max(0.0))
    }

    /// Rebuilds a policy from its stored columns, clamping what a hand-edited row could break.
    pub(crate) fn from_parts(
        max_attempts: u32,
        initial_ms: i64,
        max_ms: i64,
        coefficient: f64,
        jitter: f64,
    ) -> Self {
        RetryPolicyBuilder(Self {
            max_attempts,
            initial_interval: Duration::from_millis(u64::try_from(initial_ms).unwrap_or(0)),
            max_interval: Duration::from_millis(u64::try_from(max_ms).unwrap_or(0)),
            coefficient,
            jitter,
        })
        .build()
    }
}

/// Builds a [`RetryPolicy`]; out-of-range values are clamped when built.
#[derive(Debug, Clone, Copy)]
pub struct RetryPolicyBuilder(RetryPolicy);

impl RetryPolicyBuilder {
    pub fn max_attempts(mut self, attempts: u32) -> Self {
        self.0.max_attempts = attempts;
        self
    }

    pub fn initial_interval(mut self, interval: Duration) -> Self {
        self.0.initial_interval = interval;
        self
    }

    pub fn max_interval(mut self, interval: Duration) -> Self {
        self.0.max_interval = interval;
        self
    }

    pub fn coefficient(mut self, coefficient: f64) -> Self {
        self.0.coefficient = coefficient;
        self
    }

    pub fn jitter(mut self, jitter: f64) -> Self {
        self.0.jitter = jitter;
        self
    }

    pub fn build(self) -> RetryPolicy {
        let mut p = self.0;
        p.max_attempts = p.max_attempts.max(1);
        p.coefficient = if p.coefficient.is_finite() {
            p.coefficient.max(1.0)
        } else {
            1.0
        };
        p.jitter = if p.jitter.is_finite() {
            p.jitter.clamp(0.0, 1.0)
        } else {
            0.0
        };
        p.max_interval = p.max_interval.max(p.initial_interval);
        p
    }
}

fn as_millis<S: Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u128(d.as_millis())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_grow_geometrically_up_to_the_cap() {
        let p = RetryPolicy::builder()
            .initial_interval(Duration::from_millis(100))
            .coefficient(3.0)
            .max_interval(Duration::from_secs(1))
            .jitter(0.0)
            .build();
        let ms: Vec<u128> = (1..=5).map(|n| p.base_delay(n).as_millis()).collect();
        assert_eq!(ms, [100, 300, 900, 1000, 1000]);
        assert_eq!(p.base_delay(10_000), Duration::from_secs(1));
    }

    #[test]
    fn jitter_stays_within_its_band() {
        let p = RetryPolicy::builder()
            .initial_interval(Duration::from_secs(1))
            .jitter(0.2)
            .build();
        let mut rng = rand::thread_rng();
        for _ in 0..1000 {
            let d = p.delay(1, &mut rng).as_secs_f64();
            assert!((0.8..=1.2).contains(&d), "{d}");
        }
    }

    #[test]
    fn nonsense_is_clamped() {
        let p = RetryPolicy::builder()
            .max_attempts(0)
            .coefficient(f64::NAN)
            .jitter(7.0)
            .build();
        assert_eq!(p.max_attempts(), 1);
        assert_eq!(p.coefficient(), 1.0);
        assert_eq!(p.jitter(), 1.0);
    }
}
