//! Stage Record: metrics and output rows, from the tick's messages.
//!
//! Record is the only reader of the mechanics' messages and the only writer of result
//! files. It keeps, per vehicle, a ledger of time spent in each state (intervals clipped to
//! the measured window, split at tick boundaries so per-bin totals are exact), per request
//! a row that is written once its fate is sealed, and per time bin the counts behind
//! `timeseries.parquet`. Messages are sorted by time and id before they are applied, so
//! the results never depend on the order in which systems happened to write them.
//!
//! The system itself only copies the tick's messages out and writes the trace tables
//! (positions, dispatches, forecast: they read the world); the books are applied on
//! rayon's pool, tick after tick in order, while the main thread goes on
//! (`record/background.rs`: the same bytes as applying them in place).
//!
//! The paper's metrics, over requests made after the warm-up:
//! - reject rate = rejected / requests;
//! - wait = mean time from request to pickup over accepted requests;
//! - idle cruising = total empty driving time (to pickups and to dispatch targets) in the
//!   window / accepted requests;
//! - utilisation = a vehicle's occupied time in the window / the window's length
//!   (mean and minimum over vehicles).

mod background;
mod pending;
mod state;
mod trace;

use crate::resources::{RunFault, Space, VehicleEntities};
pub use background::Recorder;
use bevy_ecs::prelude::*;
use movi_engine::Result;
use movi_engine::clock::SimClock;
use movi_engine::components::{Position, RequestId, VehicleStatus};
use movi_engine::config::{OutputConfig, VehicleStateKind};
use movi_engine::demand::DemandMaps;
use movi_engine::events::{
    DispatchCommandsDropped, PassengerDroppedOff, PassengerPickedUp, RejectReason, RequestArrived,
    RequestAssigned, RequestRejected, VehicleDispatched, VehicleStateChanged,
};
use movi_engine::geo::Projection;
use movi_engine::output::{RequestRow, SummaryRow, Table, TableWriter, TimeseriesRow, VehicleRow};
use pending::PendingRows;
pub use state::{OutputMode, RecorderState, WritersMark};
use std::path::Path;
pub use trace::TraceWriters;

/// The open output files.
pub struct Writers {
    timeseries: TableWriter<TimeseriesRow>,
    requests: Option<TableWriter<RequestRow>>,
    trace: TraceWriters,
}

impl Writers {
    /// Opens the streaming tables `output` asks for in `dir` as `mode` says; `cell_zone`
    /// (taxi zone per grid cell) and `policy` label the dispatch rows.
    pub fn create(
        dir: &Path,
        output: &OutputConfig,
        cell_zone: Option<Vec<u32>>,
        policy: &str,
        mode: &OutputMode,
    ) -> Result<Self> {
        Ok(Writers {
            timeseries: mode
                .open(dir, true, |m| Some(m.timeseries))?
                .expect("wanted"),
            requests: mode.open(dir, output.requests, |m| m.requests)?,
            trace: TraceWriters::create(dir, output, cell_zone, policy, mode)?,
        })
    }

    /// The books' tables and the trace's (which stay where the world is read).
    fn split(self) -> (BookTables, TraceWriters) {
        (
            BookTables {
                timeseries: self.timeseries,
                requests: self.requests,
            },
            self.trace,
        )
    }
}

#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct Bin {
    start_s: i64,
    requests: u64,
    accepted: u64,
    rejected: u64,
    wait_sum_s: f64,
    cruising_s: f64,
    dispatches: u64,
}

/// Totals over the measured window.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Totals {
    /// Requests made in the window.
    pub requests: u64,
    /// Of which matched.
    pub accepted: u64,
    /// Rejected, no vehicle in range.
    pub rejected_no_vehicle: u64,
    /// Rejected, pickup ETA too long.
    pub rejected_pickup_eta: u64,
    /// Sum of waits of accepted requests, s.
    pub wait_sum_s: f64,
    /// Dispatch orders carried out.
    pub dispatches: u64,
    /// Policy commands dropped.
    pub invalid_commands: u64,
}

