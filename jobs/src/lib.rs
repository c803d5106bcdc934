//! The durable job queue and the model store of audio2rig, on SQLite (embedded, one host) or
//! PostgreSQL (several hosts, one show).
//!
//! - [`Db`] opens the database deliberately (SQLite: WAL, one writer, busy timeout, foreign keys;
//!   PostgreSQL: a pool) and applies the backend's embedded migrations, refusing a database from a
//!   newer build.
//! - [`Queue`] is the job queue: idempotent enqueue, atomic claims with leases, fenced completion,
//!   retries with backoff, `dead` jobs kept and re-queueable, cancellation.
//! - [`Worker`] runs a [`Handler`] over the queue with heartbeats and graceful shutdown; a
//!   [`Task`] (a kind, its payload type, its handler) runs as one through [`Typed`].
//! - [`ModelStore`] keeps every model version, verifies bundles on load, and gates promotion.
//! - [`Shots`] records the published shot versions seen.
//! - [`Hosts`] records the daemons sharing the database (role, kinds, heartbeat).
//!
//! See `jobs/README.md` for the schema and the job state machine.

mod db;
mod error;
mod hosts;
mod job;
mod models;
mod queue;
mod retry_policy;
mod shots;
mod task;
mod worker;

pub use db::{
    Backend, Db, DbLock, DbOptions, Location, MIGRATOR, PG_MIGRATOR, Recovered,
    latest_schema_version, recover, redact,
};
pub use error::{Error, Result};
pub use hosts::{Host, Hosts, NewHost};
pub use job::{
    Attempt, AttemptOutcome, Job, JobId, JobKind, JobState, NewJob, infer_key, train_key,
};
pub use models::{
    BundleStore, GateConfig, GateOutcome, ModelBundle, ModelInfo, ModelState, ModelStore, NewModel,
    ShotRef, TrainingManifest, ValidationMetrics, sha256_hex,
};
pub use queue::{CHANNEL, Enqueued, FailOutcome, JobFilter, Lease, Queue, QueueConfig};
pub use retry_policy::{RetryPolicy, RetryPolicyBuilder};
pub use shots::{NewShot, Shot, ShotChange, ShotStatus, Shots, content_sha256};
pub use task::{Task, Typed};
pub use worker::{Handler, JobContext, JobError, Worker, WorkerConfig};

/// Re-exported so callers can build [`Worker::run`]'s shutdown token without depending on it.
pub use tokio_util::sync::CancellationToken;
