//! Typed jobs, in the shape of underway's `Task`: a kind, its payload type and its handler in one
//! place. [`Typed`] runs a [`Task`] as a [`Handler`] (the payload parsed once, a payload that does
//! not parse a permanent error), and [`Task::job`] encodes a payload for [`crate::Queue::enqueue`]
//! (a payload that cannot be encoded is an error, never a `null` job).

use std::future::Future;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::job::{Job, JobKind, NewJob};
use crate::worker::{Handler, JobContext, JobError};

/// One kind of job: what its payload is and how it runs.
pub trait Task: Send + Sync + 'static {
    /// The queue's kind of these jobs.
    const KIND: JobKind;
    /// The job's payload, stored as JSON (its field names are the stored format).
    type Payload: Serialize + DeserializeOwned + Send + 'static;

    /// Runs one attempt of a job; its value is the job's recorded result.
    fn run(
        &self,
        ctx: JobContext,
        payload: Self::Payload,
    ) -> impl Future<Output = Result<serde_json::Value, JobError>> + Send;

    /// A new job of this kind with `payload`.
    fn job(payload: &Self::Payload) -> Result<NewJob, serde_json::Error> {
        Ok(NewJob::new(Self::KIND, serde_json::to_value(payload)?))
    }

    /// The payload of a stored job of this kind (`None` for another kind, or one that does not
    /// parse).
    fn payload_of(job: &Job) -> Option<Self::Payload> {
        if job.kind != Self::KIND {
            return None;
        }
        serde_json::from_value(job.payload.clone()).ok()
    }
}

/// A [`Task`] as the [`Handler`] a [`crate::Worker`] runs.
pub struct Typed<T>(pub T);

impl<T: Task> Handler for Typed<T> {
    async fn handle(&self, ctx: JobContext) -> Result<serde_json::Value, JobError> {
        let payload: T::Payload = ctx.payload()?;
        self.0.run(ctx, payload).await
    }
}