/// One vehicle's times in its states, trips and dispatches, in one cache line: a state
/// change reads and writes it at a random place among the fleet's, and as three arrays
/// (since, times, counts) it was three cache misses at ten times the paper's fleet.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(align(64))]
struct Ledger {
    /// Where the vehicle's open interval in its state begins: its last change, or for a
    /// cruising vehicle the last bin's end. Intervals are closed when they end and, while
    /// cruising (the bins' cruising seconds), at each bin's end; the rest stay open until
    /// the run's end. Closing every vehicle's interval every tick was 6 % of New York at
    /// ten times the paper's fleet (a pass over the whole ledger).
    since: f64,
    /// Seconds in each state within the window, by [`VehicleStateKind::index`].
    time_in: [f64; 4],
    /// Pickups within the window.
    trips: u64,
    /// Dispatch orders within the window.
    dispatches: u64,
}

/// The books: the ledgers, the open request rows, the bins and the tables written from
/// them. Kept behind [`Recorder`], which applies each tick to them on rayon's pool.
pub(crate) struct Books {
    window: (f64, f64),
    bin_s: i64,
    start_ms: i64,
    /// Each vehicle's state, by id (apart from its ledger: the bins count and scan it).
    state: Vec<VehicleStateKind>,
    /// Each vehicle's ledger, by id.
    ledger: Vec<Ledger>,
    /// The end of the last tick recorded, to which [`Books::finish`] closes the open
    /// intervals.
    recorded_s: f64,
    /// Rows of requests not finished yet. Hashed: a BTreeMap's inserts and removals grew
    /// 27-32x from 1x to 10x the paper's city (perf), and nothing iterates it in key order
    /// (the end of the run and a snapshot sort what they take by request id).
    pending: PendingRows,
    totals: Totals,
    bin: Bin,
    tables: Option<BookTables>,
    requests_written: u64,
    timeseries_written: u64,
}

/// The tables the books write (the trace tables are written where the world is read).
struct BookTables {
    timeseries: TableWriter<TimeseriesRow>,
    requests: Option<TableWriter<RequestRow>>,
}

impl Books {
    /// Books for `fleet` vehicles, all idle at time 0.
    fn new(clock: &SimClock, fleet: usize, bin_s: i64, tables: Option<BookTables>) -> Self {
        Books {
            window: (clock.warmup_end as f64, clock.end as f64),
            bin_s,
            start_ms: clock.start.and_utc().timestamp_millis(),
            state: vec![VehicleStateKind::Idle; fleet],
            ledger: vec![Ledger::default(); fleet],
            recorded_s: 0.0,
            pending: PendingRows::default(),
            totals: Totals::default(),
            bin: Bin::default(),
            tables,
            requests_written: 0,
            timeseries_written: 0,
        }
    }

    /// Totals so far.
    pub fn totals(&self) -> &Totals {
        &self.totals
    }

    fn in_window(&self, t: f64) -> bool {
        t >= self.window.0 && t < self.window.1
    }

    /// Adds `[since, to]` in the vehicle's current state to its ledger and the bin.
    fn close_interval(&mut self, v: usize, to: f64) {
        let state = self.state[v];
        let ledger = &mut self.ledger[v];
        let (a, b) = (ledger.since.max(self.window.0), to.min(self.window.1));
        if b > a {
            ledger.time_in[state.index()] += b - a;
            if state.is_cruising() {
                self.bin.cruising_s += b - a;
            }
        }
        ledger.since = to;
    }

    fn state_changed(&mut self, e: &VehicleStateChanged) {
        let v = e.vehicle as usize;
        assert_eq!(
            self.state[v], e.from,
            "vehicle {} changed state from {:?} at {} s but the ledger has it {:?}",
            e.vehicle, e.from, e.at_s, self.state[v]
        );
        assert!(
            e.at_s >= self.ledger[v].since,
            "vehicle {} changed state at {} s, before its last change at {} s",
            e.vehicle,
            e.at_s,
            self.ledger[v].since
        );
        self.close_interval(v, e.at_s);
        self.state[v] = e.to;
    }

    fn pending_row(&mut self, id: RequestId) -> &mut RequestRow {
        self.pending
            .get_mut(id)
            .unwrap_or_else(|| panic!("request {id} has an event but never arrived"))
    }

