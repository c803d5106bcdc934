//! `audio2rig jobs list|show|retry|cancel`.

use audio2rig_jobs::{Job, JobFilter, JobId, JobKind, JobState, Queue, QueueConfig};
use clap::Subcommand;

use super::shared::{DbArgs, Table, block_on, clip, print_json, when, when_opt};

#[derive(Debug, clap::Args)]
pub struct JobsArgs {
    #[command(flatten)]
    db: DbArgs,
    #[command(subcommand)]
    command: JobsCommand,
}

#[derive(Debug, Subcommand)]
enum JobsCommand {
    /// Jobs, newest first, with a count per state.
    List {
        /// Only jobs in this state (pending, running, succeeded, dead, cancelled).
        #[arg(long)]
        state: Option<JobState>,
        /// Only jobs of this kind (ingest, train, infer).
        #[arg(long)]
        kind: Option<String>,
        #[arg(long, default_value_t = 50)]
        limit: u32,
    },
    /// One job: payload, result, last error and every attempt.
    Show { id: JobId },
    /// Re-queue a dead or cancelled job.
    Retry {
        id: JobId,
        /// Attempts to allow from now [default: the queue's retry policy].
        #[arg(long)]
        attempts: Option<u32>,
    },
    /// Cancel a pending or running job (a running one stops at its next heartbeat).
    Cancel { id: JobId },
}

pub fn run(args: JobsArgs) -> anyhow::Result<()> {
    block_on(run_async(args))?
}

async fn run_async(args: JobsArgs) -> anyhow::Result<()> {
    let queue = Queue::new(args.db.open().await?, QueueConfig::default());
    let json = args.db.json;
    match args.command {
        JobsCommand::List { state, kind, limit } => {
            let filter = JobFilter {
                state,
                kind: kind.map(JobKind::new),
                limit,
            };
            let jobs = queue.list(&filter).await?;
            if json {
                return print_json(&jobs);
            }
            print!("{}", list_table(&jobs));
            let counts = queue.counts().await?;
            let summary: Vec<String> = counts.iter().map(|(s, n)| format!("{n} {s}")).collect();
            println!("{} shown; in all: {}", jobs.len(), summary.join(", "));
        }
        JobsCommand::Show { id } => {
            let job = queue.get(id).await?;
            let attempts = queue.attempts(id).await?;
            if json {
                return print_json(&serde_json::json!({ "job": job, "attempts": attempts }));
            }
            print!("{}", details(&job));
            if attempts.is_empty() {
                println!("\nno attempts yet");
            } else {
                let mut t = Table::new(&[
                    "ATTEMPT", "WORKER", "STARTED", "FINISHED", "OUTCOME", "ERROR",
                ])
                .right(&[0]);
                for a in &attempts {
                    t.row(vec![
                        a.attempt.to_string(),
                        a.worker.clone(),
                        when(a.started_at),
                        when_opt(a.finished_at),
                        a.outcome.to_string(),
                        clip(a.error.as_deref().unwrap_or(""), 80),
                    ]);
                }
                print!("\n{}", t.render());
            }
        }
        JobsCommand::Retry { id, attempts } => {
            let job = queue.retry(id, attempts).await?;
            if json {
                return print_json(&job);
            }
            println!(
                "job {id} re-queued: {} attempts so far, up to {} in all",
                job.attempts, job.max_attempts
            );
        }
        JobsCommand::Cancel { id } => {
            let job = queue.cancel(id).await?;
            if json {
                return print_json(&job);
            }
            println!("job {id} cancelled");
        }
    }
    Ok(())
}

fn list_table(jobs: &[Job]) -> String {
    let mut t = Table::new(&[
        "ID",
        "KIND",
        "STATE",
        "PRIO",
        "ATTEMPTS",
        "UPDATED",
        "KEY",
        "LAST ERROR",
    ])
    .right(&[0, 3, 4]);
    for j in jobs {
        t.row(vec![
            j.id.to_string(),
            j.kind.to_string(),
            j.state.to_string(),
            j.priority.to_string(),
            format!("{}/{}", j.attempts, j.max_attempts),
            when(j.updated_at),
            clip(j.idempotency_key.as_deref().unwrap_or("-"), 40),
            clip(j.last_error.as_deref().unwrap_or(""), 60),
        ]);
    }
    t.render()
}

fn details(j: &Job) -> String {
    let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).unwrap_or_default();
    let mut out = String::new();
    let mut field = |name: &str, value: String| {
        // Continuation lines under the value, not under the names.
        let value = value.replace('\n', &format!("\n{:13}", ""));
        out.push_str(&format!("{name:<13}{value}\n"));
    };
    field("job", j.id.to_string());
    field("kind", j.kind.to_string());
    field("state", j.state.to_string());
    field("priority", j.priority.to_string());
    field("attempts", format!("{} of {}", j.attempts, j.max_attempts));
    field(
        "backoff",
        format!(
            "{} ms x {}^(n-1), at most {} ms, jitter ±{:.0}%",
            j.retry.initial_interval().as_millis(),
            j.retry.coefficient(),
            j.retry.max_interval().as_millis(),
            j.retry.jitter() * 100.0
        ),
    );
    field(
        "key",
        j.idempotency_key.clone().unwrap_or_else(|| "-".into()),
    );
    field("created", when(j.created_at));
    field("run after", when(j.run_after));
    field("updated", when(j.updated_at));
    field("finished", when_opt(j.finished_at));
    if let Some(owner) = &j.lease_owner {
        field(
            "lease",
            format!("{owner} until {}", when_opt(j.lease_expires_at)),
        );
    }
    if let Some(e) = &j.last_error {
        field("last error", e.clone());
    }
    field("payload", pretty(&j.payload));
    if let Some(r) = &j.result {
        field("result", pretty(r));
    }
    out
}
