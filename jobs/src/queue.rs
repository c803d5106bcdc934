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
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::Duration;

use sqlx::AnyConnection;
use time::OffsetDateTime;
use tokio::sync::Notify;
use tracing::{debug, info, warn};

use crate::db::{Backend, Db, Serial, duration_ms, now_ms, to_datetime, to_json};
use crate::error::{Error, Result};
use crate::job::{Attempt, AttemptOutcome, Job, JobId, JobKind, JobState, NewJob};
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

#[derive(sqlx::FromRow)]
struct JobRow {
    id: i64,
    kind: String,
    payload: String,
    priority: i64,
    state: String,
    run_after: i64,
    attempts: i64,
    max_attempts: i64,
    backoff_initial_ms: i64,
    backoff_max_ms: i64,
    backoff_coefficient: f64,
    backoff_jitter: f64,
    lease_owner: Option<String>,
    lease_expires_at: Option<i64>,
    last_error: Option<String>,
    result: Option<String>,
    idempotency_key: Option<String>,
    created_at: i64,
    updated_at: i64,
    finished_at: Option<i64>,
}

impl TryFrom<JobRow> for Job {
    type Error = Error;

    fn try_from(r: JobRow) -> Result<Job> {
        let invalid = |detail: String| Error::InvalidRow {
            what: "job",
            detail,
        };
        let state = r
            .state
            .parse()
            .map_err(|e| invalid(format!("job {}: {e}", r.id)))?;
        let payload = serde_json::from_str(&r.payload)
            .map_err(|e| invalid(format!("job {} payload: {e}", r.id)))?;
        let result = r
            .result
            .as_deref()
            .map(serde_json::from_str)
            .transpose()
            .map_err(|e| invalid(format!("job {} result: {e}", r.id)))?;
        let max_attempts = to_u32(r.max_attempts);
        Ok(Job {
            id: JobId(r.id),
            kind: JobKind::new(r.kind),
            payload,
            priority: r.priority,
            state,
            run_after: to_datetime(r.run_after),
            attempts: to_u32(r.attempts),
            max_attempts,
            retry: RetryPolicy::from_parts(
                max_attempts,
                r.backoff_initial_ms,
                r.backoff_max_ms,
                r.backoff_coefficient,
                r.backoff_jitter,
            ),
            lease_owner: r.lease_owner,
            lease_expires_at: r.lease_expires_at.map(to_datetime),
            last_error: r.last_error,
            result,
            idempotency_key: r.idempotency_key,
            created_at: to_datetime(r.created_at),
            updated_at: to_datetime(r.updated_at),
            finished_at: r.finished_at.map(to_datetime),
        })
    }
}

#[derive(sqlx::FromRow)]
struct AttemptRow {
    job_id: i64,
    attempt: i64,
    worker: String,
    started_at: i64,
    finished_at: Option<i64>,
    outcome: String,
    error: Option<String>,
}

