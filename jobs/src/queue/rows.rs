//! The rows of `jobs` and `job_attempts` as read, and a job by id.

use sqlx::AnyConnection;

use crate::db::{to_datetime, to_u32};
use crate::error::{Error, Result};
use crate::job::{Job, JobId, JobKind};
use crate::retry_policy::RetryPolicy;

#[derive(sqlx::FromRow)]
pub(super) struct JobRow {
    pub(super) id: i64,
    kind: String,
    payload: String,
    priority: i64,
    state: String,
    run_after: i64,
    pub(super) attempts: i64,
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
pub(super) struct AttemptRow {
    pub(super) job_id: i64,
    pub(super) attempt: i64,
    pub(super) worker: String,
    pub(super) started_at: i64,
    pub(super) finished_at: Option<i64>,
    pub(super) outcome: String,
    pub(super) error: Option<String>,
}

/// A job by id; `lock`: also lock its row until the transaction ends (PostgreSQL's `FOR UPDATE`;
/// SQLite's write transaction holds everything already).
pub(super) async fn get_job(conn: &mut AnyConnection, id: JobId, lock: bool) -> Result<Job> {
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
