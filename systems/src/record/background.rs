//! The recorder resource: Record's books applied off the main thread.
//!
//! Record applies each tick's messages to the books (a ledger per vehicle, a row per open
//! request, the bins) and writes the rows they finish. Nothing else in the tick reads the
//! books, so the main thread hands the tick over and goes on: the ticks are applied on
//! rayon's pool, one at a time and in the order they were handed over, by whichever job
//! finds the books free (a job that finds them busy leaves its tick to the one holding
//! them, which looks at the queue again before it lets go). The same code applies the same
//! ticks in the same order, so the books and every row written are the same bytes as when
//! the main thread applied them itself — on one thread, which it still does (a pool of
//! one thread, or a queue already [`MAX_QUEUED`] ticks long: a sweep runs one point per
//! pool thread, and a point's jobs can wait behind the other points).
//!
//! Whoever reads the books (a snapshot, the stepping API's totals, the run's end) waits
//! for the queue to be applied first ([`Recorder::books`]). A tick whose rows could not be
//! written (or whose messages broke an invariant of the books: a panic, re-raised on the
//! main thread) stops the books; the main thread hears of it at the next tick's Record or
//! when it next reads them (a snapshot and the run's end apply the queue before they
//! look), so a failing run stops a tick or two later than when the main thread applied
//! its ticks itself, with the same error.
//!
//! Applying the books on the pool took Record off the main thread: at ten times the
//! paper's New York it was about a sixth of the main thread's samples (the open request
//! rows and the ledgers are random accesses out of cache), and the second core, which
//! straight-line runs leave idle, takes it.

use super::{Books, RecordOutcome, RunLabels, TickWork, TraceWriters, Writers};
use super::{RecorderState, Totals};
use bevy_ecs::prelude::Resource;
use movi_engine::clock::SimClock;
use movi_engine::{EngineError, Result};
use std::any::Any;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// How many ticks may wait for the pool before the main thread applies them itself.
const MAX_QUEUED: usize = 4;

/// Why the books stopped.
enum Failure {
    /// A table could not be written.
    Error(EngineError),
    /// Applying a tick panicked (a broken invariant): the payload, for the main thread.
    Panic(Box<dyn Any + Send>),
}

/// The books and what the pool's jobs share with the main thread.
struct Shared {
    /// `None` once the run's end took them.
    books: Mutex<Option<Books>>,
    /// Ticks handed over and not applied yet, oldest first.
    queue: Mutex<VecDeque<TickWork>>,
    /// Set with `failure`, read without a lock on every tick.
    failed: AtomicBool,
    failure: Mutex<Option<Failure>>,
}

impl Shared {
    fn lock_books(&self) -> MutexGuard<'_, Option<Books>> {
        // A tick's panic is caught inside the lock, so only a snapshot's save or restore
        // could poison it, and its panic goes on unwinding the main thread.
        self.books
            .lock()
            .expect("the books' lock is poisoned only by a panic the main thread raised")
    }

    fn pop(&self) -> Option<TickWork> {
        self.queue
            .lock()
            .expect("the queue's lock is never poisoned")
            .pop_front()
    }

    /// Applies every queued tick to `books` (the caller holds them), in order.
    fn apply_queued(&self, books: &mut Option<Books>) {
        while let Some(work) = self.pop() {
            let Some(b) = books.as_mut() else {
                return;
            };
            if self.failed.load(Ordering::Acquire) {
                // The books stopped: later ticks are dropped (the run is stopping).
                continue;
            }
            let applied = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| b.apply(work)));
            let failure = match applied {
                Ok(Ok(())) => continue,
                Ok(Err(e)) => Failure::Error(e),
                Err(payload) => Failure::Panic(payload),
            };
            *self
                .failure
                .lock()
                .expect("the failure's lock is never poisoned") = Some(failure);
            self.failed.store(true, Ordering::Release);
        }
    }

    /// A pool job: applies the queue if the books are free. Whoever holds them looks at
    /// the queue again after letting go, so no tick is left behind.
    fn apply_if_free(&self) {
        loop {
            let Ok(mut books) = self.books.try_lock() else {
                return;
            };
            self.apply_queued(&mut books);
            drop(books);
            if self
                .queue
                .lock()
                .expect("the queue's lock is never poisoned")
                .is_empty()
            {
                return;
            }
        }
    }
}

/// The recorder, a resource: the books (applied on rayon's pool) and the trace tables
/// (written by Record on the main thread: they read the world).
#[derive(Resource)]
pub struct Recorder {
    shared: Arc<Shared>,
    // A Mutex only to make the resource Sync (Parquet writers are Send, not Sync); every
    // access goes through `get_mut`, which never locks.
    trace: Option<Mutex<TraceWriters>>,
    start_ms: i64,
}

