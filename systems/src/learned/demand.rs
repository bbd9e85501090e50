//! The demand CNN as the demand model, and the half-hourly maps it learns from.
//!
//! On each forecast update (the InferDemand stage, every `demand.update_min`) the CNN reads
//! the observed requests per cell of the last half-hour and of the one before, with the
//! calendar of now, and predicts the next half-hour per cell (the forward pass starts on
//! rayon's pool at the end of LoadRequests, [`DemandModel::prepare`], once the tick's
//! requests are observed, and runs beside Match and Move): that is the forecast
//! resource, which policies aggregate to their regions. Planning slots further ahead keep
//! the CNN's spatial pattern and take their level from the historical average: slot k is
//! the CNN map × (city-wide historical total of slot k) / (city-wide historical total of
//! the next half-hour). Until a run has observed two full half-hours the CNN has no input,
//! and the historical average answers.

use crate::error::SystemsError;
use movi_engine::clock::{Calendar, SimSeconds};
use movi_engine::config::SimConfig;
use movi_engine::demand::{DemandInput, DemandModel, HistoricalAverage, SLOT_S};
use movi_engine::grid::ServiceGrid;
use movi_engine::scenario::Scenario;
use movi_engine::trips::Trip;
use movi_models::checkpoint::Loaded;
use movi_models::demand_cnn::{DemandCnnModel, DemandSeries};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// The learned demand model.
#[derive(Debug)]
pub struct CnnDemand {
    model: Arc<DemandCnnModel>,
    history: HistoricalAverage,
    name: String,
    /// The CNN's next-half-hour map, and the tick it was computed for.
    cached: Option<(SimSeconds, Vec<f32>)>,
    /// The forward pass [`DemandModel::prepare`] started on the pool.
    started: Option<Arc<StartedPass>>,
}

/// A CNN forward pass started on the pool: its inputs, and its answer once computed (by
/// the pool's job, or by the forecast if the job has not begun). The job holds it weakly: a pass the
/// forecast has already computed or dropped (the job not having run, as in a sweep whose
/// other points keep every thread busy) is not run, and its inputs are not kept.
/// Whoever claims it first computes it, outside any lock: the forecast waits only for a
/// job that is computing (never for one queued behind the forecast's own work).
#[derive(Debug)]
struct StartedPass {
    input: PassInput,
    claimed: AtomicBool,
    map: OnceLock<Result<Vec<f32>, String>>,
}

/// The CNN's input: the last half-hour's and the one before's requests per cell, and the
/// calendar of the tick's end.
#[derive(Debug, Clone, PartialEq)]
struct PassInput {
    now: SimSeconds,
    last: Vec<f32>,
    before: Vec<f32>,
    calendar: [f32; 4],
}

impl PassInput {
    fn new(input: &DemandInput<'_>) -> Self {
        let now = input.clock.tick_end();
        PassInput {
            now,
            last: input.recent.iter().map(|&c| c as f32).collect(),
            before: input.previous.iter().map(|&c| c as f32).collect(),
            calendar: input.clock.calendar(now).cyclic(),
        }
    }

    /// The forward pass; a panic in it (a broken invariant) becomes its message, to be
    /// raised on the simulation's thread: unwinding out of a pool job aborts the process.
    fn run(&self, model: &DemandCnnModel) -> Result<Vec<f32>, String> {
        let pass = std::panic::AssertUnwindSafe(|| {
            model
                .predict(&self.last, &self.before, self.calendar)
                .map_err(|e| e.to_string())
        });
        std::panic::catch_unwind(pass).unwrap_or_else(|payload| {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".to_string());
            Err(format!("panicked: {message}"))
        })
    }
}

impl CnnDemand {
    /// Wraps a loaded checkpoint; its grid must be the scenario's and the forecast horizon
    /// the CNN's half-hour.
    pub fn new(
        loaded: Loaded,
        config: &SimConfig,
        scenario: &Scenario,
        history: HistoricalAverage,
    ) -> Result<Self, SystemsError> {
        let source = loaded.source.clone();
        let model = DemandCnnModel::from_loaded(loaded)?;
        model.sidecar.expect_grid(
            &source,
            scenario.grid.rows as usize,
            scenario.grid.cols as usize,
        )?;
        if config.demand.horizon_min as i64 * 60 != SLOT_S {
            return Err(SystemsError::Scenario(format!(
                "the demand CNN {} predicts half-hours; demand.horizon_min is {} (expected 30)",
                source.display(),
                config.demand.horizon_min
            )));
        }
        Ok(CnnDemand {
            model: Arc::new(model),
            history,
            name: format!("demand_cnn:{}", source.display()),
            cached: None,
            started: None,
        })
    }