    fn push_requests(&mut self, mut rows: Vec<RequestRow>) -> Result<()> {
        rows.sort_by_key(|r| r.request_id);
        self.requests_written += rows.len() as u64;
        if let Some(w) = self.tables.as_mut().and_then(|w| w.requests.as_mut()) {
            for r in rows {
                w.push(r)?;
            }
        }
        Ok(())
    }

    fn emit_bin(&mut self, end_s: i64, counts: [u32; 4]) -> Result<()> {
        let b = std::mem::take(&mut self.bin);
        let row = TimeseriesRow {
            bin_start_s: b.start_s,
            time_ms: self.start_ms + b.start_s * 1000,
            in_window: (b.start_s as f64) >= self.window.0,
            requests: b.requests,
            accepted: b.accepted,
            rejected: b.rejected,
            mean_wait_s: (b.accepted > 0).then(|| b.wait_sum_s / b.accepted as f64),
            idle_cruising_s: b.cruising_s,
            dispatches: b.dispatches,
            idle: counts[VehicleStateKind::Idle.index()],
            dispatched: counts[VehicleStateKind::Dispatched.index()],
            en_route: counts[VehicleStateKind::EnRoute.index()],
            occupied: counts[VehicleStateKind::Occupied.index()],
        };
        self.bin.start_s = end_s;
        self.timeseries_written += 1;
        if let Some(w) = self.tables.as_mut() {
            w.timeseries.push(row)?;
        }
        Ok(())
    }
}

/// Everything the tick's messages said, gathered for sorting.
#[derive(Default)]
struct TickEvents {
    arrived: Vec<RequestArrived>,
    assigned: Vec<RequestAssigned>,
    rejected: Vec<RequestRejected>,
    picked_up: Vec<PassengerPickedUp>,
    dropped_off: Vec<PassengerDroppedOff>,
    dispatched: Vec<VehicleDispatched>,
    changed: Vec<VehicleStateChanged>,
    invalid: u64,
}

/// The readers of every mechanics message.
#[derive(bevy_ecs::system::SystemParam)]
pub struct EventReaders<'w, 's> {
    arrived: MessageReader<'w, 's, RequestArrived>,
    assigned: MessageReader<'w, 's, RequestAssigned>,
    rejected: MessageReader<'w, 's, RequestRejected>,
    picked_up: MessageReader<'w, 's, PassengerPickedUp>,
    dropped_off: MessageReader<'w, 's, PassengerDroppedOff>,
    dispatched: MessageReader<'w, 's, VehicleDispatched>,
    changed: MessageReader<'w, 's, VehicleStateChanged>,
    invalid: MessageReader<'w, 's, DispatchCommandsDropped>,
}

impl EventReaders<'_, '_> {
    /// The tick's messages, copied out in the order they were written, but for the
    /// dispatch orders: sorted by time, then vehicle, here (the trace writes them on the
    /// main thread; [`TickEvents::sort`] sorts the rest where the books are applied).
    fn drain(&mut self) -> TickEvents {
        let mut e = TickEvents {
            arrived: self.arrived.read().copied().collect(),
            assigned: self.assigned.read().copied().collect(),
            rejected: self.rejected.read().copied().collect(),
            picked_up: self.picked_up.read().copied().collect(),
            dropped_off: self.dropped_off.read().copied().collect(),
            dispatched: self.dispatched.read().copied().collect(),
            changed: self.changed.read().copied().collect(),
            invalid: self.invalid.read().map(|d| d.count as u64).sum(),
        };
        e.dispatched
            .sort_by(|a, b| a.at_s.total_cmp(&b.at_s).then(a.vehicle.cmp(&b.vehicle)));
        e
    }
}

impl TickEvents {
    /// Sorts every other kind of message by time and id ([`EventReaders::drain`] sorted
    /// the dispatch orders), so that what they are applied in never depends on the order
    /// systems wrote them in.
    fn sort(&mut self) {
        let e = self;
        e.arrived.sort_by_key(|x| (x.trip.request_s, x.trip.id));
        e.assigned.sort_by_key(|x| x.request);
        e.rejected.sort_by_key(|x| x.request);
        e.picked_up.sort_by_key(|x| x.request);
        e.dropped_off.sort_by_key(|x| x.request);
        // Stable: a vehicle's changes at one instant keep the order they happened in.
        e.changed
            .sort_by(|a, b| a.at_s.total_cmp(&b.at_s).then(a.vehicle.cmp(&b.vehicle)));
    }
}