impl Recorder {
    /// A recorder for `fleet` vehicles, all idle at time 0.
    pub fn new(clock: &SimClock, fleet: usize, bin_s: i64, writers: Option<Writers>) -> Self {
        let (tables, trace) = match writers.map(Writers::split) {
            Some((tables, trace)) => (Some(tables), Some(Mutex::new(trace))),
            None => (None, None),
        };
        let books = Books::new(clock, fleet, bin_s, tables);
        Recorder {
            start_ms: books.start_ms,
            shared: Arc::new(Shared {
                books: Mutex::new(Some(books)),
                queue: Mutex::new(VecDeque::new()),
                failed: AtomicBool::new(false),
                failure: Mutex::new(None),
            }),
            trace,
        }
    }

    /// The run's start, Unix milliseconds.
    pub(super) fn start_ms(&self) -> i64 {
        self.start_ms
    }

    /// The trace tables, if the run writes files.
    pub(super) fn trace_mut(&mut self) -> Option<&mut TraceWriters> {
        self.trace.as_mut().map(|m| {
            m.get_mut()
                .expect("the trace's mutex is never locked, so never poisoned")
        })
    }

    /// Hands a tick to the books: applied on rayon's pool, or here on a pool of one thread
    /// (a job spawned from its only thread would wait until that thread blocks) or when
    /// [`MAX_QUEUED`] ticks are waiting already.
    pub(super) fn submit(&mut self, work: TickWork) {
        let queued = {
            let mut q = self
                .shared
                .queue
                .lock()
                .expect("the queue's lock is never poisoned");
            q.push_back(work);
            q.len()
        };
        if rayon::current_num_threads() < 2 || queued > MAX_QUEUED {
            drop(self.books());
        } else {
            let shared = self.shared.clone();
            rayon::spawn(move || shared.apply_if_free());
        }
    }

    /// The books with every tick handed over applied (waits for the pool's job if one is
    /// applying them).
    fn books(&self) -> MutexGuard<'_, Option<Books>> {
        let mut books = self.shared.lock_books();
        self.shared.apply_queued(&mut books);
        books
    }

    /// Why the books stopped, if they did: a table's error, taken once (a panic while
    /// applying a tick is re-raised here).
    pub(super) fn failure(&self) -> Option<EngineError> {
        if !self.shared.failed.load(Ordering::Acquire) {
            return None;
        }
        drop(self.books());
        let failure = self
            .shared
            .failure
            .lock()
            .expect("the failure's lock is never poisoned")
            .take();
        match failure {
            Some(Failure::Error(e)) => Some(e),
            Some(Failure::Panic(payload)) => std::panic::resume_unwind(payload),
            None => None,
        }
    }

    /// [`Recorder::failure`], and after it was taken, an error saying so: the books
    /// stopped, so neither a snapshot nor the run's end can be made of them.
    fn stopped(&self) -> Option<EngineError> {
        // Every tick handed over applied first: the last ones may fail now.
        drop(self.books());
        if !self.shared.failed.load(Ordering::Acquire) {
            return None;
        }
        Some(self.failure().unwrap_or_else(|| EngineError::Output {
            path: "the recorder".into(),
            message: "the books stopped at an earlier tick's error (reported then)".into(),
        }))
    }

    /// Totals so far.
    pub fn totals(&self) -> Totals {
        self.books()
            .as_ref()
            .map(|b| b.totals().clone())
            .unwrap_or_default()
    }

    /// The state a snapshot keeps (see [`Books::save_state`]); the trace tables are
    /// checkpointed too.
    pub fn save_state(&mut self) -> Result<RecorderState> {
        if let Some(e) = self.stopped() {
            return Err(e);
        }
        let trace = self.trace_mut().map(TraceWriters::checkpoint).transpose()?;
        self.books()
            .as_mut()
            .expect("the books live until the run's end")
            .save_state(trace)
    }

    /// Takes back a saved state (the writers were reopened at their marks when the
    /// simulation was built from the snapshot).
    pub fn restore_state(&mut self, s: RecorderState) -> Result<()> {
        self.books()
            .as_mut()
            .expect("the books live until the run's end")
            .restore_state(s)
    }

    /// Closes the ledger and the files at the end of the run and computes the summary.
    /// With `out_dir`, writes `summary.parquet` and (if `write_vehicles`) `vehicles.parquet`.
    pub fn finish(
        mut self,
        labels: &RunLabels,
        out_dir: Option<&Path>,
        write_vehicles: bool,
    ) -> Result<RecordOutcome> {
        if let Some(e) = self.stopped() {
            return Err(e);
        }
        let books = self
            .books()
            .take()
            .expect("the books live until the run's end");
        let trace = self.trace.take().map(|m| {
            m.into_inner()
                .expect("the trace's mutex is never locked, so never poisoned")
        });
        books.finish(trace, labels, out_dir, write_vehicles)
    }
}