    fn next_half_hour(&mut self, input: &DemandInput<'_>) -> Vec<f32> {
        let now = input.clock.tick_end();
        if let Some((at, map)) = &self.cached
            && *at == now
        {
            return map.clone();
        }
        let pass = PassInput::new(input);
        let answer = match self.started.take() {
            // The pass started for these inputs: computed here if its job has not
            // claimed it, else waited for (the job is computing it, or has).
            Some(started) if started.input == pass => {
                if started.claimed.swap(true, Ordering::AcqRel) {
                    started.map.wait();
                    match Arc::try_unwrap(started) {
                        Ok(s) => s.map.into_inner().expect("set before the wait returned"),
                        // The job may hold it for a moment (it has just set it).
                        Err(shared) => shared.map.wait().clone(),
                    }
                } else {
                    pass.run(&self.model)
                }
            }
            _ => pass.run(&self.model),
        };
        let map =
            answer.unwrap_or_else(|e| panic!("demand CNN forward pass at t = {now} s failed: {e}"));
        self.cached = Some((now, map.clone()));
        map
    }
}

impl DemandModel for CnnDemand {
    fn name(&self) -> &str {
        &self.name
    }

    /// Starts the CNN's forward pass on the pool (not on a pool of one thread: a job
    /// spawned from its only thread would run only once the forecast had computed it).
    fn prepare(&mut self, input: &DemandInput<'_>) {
        if input.clock.tick_end() < 2 * SLOT_S || rayon::current_num_threads() < 2 {
            return;
        }
        let started = Arc::new(StartedPass {
            input: PassInput::new(input),
            claimed: AtomicBool::new(false),
            map: OnceLock::new(),
        });
        let (model, job) = (self.model.clone(), Arc::downgrade(&started));
        rayon::spawn(move || {
            if let Some(pass) = job.upgrade()
                && !pass.claimed.swap(true, Ordering::AcqRel)
            {
                // `run` returns even where the pass panics, so a waiting forecast wakes.
                pass.map
                    .set(pass.input.run(&model))
                    .expect("only the claimant sets the answer");
            }
        });
        self.started = Some(started);
    }

    fn forecast(&mut self, input: &DemandInput<'_>) -> Vec<f32> {
        let now = input.clock.tick_end();
        // Two full half-hours observed, or the CNN sees empty maps.
        if now < 2 * SLOT_S {
            return self.history.forecast(input);
        }
        let cnn = self.next_half_hour(input);
        let total = |m: &[f32]| m.iter().map(|&v| v as f64).sum::<f64>();
        let scale = if input.from_s == now {
            input.horizon_s as f64 / SLOT_S as f64
        } else {
            let next = self.history.forecast(&DemandInput {
                from_s: now,
                horizon_s: SLOT_S,
                ..*input
            });
            let ahead = self.history.forecast(input);
            let (n, a) = (total(&next), total(&ahead));
            if n > 0.0 {
                a / n
            } else {
                input.horizon_s as f64 / SLOT_S as f64
            }
        };
        cnn.into_iter().map(|v| (v as f64 * scale) as f32).collect()
    }
}

