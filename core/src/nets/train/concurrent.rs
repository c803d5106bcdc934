//! Networks that train side by side: the AudioNet members and KeyNet of a part each train on a
//! thread of their own (one network's steps are too small to keep a second core busy). Each job
//! owns its networks and draws only from its own generators, so the weights do not depend on how
//! the threads ran. Progress reaches the caller job by job, in the jobs' order, as if they had
//! run one after the other: the running job's events live, the others' once it finishes.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::Duration;

use super::{Net, Progress};
use crate::Result;
use crate::nets::bundle::FitReport;

/// One network's training, given where to report.
pub(super) type Job<'a, T> = Box<dyn FnOnce(&mut dyn Progress) -> Result<T> + Send + 'a>;

enum Event<T> {
    Start(String, Net, usize),
    Epoch(String, Net, usize, f64),
    Finish(String, Net, FitReport),
    Message(String),
    Done(Result<T>),
}

/// What a job reports to: the events go to the caller's thread; `stop` is the caller's answer.
struct Relay<'a, T> {
    job: usize,
    events: mpsc::Sender<(usize, Event<T>)>,
    stop: &'a AtomicBool,
}

impl<T> Relay<'_, T> {
    fn send(&self, event: Event<T>) {
        // The receiver lives until every job is done.
        let _ = self.events.send((self.job, event));
    }
}

impl<T> Progress for Relay<'_, T> {
    fn start(&mut self, part: &str, net: Net, epochs: usize) {
        self.send(Event::Start(part.to_string(), net, epochs));
    }
    fn epoch(&mut self, part: &str, net: Net, epoch: usize, train_loss: f64) {
        self.send(Event::Epoch(part.to_string(), net, epoch, train_loss));
    }
    fn finish(&mut self, part: &str, net: Net, report: &FitReport) {
        self.send(Event::Finish(part.to_string(), net, report.clone()));
    }
    fn message(&mut self, text: &str) {
        self.send(Event::Message(text.to_string()));
    }
    fn stop(&mut self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// Runs `jobs` on up to `workers` threads and returns their results in the jobs' order (the
/// first error in that order, once every job has ended). `progress.stop()` is asked while they
/// run and stops them all.
pub(super) fn run<T: Send>(
    jobs: Vec<Job<'_, T>>,
    workers: usize,
    progress: &mut dyn Progress,
) -> Result<Vec<T>> {
    let n = jobs.len();
    let queue = Mutex::new(jobs.into_iter().enumerate().collect::<VecDeque<_>>());
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel();
    let mut results: Vec<Option<Result<T>>> = (0..n).map(|_| None).collect();
    std::thread::scope(|scope| {
        for _ in 0..workers.clamp(1, n.max(1)) {
            let (queue, stop, tx) = (&queue, &stop, tx.clone());
            scope.spawn(move || {
                loop {
                    let next = queue.lock().map(|mut q| q.pop_front()).ok().flatten();
                    let Some((job, train)) = next else { break };
                    let mut relay = Relay {
                        job,
                        events: tx.clone(),
                        stop,
                    };
                    let result = train(&mut relay);
                    relay.send(Event::Done(result));
                }
            });
        }
        drop(tx);
        let mut pending: Vec<Vec<Event<T>>> = (0..n).map(|_| Vec::new()).collect();
        let mut current = 0;
        loop {
            match rx.recv_timeout(Duration::from_millis(200)) {
                Ok((job, event)) => pending[job].push(event),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if progress.stop() {
                stop.store(true, Ordering::Relaxed);
            }
            while current < n {
                let mut done = false;
                for event in pending[current].drain(..) {
                    match event {
                        Event::Start(part, net, epochs) => progress.start(&part, net, epochs),
                        Event::Epoch(part, net, epoch, loss) => {
                            progress.epoch(&part, net, epoch, loss)
                        }
                        Event::Finish(part, net, report) => progress.finish(&part, net, &report),
                        Event::Message(text) => progress.message(&text),
                        Event::Done(result) => {
                            results[current] = Some(result);
                            done = true;
                        }
                    }
                }
                if !done {
                    break;
                }
                current += 1;
            }
        }
    });
    results
        .into_iter()
        .map(|r| r.expect("every job sends Done before its worker takes the next one"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Error;

    #[derive(Default)]
    struct Recorder {
        events: Vec<String>,
        stop_after: Option<usize>,
    }

    impl Progress for Recorder {
        fn start(&mut self, part: &str, _net: Net, _epochs: usize) {
            self.events.push(format!("start {part}"));
        }
        fn epoch(&mut self, part: &str, _net: Net, epoch: usize, _loss: f64) {
            self.events.push(format!("{part} {epoch}"));
        }
        fn stop(&mut self) -> bool {
            self.stop_after.is_some_and(|n| self.events.len() >= n)
        }
    }

    fn job<'a>(name: &'a str, epochs: usize, sleep_ms: u64) -> Job<'a, String> {
        Box::new(move |p: &mut dyn Progress| {
            p.start(name, Net::AudioNet, epochs);
            for e in 1..=epochs {
                if p.stop() {
                    return Err(Error::Stopped(name.to_string()));
                }
                std::thread::sleep(Duration::from_millis(sleep_ms));
                p.epoch(name, Net::AudioNet, e, 0.0);
            }
            Ok(name.to_uppercase())
        })
    }

    #[test]
    fn jobs_report_in_their_order_and_return_in_it() {
        let mut rec = Recorder::default();
        // The second job finishes first; its events still come after the first job's.
        let jobs = vec![job("a", 3, 30), job("b", 2, 1), job("c", 2, 1)];
        let out = run(jobs, 2, &mut rec).unwrap();
        assert_eq!(out, vec!["A", "B", "C"]);
        assert_eq!(
            rec.events,
            [
                "start a", "a 1", "a 2", "a 3", "start b", "b 1", "b 2", "start c", "c 1", "c 2"
            ]
        );
    }

    #[test]
    fn stop_ends_every_job_and_the_error_comes_back() {
        let mut rec = Recorder {
            stop_after: Some(2),
            ..Recorder::default()
        };
        let jobs = vec![job("a", 1000, 5), job("b", 1000, 5)];
        match run(jobs, 2, &mut rec) {
            Err(Error::Stopped(what)) => assert_eq!(what, "a"),
            other => panic!("expected a stop, got {other:?}"),
        }
    }
}