/// A recorder dropped without [`Recorder::finish`] (a run stopped at an error) drops its
/// books here, with their tables (a table never finished removes its partial file), rather
/// than whenever the pool's last job for it happens to run.
impl Drop for Recorder {
    fn drop(&mut self) {
        self.shared
            .queue
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clear();
        self.shared
            .books
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
    }
}

#[cfg(test)]
mod tests {
    use super::super::TickEvents;
    use super::*;
    use movi_engine::events::{RejectReason, RequestRejected};
    use movi_engine::geo::Projection;

    fn recorder() -> Recorder {
        let start = chrono::NaiveDate::from_ymd_opt(2016, 6, 6)
            .unwrap()
            .and_hms_opt(4, 0, 0)
            .unwrap();
        Recorder::new(&SimClock::new(start, 60, 3600, 0), 3, 60, None)
    }

    fn tick(t_end: i64, events: TickEvents) -> TickWork {
        TickWork {
            events,
            t_end,
            end: 3600,
            projection: Projection::new(-73.98, 40.75),
            fleet_counts: None,
        }
    }

    fn pool(n: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    }

    /// A sweep's point can leave its jobs waiting behind the other points: the queue
    /// stays short, and the books still get every tick, in order.
    #[test]
    fn ticks_waiting_for_a_busy_pool_are_applied_here_past_the_bound() {
        pool(2).install(|| {
            let (release, wait) = std::sync::mpsc::channel::<()>();
            // Holds the pool's other thread until the ticks are handed over.
            rayon::spawn(move || {
                let _ = wait.recv();
            });
            std::thread::sleep(std::time::Duration::from_millis(50));
            let mut r = recorder();
            for k in 1..=20 {
                r.submit(tick(60 * k, TickEvents::default()));
                let queued = r.shared.queue.lock().unwrap().len();
                assert!(queued <= MAX_QUEUED, "{queued} ticks queued");
            }
            release.send(()).unwrap();
            let books = r.books();
            let b = books.as_ref().unwrap();
            assert_eq!(b.recorded_s, 1200.0);
            assert_eq!(b.timeseries_written, 20, "a bin a tick, every tick applied");
        });
    }

    /// A tick still queued when the run ends is applied before the end looks for a
    /// failure: its panic reaches the caller of `finish` (it was lost once: the end
    /// checked for a failure before it applied the queue).
    #[test]
    fn a_failure_in_the_last_queued_tick_reaches_the_runs_end() {
        let caught = pool(2).install(|| {
            let (release, wait) = std::sync::mpsc::channel::<()>();
            rayon::spawn(move || {
                let _ = wait.recv();
            });
            std::thread::sleep(std::time::Duration::from_millis(50));
            let mut r = recorder();
            r.submit(tick(60, rejected_unknown()));
            assert_eq!(r.shared.queue.lock().unwrap().len(), 1, "the tick waits");
            let labels = RunLabels {
                scenario: "test".into(),
                policy: "none".into(),
                seed: 0,
                parameters: Vec::new(),
                duration_min: 60,
                warmup_min: 0,
            };
            let ended = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                r.finish(&labels, None, false).map(|_| ())
            }));
            release.send(()).unwrap();
            ended
        });
        assert_the_unknown_rejection(caught.map(|_| ()), "the run's end");
    }

    /// That `caught` is the panic of applying [`rejected_unknown`].
    fn assert_the_unknown_rejection(caught: std::thread::Result<()>, at: &str) {
        let payload = caught.expect_err("the tick's panic was raised");
        let message = payload
            .downcast_ref::<String>()
            .cloned()
            .unwrap_or_default();
        assert!(
            message.contains("request 7 rejected but never arrived"),
            "{at}: {message}"
        );
    }

    /// A rejection of a request that never arrived: applying it breaks an invariant.
    fn rejected_unknown() -> TickEvents {
        TickEvents {
            rejected: vec![RequestRejected {
                request: 7,
                at_s: 10.0,
                reason: RejectReason::NoVehicleInRange,
            }],
            ..TickEvents::default()
        }
    }

    /// A tick that breaks the books' invariants panics where the books are applied; the
    /// main thread re-raises it (a panic on the pool would abort the process).
    #[test]
    fn a_panic_applying_a_tick_on_the_pool_is_raised_on_the_main_thread() {
        for threads in [1, 2] {
            let caught = pool(threads).install(|| {
                let mut r = recorder();
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    r.submit(tick(60, rejected_unknown()));
                    drop(r.books());
                    r.failure()
                }))
            });
            assert_the_unknown_rejection(caught.map(|_| ()), &format!("{threads} threads"));
        }
    }
}
