//! Queue throughput: on a real SQLite file, enqueue, claim-complete with 1 and 4 workers, and the
//! size on disk per 10,000 finished jobs; then, on SQLite and on a real PostgreSQL server (a
//! throwaway one, audio2rig-pgtest) in the same run, claim-complete with 1, 4 and 16 workers that
//! each have their own connections (as separate hosts would), and the wake-up latency of an idle
//! worker on other connections than the enqueuer's (LISTEN/NOTIFY on PostgreSQL, polling on
//! SQLite). `cargo bench -p audio2rig-jobs`.

use std::time::{Duration, Instant};

use audio2rig_jobs::{
    CancellationToken, Db, Handler, JobContext, JobError, JobKind, JobState, Location, NewJob,
    Queue, QueueConfig, Worker, WorkerConfig,
};
use serde_json::json;

const JOBS: usize = 10_000;

/// A payload and result about the size the daemon's inference jobs have.
fn payload(i: usize) -> serde_json::Value {
    json!({
        "wav": format!("/show/sq010/sh{:04}/audio2rig/in/take_{i}.wav", i % 500),
        "sha256": format!("{:064x}", i),
        "character": "shirley",
        "model_version": 4,
    })
}

struct Noop;

impl Handler for Noop {
    async fn handle(&self, ctx: JobContext) -> Result<serde_json::Value, JobError> {
        Ok(json!({ "keys": format!("take_{}.keys.json", ctx.job.id), "channels": 52 }))
    }
}

async fn open(dir: &std::path::Path, name: &str) -> Queue {
    open_at(Location::Sqlite(dir.join(name))).await
}

async fn open_at(location: Location) -> Queue {
    let db = Db::open(location).await.expect("open");
    Queue::new(
        db,
        QueueConfig {
            lease: Duration::from_secs(60),
            ..QueueConfig::default()
        },
    )
}

fn rate(n: usize, elapsed: Duration) -> f64 {
    n as f64 / elapsed.as_secs_f64()
}