/// One tick for the books: its messages and what they need to know of the tick.
pub(crate) struct TickWork {
    events: TickEvents,
    /// The tick's end, clamped to the run's.
    t_end: i64,
    /// The run's end.
    end: i64,
    projection: Projection,
    /// The fleet's states counted from the world (debug builds: the books' own counts are
    /// checked against them at a bin's end).
    fleet_counts: Option<[u32; 4]>,
}

/// Writes the tick's trace rows (they read the world) and hands its messages to the
/// books ([`Recorder::submit`]: applied on rayon's pool, in tick order).
#[allow(clippy::too_many_arguments)]
pub fn record(
    clock: Res<SimClock>,
    space: Res<Space>,
    mut recorder: ResMut<Recorder>,
    mut fault: ResMut<RunFault>,
    mut readers: EventReaders,
    ids: Res<VehicleEntities>,
    vehicles: Query<(&Position, &VehicleStatus)>,
    maps: Res<DemandMaps>,
) {
    let events = readers.drain();
    let t_end = clock.tick_end().min(clock.end);
    let start_ms = recorder.start_ms();
    let mut written = Ok(());
    if let Some(trace) = recorder.trace_mut() {
        written = trace.write_dispatches(&events.dispatched, start_ms, &space);
        if written.is_ok() && trace.positions_due(t_end) {
            written = trace.write_positions(t_end, start_ms, &space, &ids, &vehicles);
        }
        if written.is_ok() {
            written = trace.write_forecast(clock.tick_end(), start_ms, &space, &maps);
        }
    }
    // Debug builds check the books' state counts against the fleet's at each bin's end
    // (which the books know): counted here every tick, where the fleet is.
    let fleet_counts =
        cfg!(debug_assertions).then(|| state_counts(vehicles.iter().map(|(_, s)| s.state)));
    // The books take the tick even if a trace table failed (as they did when the trace
    // was written after them).
    recorder.submit(TickWork {
        events,
        t_end,
        end: clock.end,
        projection: space.projection,
        fleet_counts,
    });
    if let Err(e) = written {
        fault.raise(e);
    }
    if let Some(e) = recorder.failure() {
        fault.raise(e);
    }
}