/// Half-hourly request maps of `trips` (times relative to `start`) over `span`, from the
/// first half-hour boundary in it: the CNN's training data.
pub fn series(
    trips: &[Trip],
    start: chrono::NaiveDateTime,
    grid: &ServiceGrid,
    span: (SimSeconds, SimSeconds),
) -> DemandSeries {
    use chrono::Timelike;
    let into_slot = |t: SimSeconds| {
        let at = start + chrono::Duration::seconds(t);
        (at.minute() as i64 % 30) * 60 + at.second() as i64
    };
    let offset = into_slot(span.0);
    let first = if offset == 0 {
        span.0
    } else {
        span.0 + SLOT_S - offset
    };
    let n = ((span.1 - first).max(0) / SLOT_S) as usize;
    let cells = grid.len();
    let mut maps = vec![vec![0f32; cells]; n];
    for t in trips {
        if t.request_s < first {
            continue;
        }
        let k = ((t.request_s - first) / SLOT_S) as usize;
        if k >= n {
            continue;
        }
        if let Some(c) = grid.cell_of(t.origin) {
            maps[k][c as usize] += 1.0;
        }
    }
    let mut calendar = Vec::with_capacity(n);
    let mut slot_of_week = Vec::with_capacity(n);
    for k in 0..n {
        let cal = Calendar::of(start + chrono::Duration::seconds(first + k as i64 * SLOT_S));
        calendar.push(cal.cyclic());
        slot_of_week.push((cal.weekday * 48 + (cal.hour * 2.0).round() as u32 % 48) as u16);
    }
    DemandSeries {
        rows: grid.rows as usize,
        cols: grid.cols as usize,
        maps,
        calendar,
        slot_of_week,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::clock::SimClock;
    use std::time::{Duration, Instant};

    fn cnn(c: &SimConfig, s: &Scenario) -> CnnDemand {
        let loaded = crate::learned::builtin_for(crate::learned::builtin::DEMAND, s)
            .unwrap()
            .expect("the shipped CNN applies to the default city");
        let history = HistoricalAverage::from_trips(
            &s.history,
            c.start_time().unwrap(),
            &s.grid,
            s.history_span,
        );
        CnnDemand::new(loaded, c, s, history).unwrap()
    }

    fn wait_until(what: &str, done: impl Fn() -> bool) {
        let start = Instant::now();
        while !done() {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "{what}: not within 60 s"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// A pass started ahead (`prepare`) gives the forecast's bits whether its job has run
    /// or not, and one started for other counts is not used.
    #[test]
    fn a_pass_started_ahead_is_the_one_computed_at_the_forecast() {
        let c = SimConfig::default();
        let s = Scenario::synthetic(&c).unwrap();
        let mut clock = SimClock::new(c.start_time().unwrap(), 60, 6 * 3600, 0);
        clock.now = 3 * 3600;
        let cells = s.grid.len();
        let recent: Vec<u32> = (0..cells).map(|i| (i * 7 % 5) as u32).collect();
        let previous: Vec<u32> = (0..cells).map(|i| (i * 3 % 4) as u32).collect();
        let other: Vec<u32> = recent.iter().map(|&r| r + 1).collect();
        let input = |recent| DemandInput {
            clock: &clock,
            from_s: clock.tick_end(),
            horizon_s: SLOT_S,
            grid: &s.grid,
            recent,
            previous: &previous,
        };
        let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
        // A fresh model each time: a model keeps its tick's map.
        let direct = bits(cnn(&c, &s).forecast(&input(&recent)));
        let direct_other = bits(cnn(&c, &s).forecast(&input(&other)));
        assert_ne!(direct, direct_other, "the inputs must make a difference");
        let ran = |m: &CnnDemand| m.started.as_ref().is_some_and(|p| p.map.get().is_some());

        // The pool's other thread, idle, runs the job while this one sleeps.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let mut ahead = cnn(&c, &s);
            ahead.prepare(&input(&recent));
            wait_until("the started pass", || ran(&ahead));
            assert_eq!(bits(ahead.forecast(&input(&recent))), direct);

            let mut stale = cnn(&c, &s);
            stale.prepare(&input(&recent));
            wait_until("the started pass", || ran(&stale));
            assert_eq!(bits(stale.forecast(&input(&other))), direct_other);
        });

        // A job that has not begun when the forecast comes (as on a pool whose threads
        // are all busy): the forecast claims the pass and computes it, and the job, run
        // later, finds it gone.
        let mut unstarted = cnn(&c, &s);
        let pass = Arc::new(StartedPass {
            input: PassInput::new(&input(&recent)),
            claimed: AtomicBool::new(false),
            map: OnceLock::new(),
        });
        let job = Arc::downgrade(&pass);
        unstarted.started = Some(pass);
        assert_eq!(bits(unstarted.forecast(&input(&recent))), direct);
        assert!(job.upgrade().is_none());
    }
}