/// Claim-complete cycles per second with `workers` slots sharing the process's writer.
async fn drain(q: &Queue, workers: usize) -> f64 {
    let shutdown = CancellationToken::new();
    let worker = Worker::new(
        q.clone(),
        Noop,
        WorkerConfig {
            slots: workers,
            kinds: Vec::new(),
            poll_interval: Duration::from_millis(5),
            owner: None,
        },
    );
    let start = Instant::now();
    let run = tokio::spawn(worker.run(shutdown.clone()));
    loop {
        let counts = q.counts().await.expect("counts");
        if counts[&JobState::Succeeded] as usize == JOBS {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let elapsed = start.elapsed();
    shutdown.cancel();
    run.await.expect("join").expect("worker");
    rate(JOBS, elapsed)
}

/// Claim-complete cycles per second with `workers` workers of one slot, each on its own
/// connections (a `Db` of its own), on a fresh database at `location`.
async fn drain_apart(location: &Location, workers: usize) -> f64 {
    let q = open_at(location.clone()).await;
    q.enqueue_many((0..JOBS).map(|i| NewJob::new(JobKind::INFER, payload(i))))
        .await
        .expect("enqueue_many");
    let shutdown = CancellationToken::new();
    let mut runs = Vec::new();
    let mut queues = Vec::new();
    for _ in 0..workers {
        queues.push(open_at(location.clone()).await);
    }
    let start = Instant::now();
    for q in queues {
        // As the daemon's inference workers: one kind, without a concurrency limit.
        let config = WorkerConfig {
            slots: 1,
            kinds: vec![JobKind::INFER],
            poll_interval: Duration::from_millis(5),
            owner: None,
        };
        runs.push(tokio::spawn(
            Worker::new(q, Noop, config).run(shutdown.clone()),
        ));
    }
    while q.counts().await.expect("counts")[&JobState::Succeeded] as usize != JOBS {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let elapsed = start.elapsed();
    shutdown.cancel();
    for r in runs {
        r.await.expect("join").expect("worker");
    }
    q.db().close().await;
    rate(JOBS, elapsed)
}

/// Records when its handler started.
struct Stamp(tokio::sync::mpsc::UnboundedSender<Instant>);

impl Handler for Stamp {
    async fn handle(&self, _: JobContext) -> Result<serde_json::Value, JobError> {
        let _ = self.0.send(Instant::now());
        Ok(json!(null))
    }
}

/// From an enqueue on one connection to the handler starting in an idle worker on others:
/// median and p95 over `n` jobs, one at a time. `poll`: the worker's fallback poll interval.
async fn wake_latency(location: &Location, n: usize, poll: Duration) -> (f64, f64) {
    let producer = open_at(location.clone()).await;
    let consumer = open_at(location.clone()).await;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let shutdown = CancellationToken::new();
    let config = WorkerConfig {
        slots: 1,
        kinds: Vec::new(),
        poll_interval: poll,
        owner: None,
    };
    let run = tokio::spawn(Worker::new(consumer, Stamp(tx), config).run(shutdown.clone()));
    // Let the worker start listening and go idle.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut ms = Vec::new();
    for i in 0..n {
        let t0 = Instant::now();
        producer
            .enqueue(NewJob::new(JobKind::INFER, payload(i)))
            .await
            .expect("enqueue");
        let started = rx.recv().await.expect("the handler ran");
        ms.push(started.duration_since(t0).as_secs_f64() * 1e3);
        // Idle again, at a random point of its poll cycle.
        tokio::time::sleep(Duration::from_millis(20 + (i as u64 * 37) % 200)).await;
    }
    shutdown.cancel();
    run.await.expect("join").expect("worker");
    ms.sort_by(f64::total_cmp);
    (
        ms[ms.len() / 2],
        ms[(ms.len() * 95 / 100).min(ms.len() - 1)],
    )
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let dir = tempfile::tempdir().expect("tempdir");
        let dir = dir.path();
        println!("audio2rig-jobs queue benchmark, {JOBS} jobs per run, SQLite file in {}", dir.display());
        let (q, qb) = enqueue(dir).await;
        direct_loop(dir).await;
        println!("claim-complete, 1 worker:       {:>8.0} jobs/s", drain(&q, 1).await);
        println!("claim-complete, 4 workers:      {:>8.0} jobs/s", drain(&qb, 4).await);
        connections(dir).await;

        q.db().checkpoint().await.expect("checkpoint");
        let bytes = q.db().size_on_disk().await.expect("size");
        println!(
            "size on disk per 10,000 finished jobs (with attempt history): {:.2} MiB ({} bytes/job)",
            bytes as f64 / (1024.0 * 1024.0) * 10_000.0 / JOBS as f64,
            bytes / JOBS as u64
        );

        let pg = audio2rig_pgtest::server().is_some();
        backends(dir, pg).await;
        wake_latencies(dir, pg).await;
    });
}

/// Enqueue one job a transaction (the watcher's path), the same keys again, and in batches (a
/// rescan after startup); returns the two queues filled, one job a transaction and in batches.
async fn enqueue(dir: &std::path::Path) -> (Queue, Queue) {
    let q = open(dir, "enqueue.sqlite").await;
    // The second pass enqueues the same keys again: idempotent no-ops.
    for pass in ["one per transaction:", "existing key:"] {
        let start = Instant::now();
        for i in 0..JOBS {
            q.enqueue(NewJob::new(JobKind::INFER, payload(i)).idempotency_key(format!("k{i}")))
                .await
                .expect("enqueue");
        }
        println!(
            "enqueue, {pass:<23}{:>8.0} jobs/s",
            rate(JOBS, start.elapsed())
        );
    }

    let qb = open(dir, "batch.sqlite").await;
    let start = Instant::now();
    for chunk in (0..JOBS).collect::<Vec<_>>().chunks(500) {
        qb.enqueue_many(
            chunk
                .iter()
                .map(|&i| NewJob::new(JobKind::INFER, payload(i))),
        )
        .await
        .expect("enqueue_many");
    }
    println!(
        "enqueue, batches of 500:        {:>8.0} jobs/s",
        rate(JOBS, start.elapsed())
    );
    (q, qb)
}

/// The queue calls alone, no worker around them.
async fn direct_loop(dir: &std::path::Path) {
    let qd = open(dir, "direct.sqlite").await;
    qd.enqueue_many((0..JOBS).map(|i| NewJob::new(JobKind::INFER, payload(i))))
        .await
        .expect("enqueue_many");
    let start = Instant::now();
    let mut claim_time = Duration::ZERO;
    while let Some(lease) = {
        let t = Instant::now();
        let l = qd.claim("bench", &[]).await.expect("claim");
        claim_time += t.elapsed();
        l
    } {
        qd.complete(&lease, &json!({"keys": "x"}))
            .await
            .expect("complete");
    }
    let elapsed = start.elapsed();
    println!(
        "claim-complete, direct loop:    {:>8.0} jobs/s (claim {:.0} us, complete {:.0} us)",
        rate(JOBS, elapsed),
        claim_time.as_secs_f64() * 1e6 / JOBS as f64,
        (elapsed - claim_time).as_secs_f64() * 1e6 / JOBS as f64
    );
}

/// Four worker processes' worth of connections on one file, contending for the lock.
async fn connections(dir: &std::path::Path) {
    let qp = open(dir, "procs.sqlite").await;
    qp.enqueue_many((0..JOBS).map(|i| NewJob::new(JobKind::INFER, payload(i))))
        .await
        .expect("enqueue_many");
    let shutdown = CancellationToken::new();
    let start = Instant::now();
    let mut runs = Vec::new();
    for _ in 0..4 {
        let q = open(dir, "procs.sqlite").await;
        let worker = Worker::new(
            q,
            Noop,
            WorkerConfig {
                slots: 1,
                kinds: Vec::new(),
                poll_interval: Duration::from_millis(5),
                owner: None,
            },
        );
        runs.push(tokio::spawn(worker.run(shutdown.clone())));
    }
    while qp.counts().await.expect("counts")[&JobState::Succeeded] as usize != JOBS {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let elapsed = start.elapsed();
    shutdown.cancel();
    for r in runs {
        r.await.expect("join").expect("worker");
    }
    println!(
        "claim-complete, 4 connections:  {:>8.0} jobs/s",
        rate(JOBS, elapsed)
    );
}

/// SQLite beside PostgreSQL (`pg`: a server is at hand), each worker on connections of its own.
async fn backends(dir: &std::path::Path, pg: bool) {
    println!("\nclaim-complete, each worker on its own connections ({JOBS} jobs):");
    println!("  workers      SQLite  PostgreSQL   (jobs/s)");
    let mut run = 0;
    for workers in [1, 4, 16] {
        run += 1;
        let sqlite = drain_apart(
            &Location::Sqlite(dir.join(format!("apart{run}.sqlite"))),
            workers,
        )
        .await;
        let postgres = match pg.then(audio2rig_pgtest::database).flatten() {
            Some(url) => format!(
                "{:>10.0}",
                drain_apart(&Location::Postgres(url), workers).await
            ),
            None => "   skipped".into(),
        };
        println!("  {workers:>7}  {sqlite:>10.0}  {postgres}");
    }
}

/// The wake-up latency on SQLite (polling) and, with `pg`, PostgreSQL (LISTEN/NOTIFY).
async fn wake_latencies(dir: &std::path::Path, pg: bool) {
    println!(
        "\nenqueue on one connection -> handler start in an idle worker on others (median, p95; 100 jobs):"
    );
    let (m, p) = wake_latency(
        &Location::Sqlite(dir.join("wake.sqlite")),
        100,
        Duration::from_millis(500),
    )
    .await;
    println!("  SQLite, polling every 500 ms:         {m:>7.1} ms  {p:>7.1} ms");
    if let Some(url) = pg.then(audio2rig_pgtest::database).flatten() {
        let (m, p) = wake_latency(&Location::Postgres(url), 100, Duration::from_secs(2)).await;
        println!("  PostgreSQL, LISTEN/NOTIFY (poll 2 s): {m:>7.1} ms  {p:>7.1} ms");
    }
}