impl Books {
    /// Applies a tick's messages to the metrics and writes the rows they finish.
    fn apply(&mut self, work: TickWork) -> Result<()> {
        let TickWork {
            mut events,
            t_end,
            end,
            projection: proj,
            fleet_counts,
        } = work;
        events.sort();
        let rec = self;
        for a in &events.arrived {
            let t = a.trip;
            let in_window = rec.in_window(t.request_s as f64);
            let (olon, olat) = proj.to_lonlat(t.origin);
            let (dlon, dlat) = proj.to_lonlat(t.dest);
            rec.pending.insert(
                t.id,
                RequestRow {
                    request_id: t.id,
                    request_s: t.request_s,
                    request_time_ms: rec.start_ms + t.request_s * 1000,
                    in_window,
                    origin_lon: olon,
                    origin_lat: olat,
                    dest_lon: dlon,
                    dest_lat: dlat,
                    origin_cell: a.origin_cell,
                    dest_cell: a.dest_cell,
                    ride_duration_s: t.duration_s as f64,
                    ride_distance_m: t.distance_m as f64,
                    status: "accepted",
                    reject_reason: None,
                    vehicle_id: None,
                    pickup_distance_m: None,
                    wait_s: None,
                    pickup_s: None,
                    dropoff_s: None,
                },
            );
            rec.bin.requests += 1;
            if in_window {
                rec.totals.requests += 1;
            }
        }
        let mut finished = Vec::new();
        for r in &events.rejected {
            let mut row = rec
                .pending
                .remove(r.request)
                .unwrap_or_else(|| panic!("request {} rejected but never arrived", r.request));
            row.status = "rejected";
            row.reject_reason = Some(r.reason.as_str());
            rec.bin.rejected += 1;
            if row.in_window {
                match r.reason {
                    RejectReason::NoVehicleInRange => rec.totals.rejected_no_vehicle += 1,
                    RejectReason::PickupTooFar => rec.totals.rejected_pickup_eta += 1,
                }
            }
            finished.push(row);
        }
        for a in &events.assigned {
            let wait = a.pickup_s - a.at_s;
            let row = rec.pending_row(a.request);
            assert!(
                row.vehicle_id.is_none(),
                "request {} assigned twice (vehicles {:?} and {})",
                a.request,
                row.vehicle_id,
                a.vehicle
            );
            row.vehicle_id = Some(a.vehicle);
            row.wait_s = Some(wait);
            row.pickup_s = Some(a.pickup_s);
            row.pickup_distance_m = Some(a.pickup_distance_m as f64);
            let in_window = row.in_window;
            rec.bin.accepted += 1;
            rec.bin.wait_sum_s += wait;
            if in_window {
                rec.totals.accepted += 1;
                rec.totals.wait_sum_s += wait;
            }
        }
        for p in &events.picked_up {
            let row = rec.pending_row(p.request);
            assert_eq!(
                row.vehicle_id,
                Some(p.vehicle),
                "request {} picked up by the wrong vehicle",
                p.request
            );
            row.pickup_s = Some(p.at_s);
            if rec.in_window(p.at_s) {
                rec.ledger[p.vehicle as usize].trips += 1;
            }
        }
        for d in &events.dropped_off {
            let mut row = rec
                .pending
                .remove(d.request)
                .unwrap_or_else(|| panic!("request {} dropped off but never arrived", d.request));
            row.dropoff_s = Some(d.at_s);
            finished.push(row);
        }
        for d in &events.dispatched {
            rec.bin.dispatches += 1;
            if rec.in_window(d.at_s) {
                rec.totals.dispatches += 1;
                rec.ledger[d.vehicle as usize].dispatches += 1;
            }
        }
        // Dispatch runs only inside the window, so every dropped command counts.
        rec.totals.invalid_commands += events.invalid;
        for c in &events.changed {
            rec.state_changed(c);
        }
        rec.recorded_s = t_end as f64;
        let bin_ends = (t_end - rec.bin.start_s) >= rec.bin_s || t_end >= end;
        if bin_ends {
            // The bin's cruising seconds are complete once the cruising vehicles' intervals
            // are closed at its end (the others' are closed by `finish`).
            for v in 0..rec.state.len() {
                if rec.state[v].is_cruising() {
                    rec.close_interval(v, t_end as f64);
                }
            }
        }
        rec.push_requests(finished)?;
        if bin_ends {
            // From the ledger (kept by the state changes above), not the fleet: with a bin a
            // tick long the fleet's statuses were read every tick (2 % of ten times the
            // paper's New York). Only debug builds count the fleet, to check the ledger.
            let counts = state_counts(rec.state.iter().copied());
            if let Some(fleet) = fleet_counts {
                assert_eq!(counts, fleet, "the state ledger disagrees with the fleet");
            }
            rec.emit_bin(t_end, counts)?;
        }
        Ok(())
    }
}

