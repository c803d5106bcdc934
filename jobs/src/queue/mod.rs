//! The durable queue: enqueue, atomic claims with leases, fenced completion, retries, cancellation.
//!
//! One piece of code for both backends. On SQLite every read-then-write runs in `BEGIN IMMEDIATE`
//! on the single writer connection; on PostgreSQL a claim locks its row with `FOR UPDATE SKIP
//! LOCKED` (concurrent claims pass each other by instead of queueing), other read-then-writes lock
//! theirs with `FOR UPDATE`, and claims that may take a kind with a concurrency limit are
//! serialised by an advisory lock. Either way two claims (in this process or another) can never
//! pick the same job, and a completion can only land while the worker still holds the lease it
//! claimed: the update is fenced on (lease owner, attempt) and must change exactly one row.
//!
//! Idle workers wake when work arrives: in this process through a [`Notify`], across processes on
//! PostgreSQL through `LISTEN`/`NOTIFY` on [`CHANNEL`] (sent in the enqueueing transaction, so a
//! worker never wakes before the job is visible). SQLite has no such signal: other processes find
//! the work at their next poll.

use std::borrow::Borrow;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use sqlx::AnyConnection;
use time::OffsetDateTime;
use tokio::sync::Notify;
use tracing::{debug, warn};

use crate::db::{Backend, Db, Serial, duration_ms, now_ms, to_json};
use crate::error::Result;
use crate::job::{Job, JobId, JobKind, JobState, NewJob};
use crate::retry_policy::RetryPolicy;

impl Borrow<str> for JobKind {
    fn borrow(&self) -> &str {
        self.as_str()
    }
}

/// Queue-wide settings.
#[derive(Debug, Clone)]
pub struct QueueConfig {
    /// How long a claim is good for without a heartbeat. A crashed worker's job is picked up again
    /// this long after its last heartbeat.
    pub lease: Duration,
    /// The most jobs of a kind running at once, across every worker on this database. Kinds not
    /// listed are unlimited (bounded by the workers' slots).
    pub concurrency: HashMap<JobKind, u32>,
    /// The retry policy of jobs enqueued without one.
    pub default_retry: RetryPolicy,
}

impl Default for QueueConfig {
    fn default() -> Self {
        Self {
            lease: Duration::from_secs(30),
            // Training uses every core; two at once would only thrash.
            concurrency: HashMap::from([(JobKind::TRAIN, 1)]),
            default_retry: RetryPolicy::default(),
        }
    }
}

/// The outcome of an enqueue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Enqueued {
    pub id: JobId,
    /// False when a job with the same kind and idempotency key already existed.
    pub created: bool,
}

/// A claimed job. `(owner, attempt)` is the fencing token every later write must match.
#[derive(Debug, Clone)]
pub struct Lease {
    pub job: Job,
    pub owner: String,
    pub attempt: u32,
    pub expires_at: OffsetDateTime,
}

/// What `fail` did with the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailOutcome {
    /// Back to pending, not before `run_after`.
    Retrying { run_after: OffsetDateTime },
    /// Out of attempts (or the error was permanent): kept with its error.
    Dead,
}

/// Which jobs to list.
#[derive(Debug, Clone)]
pub struct JobFilter {
    pub state: Option<JobState>,
    pub kind: Option<JobKind>,
    pub limit: u32,
}

impl Default for JobFilter {
    fn default() -> Self {
        Self {
            state: None,
            kind: None,
            limit: 100,
        }
    }
}

/// The PostgreSQL channel on which new work is announced (the payload is the job's kind).
pub const CHANNEL: &str = "audio2rig_jobs";

/// The job queue. Cheap to clone; clones share the connection and the wake-up signal.
#[derive(Debug, Clone)]
pub struct Queue {
    db: Db,
    config: Arc<QueueConfig>,
    /// Wakes idle workers in this process when work arrives (on PostgreSQL, also when another
    /// process announces work: see [`Queue::listen`]).
    notify: Arc<Notify>,
    /// The LISTEN task, started once by the first worker.
    listening: Arc<std::sync::OnceLock<()>>,
}

macro_rules! job_columns {
    () => {
        "id, kind, payload, priority, state, run_after, attempts, max_attempts, backoff_initial_ms, \
         backoff_max_ms, backoff_coefficient, backoff_jitter, lease_owner, lease_expires_at, \
         last_error, result, idempotency_key, created_at, updated_at, finished_at"
    };
}

/// The fence of every write a lease holder makes: the job is still running under this lease
/// (`$1` the job's id, `$2` the lease owner, `$3` the attempt; see [`update_fenced`]).
macro_rules! lease_fence {
    () => {
        " WHERE id = $1 AND state = 'running' AND lease_owner = $2 AND attempts = $3"
    };
}

/// `UPDATE jobs SET <set>` fenced on the lease: `$1` to `$3` are the fence's, `set`'s values are
/// `$4` on.
macro_rules! fenced_update {
    ($set:literal) => {
        concat!("UPDATE jobs SET ", $set, lease_fence!())
    };
}

mod admin;
mod lease;
mod rows;

impl Queue {
    pub fn new(db: Db, config: QueueConfig) -> Self {
        Self {
            db,
            config: Arc::new(config),
            notify: Arc::new(Notify::new()),
            listening: Arc::new(std::sync::OnceLock::new()),
        }
    }

    pub fn db(&self) -> &Db {
        &self.db
    }

    pub fn config(&self) -> &QueueConfig {
        &self.config
    }

    pub(crate) fn notify(&self) -> &Notify {
        &self.notify
    }