fn to_u32(v: i64) -> u32 {
    u32::try_from(v.max(0)).unwrap_or(u32::MAX)
}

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

    /// Claims the most urgent ready job of one of `kinds` (any kind when empty) whose kind is
    /// under its concurrency limit, for `owner`, for one lease period.
    pub async fn claim(&self, owner: &str, kinds: &[JobKind]) -> Result<Option<Lease>> {
        let now = now_ms();
        let expires = now.saturating_add(duration_ms(self.config.lease));
        // Only a claim that may take a limited kind needs the running counts, and (PostgreSQL)
        // must not count and claim beside another such claim.
        let limited = self
            .config
            .concurrency
            .keys()
            .any(|k| kinds.is_empty() || kinds.contains(k));
        let serial = if limited {
            Serial::LimitedClaims
        } else {
            Serial::Rows
        };
        let mut tx = self.db.begin(serial).await?;

        let blocked: Vec<String> = if limited {
            // An expired lease does not count: its worker is gone, and the job is reclaimable.
            let running: Vec<(String, i64)> = sqlx::query_as(
                "SELECT kind, COUNT(*) FROM jobs \
                 WHERE state = 'running' AND lease_expires_at > $1 GROUP BY kind",
            )
            .bind(now)
            .fetch_all(&mut *tx)
            .await?;
            running
                .into_iter()
                .filter(|(kind, n)| {
                    self.config
                        .concurrency
                        .get(kind.as_str())
                        .is_some_and(|&limit| *n >= i64::from(limit))
                })
                .map(|(kind, _)| kind)
                .collect()
        } else {
            Vec::new()
        };
        let wanted: Vec<&str> = kinds.iter().map(JobKind::as_str).collect();
        let json = |v: &[&str]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let blocked: Vec<&str> = blocked.iter().map(String::as_str).collect();

        macro_rules! claim_sql {
            ($indexed:literal, $list5:literal, $list6:literal, $lock:literal) => {
                concat!(
                    "UPDATE jobs SET state = 'running', attempts = attempts + 1, lease_owner = $1, \
                         lease_expires_at = $2, updated_at = $3 \
                     WHERE id = (SELECT id FROM jobs ",
                    $indexed,
                    " \
                         WHERE state = 'pending' AND run_after <= $3 \
                           AND ($4 OR kind IN (",
                    $list5,
                    ")) \
                           AND kind NOT IN (",
                    $list6,
                    ") \
                         ORDER BY priority DESC, run_after, id LIMIT 1",
                    $lock,
                    ") \
                     RETURNING ",
                    job_columns!()
                )
            };
        }
        // SQLite: INDEXED BY, because left to itself the planner picks jobs_by_state and sorts
        // every pending job on each claim; the partial index yields them already in claim order.
        // PostgreSQL: SKIP LOCKED, so concurrent claims take the next job instead of waiting.
        let sql = self.db.pick(&[
            claim_sql!(
                "INDEXED BY jobs_ready",
                "SELECT value FROM json_each($5)",
                "SELECT value FROM json_each($6)",
                ""
            ),
            claim_sql!(
                "",
                "SELECT json_array_elements_text($5::json)",
                "SELECT json_array_elements_text($6::json)",
                " FOR UPDATE SKIP LOCKED"
            ),
        ]);
        let row: Option<JobRow> = sqlx::query_as(sql)
            .bind(owner)
            .bind(expires)
            .bind(now)
            .bind(wanted.is_empty())
            .bind(json(&wanted))
            .bind(json(&blocked))
            .fetch_optional(&mut *tx)
            .await?;
        let Some(row) = row else {
            tx.rollback().await?;
            return Ok(None);
        };
        sqlx::query(
            "INSERT INTO job_attempts (job_id, attempt, worker, started_at, outcome) \
             VALUES ($1, $2, $3, $4, 'running')",
        )
        .bind(row.id)
        .bind(row.attempts)
        .bind(owner)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;

        let job = Job::try_from(row)?;
        debug!(job = %job.id, kind = %job.kind, attempt = job.attempts, owner, "claimed");
        Ok(Some(Lease {
            attempt: job.attempts,
            owner: owner.to_owned(),
            expires_at: to_datetime(expires),
            job,
        }))
    }

    /// Extends the lease by one lease period. Fails with [`Error::LeaseLost`] when the job was
    /// cancelled or taken over; the worker must then stop and drop its result.
    pub async fn heartbeat(&self, lease: &mut Lease) -> Result<()> {
        let now = now_ms();
        let expires = now.saturating_add(duration_ms(self.config.lease));
        let mut conn = self.db.writer().acquire().await?;
        update_fenced(
            &mut conn,
            lease,
            fenced_update!("lease_expires_at = $4, updated_at = $5"),
            |q| q.bind(expires).bind(now),
        )
        .await?;
        lease.expires_at = to_datetime(expires);
        Ok(())
    }

    /// Records success and the handler's result. Fenced: fails with [`Error::LeaseLost`] (and
    /// changes nothing) unless this lease is still the job's current one.
    pub async fn complete(&self, lease: &Lease, result: &serde_json::Value) -> Result<()> {
        let result = to_json("job result", result)?;
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        update_fenced(
            &mut tx,
            lease,
            fenced_update!(
                "state = 'succeeded', result = $4, lease_owner = NULL, \
                 lease_expires_at = NULL, finished_at = $5, updated_at = $5"
            ),
            |q| q.bind(result).bind(now),
        )
        .await?;
        finish_attempt(&mut tx, lease, AttemptOutcome::Succeeded, None, now).await?;
        tx.commit().await?;
        Ok(())
    }

    /// Records a failed attempt: back to pending after the job's backoff, or `dead` with the error
    /// once its attempts are spent or when the error is not `retryable`. Fenced like `complete`.
    pub async fn fail(&self, lease: &Lease, error: &str, retryable: bool) -> Result<FailOutcome> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        let current: Option<JobRow> = sqlx::query_as(self.db.pick(&[
            concat!("SELECT ", job_columns!(), " FROM jobs", lease_fence!()),
            concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs",
                lease_fence!(),
                " FOR UPDATE"
            ),
        ]))
        .bind(lease.job.id.0)
        .bind(&lease.owner)
        .bind(i64::from(lease.attempt))
        .fetch_optional(&mut *tx)
        .await?;
        let Some(current) = current else {
            return Err(fence_error(&mut tx, lease).await);
        };
        let current = Job::try_from(current)?;
        let attempts = current.attempts;
        let retry = (retryable && attempts < current.max_attempts).then(|| {
            let delay = current.retry.delay(attempts, &mut rand::thread_rng());
            now.saturating_add(duration_ms(delay))
        });
        let (state, run_after, finished_at, outcome) = match retry {
            Some(at) => (
                "pending",
                at,
                None,
                FailOutcome::Retrying {
                    run_after: to_datetime(at),
                },
            ),
            None => ("dead", now, Some(now), FailOutcome::Dead),
        };
        update_fenced(
            &mut tx,
            lease,
            fenced_update!(
                "state = $4, run_after = $5, last_error = $6, lease_owner = NULL, \
                 lease_expires_at = NULL, finished_at = $7, updated_at = $8"
            ),
            |q| {
                q.bind(state)
                    .bind(run_after)
                    .bind(error)
                    .bind(finished_at)
                    .bind(now)
            },
        )
        .await?;
        finish_attempt(&mut tx, lease, AttemptOutcome::Failed, Some(error), now).await?;
        tx.commit().await?;
        match outcome {
            FailOutcome::Dead => {
                warn!(job = %lease.job.id, kind = %lease.job.kind, attempts, error, "job is dead")
            }
            FailOutcome::Retrying { .. } => {
                info!(job = %lease.job.id, kind = %lease.job.kind, attempts, error, "job failed, will retry")
            }
        }
        Ok(outcome)
    }

    /// Hands a job back without holding it against its attempts (the worker is shutting down).
    pub async fn release(&self, lease: &Lease, reason: &str) -> Result<()> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        // One more attempt in the budget: the interrupted one was not the job's fault.
        update_fenced(
            &mut tx,
            lease,
            fenced_update!(
                "state = 'pending', run_after = $4, max_attempts = max_attempts + 1, \
                 lease_owner = NULL, lease_expires_at = NULL, updated_at = $4"
            ),
            |q| q.bind(now),
        )
        .await?;
        finish_attempt(
            &mut tx,
            lease,
            AttemptOutcome::Interrupted,
            Some(reason),
            now,
        )
        .await?;
        self.announce(&mut tx, &lease.job.kind).await?;
        tx.commit().await?;
        self.notify.notify_waiters();
        Ok(())
    }

    /// Takes back the jobs whose worker stopped heartbeating: each such attempt counts as failed
    /// (a job that keeps killing its worker must end up dead, not loop forever). Returns how many.
    pub async fn reclaim_expired(&self) -> Result<u64> {
        Ok(self.reclaim_expired_jobs().await?.len() as u64)
    }

    /// As [`Queue::reclaim_expired`], returning each reclaimed job as it is now (`dead` when that
    /// attempt was its last: the caller tells the user why). Two reclaimers at once (two hosts)
    /// never take the same job twice: on PostgreSQL the expired rows are locked (`SKIP LOCKED`:
    /// the other reclaimer takes the rest), and every update is fenced on its attempt.
    pub async fn reclaim_expired_jobs(&self) -> Result<Vec<Job>> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        let expired: Vec<JobRow> = sqlx::query_as(self.db.pick(&[
            concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE state = 'running' AND lease_expires_at <= $1"
            ),
            concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE state = 'running' AND lease_expires_at <= $1 \
                 FOR UPDATE SKIP LOCKED"
            ),
        ]))
        .bind(now)
        .fetch_all(&mut *tx)
        .await?;
        let expired = expired
            .into_iter()
            .map(Job::try_from)
            .collect::<Result<Vec<_>>>()?;
        // Decide first: the thread-local rng must not be held across an await.
        let plans: Vec<_> = {
            let mut rng = rand::thread_rng();
            expired
                .iter()
                .map(|job| {
                    let owner = job.lease_owner.as_deref().unwrap_or("?");
                    let error = format!(
                        "lease expired: worker {owner} stopped heartbeating (crashed, killed or hung)"
                    );
                    let (state, run_after, finished_at) = if job.attempts < job.max_attempts {
                        let delay = job.retry.delay(job.attempts, &mut rng);
                        ("pending", now.saturating_add(duration_ms(delay)), None)
                    } else {
                        ("dead", now, Some(now))
                    };
                    (job.id.0, i64::from(job.attempts), owner.to_owned(), error, state, run_after, finished_at)
                })
                .collect()
        };
        let mut reclaimed = Vec::with_capacity(plans.len());
        for (id, attempts, owner, error, state, run_after, finished_at) in &plans {
            let changed = sqlx::query(
                "UPDATE jobs SET state = $1, run_after = $2, last_error = $3, lease_owner = NULL, \
                     lease_expires_at = NULL, finished_at = $4, updated_at = $5 \
                 WHERE id = $6 AND state = 'running' AND attempts = $7 AND lease_expires_at <= $5",
            )
            .bind(state)
            .bind(run_after)
            .bind(error)
            .bind(finished_at)
            .bind(now)
            .bind(id)
            .bind(attempts)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            if changed != 1 {
                // Heartbeated or finished meanwhile: not ours to take.
                continue;
            }
            sqlx::query(
                "UPDATE job_attempts SET outcome = 'lease_expired', error = $1, finished_at = $2 \
                 WHERE job_id = $3 AND attempt = $4",
            )
            .bind(error)
            .bind(now)
            .bind(id)
            .bind(attempts)
            .execute(&mut *tx)
            .await?;
            warn!(
                job = id,
                attempt = attempts,
                owner,
                state,
                "reclaimed an expired lease"
            );
            let job = get_job(&mut tx, JobId(*id), false).await?;
            if job.state == JobState::Pending {
                self.announce(&mut tx, &job.kind).await?;
            }
            reclaimed.push(job);
        }
        tx.commit().await?;
        if !reclaimed.is_empty() {
            self.notify.notify_waiters();
        }
        Ok(reclaimed)
    }

    /// Cancels a pending or running job (a running one's worker finds out at its next heartbeat
    /// and its result is refused). Cancelling a cancelled job is a no-op.
    pub async fn cancel(&self, id: JobId) -> Result<Job> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Rows).await?;
        let job = get_job(&mut tx, id, true).await?;
        match job.state {
            JobState::Cancelled => {}
            JobState::Pending | JobState::Running => {
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', lease_owner = NULL, \
                         lease_expires_at = NULL, finished_at = $1, updated_at = $1 WHERE id = $2",
                )
                .bind(now)
                .bind(id.0)
                .execute(&mut *tx)
                .await?;
                if job.state == JobState::Running {
                    sqlx::query(
                        "UPDATE job_attempts SET outcome = 'cancelled', finished_at = $1 \
                         WHERE job_id = $2 AND attempt = $3",
                    )
                    .bind(now)
                    .bind(id.0)
                    .bind(i64::from(job.attempts))
                    .execute(&mut *tx)
                    .await?;
                }
            }
            state @ (JobState::Succeeded | JobState::Dead) => {
                return Err(Error::InvalidTransition {
                    job: id,
                    state,
                    action: "cancelled",
                });
            }
        }
        let job = get_job(&mut tx, id, false).await?;
        tx.commit().await?;
        info!(job = %id, "cancelled");
        Ok(job)
    }

    /// Re-queues a dead or cancelled job by hand, with `extra_attempts` more attempts (default:
    /// the queue's retry policy's). Its history is kept.
    pub async fn retry(&self, id: JobId, extra_attempts: Option<u32>) -> Result<Job> {
        self.requeue(id, extra_attempts, false).await
    }

    /// Runs a finished job again (the animator's gesture: the same WAV dropped again after its
    /// job died, or after its result was deleted): a dead, cancelled or succeeded job goes back
    /// to pending with `extra_attempts` more attempts (default: the queue's policy's). A pending
    /// or running job is left as it is. Returns the job as it is now.
    pub async fn rerun(&self, id: JobId, extra_attempts: Option<u32>) -> Result<Job> {
        self.requeue(id, extra_attempts, true).await
    }

    /// `retry` (dead or cancelled only, else an error) and `rerun` (succeeded too; a pending or
    /// running job is returned as it is).
    async fn requeue(&self, id: JobId, extra_attempts: Option<u32>, rerun: bool) -> Result<Job> {
        let now = now_ms();
        let extra = extra_attempts
            .unwrap_or(self.config.default_retry.max_attempts())
            .max(1);
        let mut tx = self.db.begin(Serial::Rows).await?;
        let job = get_job(&mut tx, id, true).await?;
        let finished = match job.state {
            JobState::Dead | JobState::Cancelled => true,
            JobState::Succeeded => rerun,
            JobState::Pending | JobState::Running => false,
        };
        if !finished {
            tx.rollback().await?;
            if rerun {
                return Ok(job);
            }
            return Err(Error::InvalidTransition {
                job: id,
                state: job.state,
                action: "re-queued (only dead or cancelled jobs are)",
            });
        }
        sqlx::query(
            "UPDATE jobs SET state = 'pending', run_after = $1, max_attempts = attempts + $2, \
                 result = NULL, finished_at = NULL, updated_at = $1 WHERE id = $3",
        )
        .bind(now)
        .bind(i64::from(extra))
        .bind(id.0)
        .execute(&mut *tx)
        .await?;
        let job = get_job(&mut tx, id, false).await?;
        self.announce(&mut tx, &job.kind).await?;
        tx.commit().await?;
        self.notify.notify_waiters();
        info!(job = %id, rerun, "re-queued");
        Ok(job)
    }

    pub async fn get(&self, id: JobId) -> Result<Job> {
        let mut conn = self.db.reader().acquire().await?;
        get_job(&mut conn, id, false).await
    }

    /// A job's attempts, oldest first.
    pub async fn attempts(&self, id: JobId) -> Result<Vec<Attempt>> {
        let rows: Vec<AttemptRow> = sqlx::query_as(
            "SELECT job_id, attempt, worker, started_at, finished_at, outcome, error \
             FROM job_attempts WHERE job_id = $1 ORDER BY attempt",
        )
        .bind(id.0)
        .fetch_all(self.db.reader())
        .await?;
        rows.into_iter()
            .map(|r| {
                Ok(Attempt {
                    job: JobId(r.job_id),
                    attempt: to_u32(r.attempt),
                    worker: r.worker,
                    started_at: to_datetime(r.started_at),
                    finished_at: r.finished_at.map(to_datetime),
                    outcome: r.outcome.parse().map_err(|detail| Error::InvalidRow {
                        what: "job attempt",
                        detail,
                    })?,
                    error: r.error,
                })
            })
            .collect()
    }

    /// Jobs matching `filter`, newest first.
    pub async fn list(&self, filter: &JobFilter) -> Result<Vec<Job>> {
        let rows: Vec<JobRow> = sqlx::query_as(concat!(
            "SELECT ",
            job_columns!(),
            " FROM jobs WHERE ($1 IS NULL OR state = $1) AND ($2 IS NULL OR kind = $2) \
             ORDER BY id DESC LIMIT $3"
        ))
        .bind(filter.state.map(JobState::as_str))
        .bind(filter.kind.as_ref().map(JobKind::as_str))
        .bind(i64::from(filter.limit))
        .fetch_all(self.db.reader())
        .await?;
        rows.into_iter().map(Job::try_from).collect()
    }

    /// How many jobs are in each state.
    pub async fn counts(&self) -> Result<BTreeMap<JobState, u64>> {
        let rows: Vec<(String, i64)> =
            sqlx::query_as("SELECT state, COUNT(*) FROM jobs GROUP BY state")
                .fetch_all(self.db.reader())
                .await?;
        let mut out: BTreeMap<JobState, u64> = JobState::ALL.into_iter().map(|s| (s, 0)).collect();
        for (state, n) in rows {
            let state = state.parse().map_err(|detail| Error::InvalidRow {
                what: "job",
                detail,
            })?;
            out.insert(state, u64::try_from(n).unwrap_or(0));
        }
        Ok(out)
    }

    /// How many jobs of each kind are in each state (`status`'s queue depth), in one query.
    pub async fn counts_by_kind(&self) -> Result<BTreeMap<(String, JobState), u64>> {
        let rows: Vec<(String, String, i64)> =
            sqlx::query_as("SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state")
                .fetch_all(self.db.reader())
                .await?;
        let mut out = BTreeMap::new();
        for (kind, state, n) in rows {
            let state = state.parse().map_err(|detail| Error::InvalidRow {
                what: "job",
                detail,
            })?;
            out.insert((kind, state), u64::try_from(n).unwrap_or(0));
        }
        Ok(out)
    }
}

