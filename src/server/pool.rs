//! The step pool: frames are decoded, stepped and encoded on a fixed set of threads fed by one
//! bounded queue, not on the async workers. The async side keeps reading sockets while frames
//! wait, so the queue's depth is what "in flight" means, and a frame that finds it full is
//! refused at once (`503 overloaded`) instead of waiting behind everyone else.

use std::future::Future;
use std::panic::AssertUnwindSafe;
use std::thread;

use crossbeam_channel::{bounded, Sender, TrySendError};
use tokio::sync::oneshot;
use tracing::error;

type Job = Box<dyn FnOnce() + Send>;

/// The queue was full.
#[derive(Debug, PartialEq, Eq)]
pub struct Full;

/// The job panicked (its thread survives; the panic is logged).
#[derive(Debug, PartialEq, Eq)]
pub struct Panicked;

pub struct StepPool {
    jobs: Sender<Job>,
}

impl StepPool {
    /// `threads` step threads; at most `queue` jobs wait for one.
    pub fn new(threads: usize, queue: usize) -> std::io::Result<StepPool> {
        let (jobs, inbox) = bounded::<Job>(queue);
        for i in 0..threads.max(1) {
            let inbox = inbox.clone();
            thread::Builder::new().name(format!("expectd-step-{i}")).spawn(move || {
                // Ends when the pool (the one sender) is dropped and the queue is drained.
                for job in inbox {
                    if std::panic::catch_unwind(AssertUnwindSafe(job)).is_err() {
                        error!("A step panicked.");
                    }
                }
            })?;
        }
        Ok(StepPool { jobs })
    }

    /// Queues `work`; `Err(Full)` at once when the queue is full, else its result when done.
    pub fn try_run<T, F>(&self, work: F) -> Result<impl Future<Output = Result<T, Panicked>>, Full>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let (done, result) = oneshot::channel();
        let job: Job = Box::new(move || {
            let _ = done.send(work());
        });
        match self.jobs.try_send(job) {
            Ok(()) => Ok(async move { result.await.map_err(|_| Panicked) }),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => Err(Full),
        }
    }

    /// Jobs waiting now.
    pub fn queued(&self) -> usize {
        self.jobs.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Barrier};

    #[tokio::test]
    async fn a_full_queue_refuses_at_once_and_a_panic_is_contained() {
        let pool = StepPool::new(1, 2).expect("pool");
        // Hold the one thread, fill the queue's two places, then one more is refused.
        let gate = Arc::new(Barrier::new(2));
        let (held, (started, running)) = (gate.clone(), std::sync::mpsc::channel());
        let first = pool
            .try_run(move || {
                let _ = started.send(());
                held.wait();
            })
            .expect("room");
        running.recv().expect("the first job runs");
        let queued: Vec<_> = (0..2).map(|i| pool.try_run(move || i).expect("room")).collect();
        assert!(pool.try_run(|| 9).is_err());
        gate.wait();
        first.await.expect("done");
        let mut got = Vec::new();
        for q in queued {
            got.push(q.await.expect("done"));
        }
        assert_eq!(got, [0, 1]);
        assert_eq!(pool.try_run(|| -> u8 { panic!("boom") }).expect("room").await, Err(Panicked));
        assert_eq!(pool.try_run(|| 5).expect("room").await, Ok(5), "the thread survives a panic");
    }
}