    /// On PostgreSQL, starts (once per queue and its clones) a task that `LISTEN`s on
    /// [`CHANNEL`] and wakes this process's idle workers whenever another process announces work;
    /// it reconnects after an error (and wakes them then, in case it missed something). It ends
    /// when `stop` fires. Nothing on SQLite.
    pub fn listen(&self, stop: tokio_util::sync::CancellationToken) {
        let Some(url) = self.db.pg_url().map(str::to_owned) else {
            return;
        };
        if self.listening.set(()).is_err() {
            return;
        }
        let notify = self.notify.clone();
        let database = self.db.location().display_name();
        tokio::spawn(async move {
            let mut wait = Duration::from_millis(100);
            loop {
                let connected = async {
                    let mut listener = sqlx::postgres::PgListener::connect(&url).await?;
                    listener.listen(CHANNEL).await?;
                    Ok::<_, sqlx::Error>(listener)
                };
                let mut listener = tokio::select! {
                    _ = stop.cancelled() => return,
                    l = connected => match l {
                        Ok(l) => l,
                        Err(e) => {
                            warn!(%database, "cannot LISTEN for new jobs (retrying): {e}");
                            tokio::time::sleep(wait).await;
                            wait = (wait * 2).min(Duration::from_secs(5));
                            continue;
                        }
                    },
                };
                wait = Duration::from_millis(100);
                // Whatever was announced while not listening is found now.
                notify.notify_waiters();
                loop {
                    tokio::select! {
                        _ = stop.cancelled() => return,
                        n = listener.recv() => match n {
                            Ok(_) => notify.notify_waiters(),
                            Err(e) => {
                                warn!(%database, "lost the LISTEN connection: {e}");
                                break;
                            }
                        },
                    }
                }
            }
        });
    }

    /// Tells idle workers that work is ready: this process's at once, other processes' (on
    /// PostgreSQL) when `conn`'s transaction commits.
    async fn announce(&self, conn: &mut AnyConnection, kind: &JobKind) -> Result<()> {
        if self.db.backend() == Backend::Postgres {
            sqlx::query("SELECT 1 FROM pg_notify($1, $2)")
                .bind(CHANNEL)
                .bind(kind.as_str())
                .execute(&mut *conn)
                .await?;
        }
        Ok(())
    }

    /// Adds a job, or gives back the existing one with the same kind and idempotency key.
    pub async fn enqueue(&self, job: NewJob) -> Result<Enqueued> {
        let mut tx = self.db.begin(Serial::Rows).await?;
        let out = self.insert(&mut tx, &job, now_ms()).await?;
        if out.created {
            self.announce(&mut tx, &job.kind).await?;
        }
        tx.commit().await?;
        if out.created {
            self.notify.notify_waiters();
        }
        Ok(out)
    }

    /// Adds many jobs in one transaction (one commit instead of one per job).
    pub async fn enqueue_many(
        &self,
        jobs: impl IntoIterator<Item = NewJob>,
    ) -> Result<Vec<Enqueued>> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        let mut out = Vec::new();
        let mut kinds = std::collections::BTreeSet::new();
        for job in jobs {
            let e = self.insert(&mut tx, &job, now).await?;
            if e.created {
                kinds.insert(job.kind.clone());
            }
            out.push(e);
        }
        for kind in &kinds {
            self.announce(&mut tx, kind).await?;
        }
        tx.commit().await?;
        if out.iter().any(|e| e.created) {
            self.notify.notify_waiters();
        }
        Ok(out)
    }

    async fn insert(&self, conn: &mut AnyConnection, job: &NewJob, now: i64) -> Result<Enqueued> {
        let payload = to_json("job payload", &job.payload)?;
        let retry = job.retry.unwrap_or(self.config.default_retry);
        // ON CONFLICT DO NOTHING returns no row when the (kind, key) pair exists already. Keyless
        // jobs never conflict: NULLs are distinct in a UNIQUE constraint.
        let id: Option<i64> = sqlx::query_scalar(
            "INSERT INTO jobs (kind, payload, priority, state, run_after, max_attempts, \
                 backoff_initial_ms, backoff_max_ms, backoff_coefficient, backoff_jitter, \
                 idempotency_key, created_at, updated_at) \
             VALUES ($1, $2, $3, 'pending', $4, $5, $6, $7, $8, $9, $10, $11, $12) \
             ON CONFLICT (kind, idempotency_key) DO NOTHING \
             RETURNING id",
        )
        .bind(job.kind.as_str())
        .bind(payload)
        .bind(job.priority.unwrap_or_else(|| job.kind.default_priority()))
        .bind(now.saturating_add(duration_ms(job.delay)))
        .bind(i64::from(retry.max_attempts()))
        .bind(duration_ms(retry.initial_interval()))
        .bind(duration_ms(retry.max_interval()))
        .bind(retry.coefficient())
        .bind(retry.jitter())
        .bind(job.idempotency_key.as_deref())
        .bind(now)
        .bind(now)
        .fetch_optional(&mut *conn)
        .await?;
        if let Some(id) = id {
            return Ok(Enqueued {
                id: JobId(id),
                created: true,
            });
        }
        let id: i64 =
            sqlx::query_scalar("SELECT id FROM jobs WHERE kind = $1 AND idempotency_key = $2")
                .bind(job.kind.as_str())
                .bind(job.idempotency_key.as_deref())
                .fetch_one(&mut *conn)
                .await?;
        debug!(job = id, kind = %job.kind, "enqueue: the job exists already");
        Ok(Enqueued {
            id: JobId(id),
            created: false,
        })
    }
}
