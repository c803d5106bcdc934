//! What the user does with jobs: cancel, retry, rerun; and the queries (get, list, counts).

use std::collections::BTreeMap;

use tracing::info;

use super::rows::{AttemptRow, JobRow, get_job};
use super::{JobFilter, Queue};
use crate::db::{Serial, now_ms, to_datetime, to_u32};
use crate::error::{Error, Result};
use crate::job::{Attempt, Job, JobId, JobKind, JobState};

impl Queue {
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