/// A job by id; `lock`: also lock its row until the transaction ends (PostgreSQL's `FOR UPDATE`;
/// SQLite's write transaction holds everything already).
async fn get_job(conn: &mut AnyConnection, id: JobId, lock: bool) -> Result<Job> {
    const PLAIN: &str = concat!("SELECT ", job_columns!(), " FROM jobs WHERE id = $1");
    const LOCKED: &str = concat!(
        "SELECT ",
        job_columns!(),
        " FROM jobs WHERE id = $1 FOR UPDATE"
    );
    let postgres = conn.backend_name() == "PostgreSQL";
    let row: Option<JobRow> = sqlx::query_as(if lock && postgres { LOCKED } else { PLAIN })
        .bind(id.0)
        .fetch_optional(&mut *conn)
        .await?;
    row.ok_or(Error::JobNotFound(id))?.try_into()
}

async fn finish_attempt(
    conn: &mut AnyConnection,
    lease: &Lease,
    outcome: AttemptOutcome,
    error: Option<&str>,
    now: i64,
) -> Result<()> {
    sqlx::query(
        "UPDATE job_attempts SET outcome = $1, error = $2, finished_at = $3 \
         WHERE job_id = $4 AND attempt = $5",
    )
    .bind(outcome.as_str())
    .bind(error)
    .bind(now)
    .bind(lease.job.id.0)
    .bind(i64::from(lease.attempt))
    .execute(&mut *conn)
    .await?;
    Ok(())
}

