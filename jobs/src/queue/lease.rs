//! What a lease holder does: claim, heartbeat, complete, fail, release; and the reclaim of
//! expired leases.

use sqlx::AnyConnection;
use tracing::{debug, info, warn};

use super::rows::{JobRow, get_job};
use super::{FailOutcome, Lease, Queue};
use crate::db::{Serial, duration_ms, now_ms, to_datetime, to_json};
use crate::error::{Error, Result};
use crate::job::{AttemptOutcome, Job, JobId, JobKind, JobState};

impl Queue {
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