/// How many vehicles are in each state, by [`VehicleStateKind::index`].
fn state_counts(states: impl Iterator<Item = VehicleStateKind>) -> [u32; 4] {
    let mut counts = [0u32; 4];
    for s in states {
        counts[s.index()] += 1;
    }
    counts
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct RecordOutcome {
    /// The summary row (also written).
    pub summary: SummaryRow,
    /// Per-vehicle rows (also written).
    pub vehicles: Vec<VehicleRow>,
    /// `(file name, rows)` of every table written.
    pub tables: Vec<(&'static str, u64)>,
}

/// Identity of the run, for the summary row.
#[derive(Debug, Clone)]
pub struct RunLabels {
    /// Scenario name.
    pub scenario: String,
    /// Policy name.
    pub policy: String,
    /// Root seed.
    pub seed: u64,
    /// Policy parameters by name.
    pub parameters: Vec<(&'static str, f64)>,
    /// Simulated minutes.
    pub duration_min: u32,
    /// Warm-up minutes.
    pub warmup_min: u32,
}

impl Books {
    /// Closes the ledger and the files (`trace`'s too) at the end of the run and computes
    /// the summary. With `out_dir`, writes `summary.parquet` and (if `write_vehicles`)
    /// `vehicles.parquet`.
    fn finish(
        mut self,
        trace: Option<TraceWriters>,
        labels: &RunLabels,
        out_dir: Option<&Path>,
        write_vehicles: bool,
    ) -> Result<RecordOutcome> {
        let rest: Vec<RequestRow> = std::mem::take(&mut self.pending).into_values().collect();
        self.push_requests(rest)?;
        // Every open interval, to the run's end or to where it stopped.
        for v in 0..self.state.len() {
            self.close_interval(v, self.recorded_s);
        }
        let span = self.window.1 - self.window.0;
        let vehicles: Vec<VehicleRow> = (0..self.state.len())
            .map(|v| {
                let l = self.ledger[v];
                let t = l.time_in;
                let occ = t[VehicleStateKind::Occupied.index()];
                let en = t[VehicleStateKind::EnRoute.index()];
                let dis = t[VehicleStateKind::Dispatched.index()];
                VehicleRow {
                    vehicle_id: v as u32,
                    occupied_s: occ,
                    en_route_s: en,
                    dispatched_s: dis,
                    idle_s: t[VehicleStateKind::Idle.index()],
                    idle_cruising_s: en + dis,
                    trips: l.trips,
                    dispatches: l.dispatches,
                    utilisation: occ / span,
                }
            })
            .collect();
        let tot = &self.totals;
        let rejected = tot.rejected_no_vehicle + tot.rejected_pickup_eta;
        let cruising: f64 = vehicles.iter().map(|v| v.idle_cruising_s).sum();
        let n = vehicles.len() as f64;
        let param = |name: &str| {
            labels
                .parameters
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| *v)
        };
        let summary = SummaryRow {
            scenario: labels.scenario.clone(),
            policy: labels.policy.clone(),
            seed: labels.seed,
            fleet_size: vehicles.len() as u32,
            lambda: param("lambda"),
            horizon: param("horizon").map(|h| h as u32),
            start_ms: self.start_ms,
            duration_min: labels.duration_min,
            warmup_min: labels.warmup_min,
            requests: tot.requests,
            accepted: tot.accepted,
            rejected,
            rejected_no_vehicle: tot.rejected_no_vehicle,
            rejected_pickup_eta: tot.rejected_pickup_eta,
            reject_rate: (tot.requests > 0).then(|| rejected as f64 / tot.requests as f64),
            mean_wait_s: (tot.accepted > 0).then(|| tot.wait_sum_s / tot.accepted as f64),
            idle_cruising_s_per_accepted: (tot.accepted > 0)
                .then(|| cruising / tot.accepted as f64),
            utilisation_mean: vehicles.iter().map(|v| v.utilisation).sum::<f64>() / n,
            utilisation_min: vehicles
                .iter()
                .map(|v| v.utilisation)
                .fold(f64::INFINITY, f64::min),
            dispatches: tot.dispatches,
            invalid_commands: tot.invalid_commands,
        };
        let mut tables = vec![(TimeseriesRow::FILE, self.timeseries_written)];
        if let Some(w) = self.tables.take() {
            w.timeseries.finish()?;
            if let Some(r) = w.requests {
                r.finish()?;
                tables.push((RequestRow::FILE, self.requests_written));
            }
        }
        if let Some(t) = trace {
            tables.extend(t.finish()?);
        }
        if let Some(dir) = out_dir {
            movi_engine::output::write_table(dir, vec![summary.clone()])?;
            tables.push((SummaryRow::FILE, 1));
            if write_vehicles {
                movi_engine::output::write_table(dir, vehicles.clone())?;
                tables.push((VehicleRow::FILE, vehicles.len() as u64));
            }
        } else {
            tables.clear();
        }
        Ok(RecordOutcome {
            summary,
            vehicles,
            tables,
        })
    }
}