type AnyQuery<'q> = sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments>;

/// Runs `sql` (a [`fenced_update!`]) for `lease`, binding the fence's `$1` to `$3` and then, by
/// `bind`, the SET clause's values. Fails with [`Error::LeaseLost`] (and changes nothing) unless it
/// changed exactly the one row: the lease must still be the job's current one.
async fn update_fenced<'q>(
    conn: &mut AnyConnection,
    lease: &'q Lease,
    sql: &'static str,
    bind: impl FnOnce(AnyQuery<'q>) -> AnyQuery<'q>,
) -> Result<()> {
    let query = sqlx::query(sql)
        .bind(lease.job.id.0)
        .bind(&lease.owner)
        .bind(i64::from(lease.attempt));
    let changed = bind(query).execute(&mut *conn).await?.rows_affected();
    if changed != 1 {
        return Err(fence_error(conn, lease).await);
    }
    Ok(())
}

/// Why a fenced write changed nothing.
async fn fence_error(conn: &mut AnyConnection, lease: &Lease) -> Error {
    match get_job(conn, lease.job.id, false).await {
        Ok(job) => Error::LeaseLost {
            job: lease.job.id,
            attempt: lease.attempt,
            state: job.state,
            current_attempt: job.attempts,
        },
        Err(e) => e,
    }
}
