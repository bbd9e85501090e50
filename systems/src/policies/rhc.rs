//! Receding-horizon control (RHC): the paper's Section III and Algorithm 1.
//!
//! Every dispatch cycle Δt (`dispatch.cycle_min`, default 15 min) the policy solves, with
//! microlp, the linear program of the paper's Proposition over T slots (`dispatch.horizon`,
//! default 3; the plan covers slots t0..=t0+T) and executes only the first slot's
//! dispatches.
//!
//! **Inputs.** x₀ᵢ: idle vehicles per region now. Oₜᵢ: busy vehicles (en route, occupied,
//! dispatched) that become idle in region i during slot t − 1, from their known drop-off
//! (or target) and time. w̄ₜᵢ: forecast requests per region and slot. τᵢⱼ: region travel
//! times (free-flow table × the scenario's hour-of-day congestion), in minutes.
//! P(d|o): destination shares by origin and hour of week, from training trips.
//!
//! **The LP.** Variables uₜᵢⱼ ≥ 0 (dispatches, only to the `rhc.max_neighbours` nearest
//! regions with τᵢⱼ ≤ Δt, and at t = 0 only from regions with idle vehicles), sₜᵢ ∈ [0, w̄ₜᵢ]
//! (served requests: the paper's min(x, w̄), linearised — maximising λ·s makes s equal
//! the smaller of demand and supply), xₜᵢ ≥ 0 for t ≥ 1. Maximise
//! Σₜ γᵗ (λ Σᵢ sₜᵢ − Σᵢⱼ τᵢⱼ uₜᵢⱼ), which equals the paper's Σₜ γᵗ rₜ up to a constant, since
//! −λ min(x − w̄, 0) = λ (w̄ − s). Subject to
//! - Σⱼ uₜᵢⱼ + sₜᵢ ≤ xₜᵢ (vehicles sent away are not available in the slot; Σⱼ uₜᵢⱼ ≤ xₜᵢ
//!   is implied);
//! - the supply dynamics of the paper's Lemma,
//!   xₜ₊₁,ᵢ = xₜᵢ − Σⱼ uₜᵢⱼ − sₜᵢ + Σⱼ uₜⱼᵢ + Oₜ₊₁,ᵢ + Σ_{t'≤t} Σⱼ 1(⌊τⱼᵢ/Δt⌋ = t − t') P(i|j) sₜ'ⱼ:
//!   leftovers, dispatches in, drop-offs of vehicles busy now, and drop-offs of the
//!   trips the LP itself serves (shares below `rhc.min_share` left out).
//!
//! **Execution.** u₀ is rounded to whole vehicles per source region by largest remainder
//! (the region's total rounded, capped at its idle vehicles), and the vehicles are chosen
//! and placed by the shared η rule ([`crate::placement`]). A solve that fails, is
//! infeasible or hits `rhc.time_limit_s` dispatches nothing that cycle; every solve is
//! logged to `rhc_solves.parquet`.
//!
//! **Regions.** Taxi zones on prepared scenarios, grid regions of
//! `rhc.grid_region_cells` cells (1.5 km) on the synthetic city; travel times from a
//! region-to-region Dijkstra table built when the policy is.

use super::PolicyBuildError;
use crate::placement::{IdleByCell, MismatchMap, grid_region_cells, place_moves};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray, UInt64Array};
use chrono::{Datelike, Duration, NaiveDateTime, Timelike};
use glam::Vec2;
use microlp::{ComparisonOp, LinearExpr, OptimizationDirection, Problem, Variable};
use movi_engine::clock::SimClock;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::grid::{CellId, RegionGrid, ServiceGrid};
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use movi_engine::scenario::Scenario;
use movi_engine::tables::TravelTable;
use movi_engine::travel_time::interpolate_hourly;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

/// One LP solve, as logged.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolveRecord {
    /// Decision time, seconds since the run's start.
    pub at_s: i64,
    /// LP variables.
    pub variables: u64,
    /// LP constraints.
    pub constraints: u64,
    /// Objective value, if solved.
    pub objective: Option<f64>,
    /// Wall-clock seconds of build + solve (a timing: not reproducible).
    pub solve_seconds: f64,
    /// Vehicles dispatched after rounding and placement.
    pub dispatched: u64,
    /// `optimal`, `time_limit`, or the solver's error.
    pub status: String,
}

/// A problem instance, independent of the simulation (so that it can be tested and
/// benchmarked on its own).
#[derive(Debug, Clone)]
pub struct RhcInstance {
    /// Idle vehicles per region now.
    pub x0: Vec<f64>,
    /// `arrivals[t][i]`: busy vehicles idle again in region i from slot t (t ≥ 1).
    pub arrivals: Vec<Vec<f64>>,
    /// `demand[t][i]`: forecast requests.
    pub demand: Vec<Vec<f64>>,
    /// Travel minutes, row-major M × M.
    pub tau_min: Vec<f64>,
    /// Allowed dispatch targets per region.
    pub neighbours: Vec<Vec<usize>>,
    /// `shares[t][j]`: (destination i, P(i|j)) for trips starting in slot t.
    pub shares: Vec<Vec<Vec<(usize, f64)>>>,
    /// Slot length, minutes.
    pub slot_min: f64,
    /// Reject penalty λ (minutes of cruising one served request is worth).
    pub lambda: f64,
    /// Discount per slot.
    pub gamma: f64,
}

/// The LP's answer.
#[derive(Debug, Clone)]
pub struct RhcSolution {
    /// First-slot dispatches `(from, to, vehicles)`, continuous.
    pub u0: Vec<(usize, usize, f64)>,
    /// Objective value.
    pub objective: f64,
    /// Variables and constraints.
    pub size: (usize, usize),
}

impl RhcInstance {
    /// Number of regions.
    pub fn regions(&self) -> usize {
        self.x0.len()
    }

    /// Builds and solves the LP.
    // Slot and region indices address several parallel tables at once; iterators would
    // hide which table a number belongs to.
    #[allow(clippy::needless_range_loop)]
    pub fn solve(&self, time_limit_s: Option<f64>) -> Result<RhcSolution, String> {
        let m = self.regions();
        let t_n = self.demand.len();
        let mut p = Problem::new(OptimizationDirection::Maximize);
        if let Some(t) = time_limit_s {
            p.set_time_limit(std::time::Duration::from_secs_f64(t));
        }
        let mut n_vars = 0usize;
        let mut n_cons = 0usize;
        let mut add = |p: &mut Problem, c: f64, lo: f64, hi: f64| {
            n_vars += 1;
            p.add_var(c, (lo, hi))
        };
        // u[t] = list of (i, j, var)
        let mut u: Vec<Vec<(usize, usize, Variable)>> = Vec::with_capacity(t_n);
        let mut s: Vec<Vec<Option<Variable>>> = Vec::with_capacity(t_n);
        let mut x: Vec<Vec<Option<Variable>>> = vec![vec![None; m]];
        for t in 0..t_n {
            let disc = self.gamma.powi(t as i32);
            let mut ut = Vec::new();
            for i in 0..m {
                // At t0 only regions holding idle vehicles can send any; later, any region
                // may relay the vehicles that dispatches and served trips bring it.
                let allowed = t > 0 || self.x0[i] > 0.0;
                if !allowed {
                    continue;
                }
                for &j in &self.neighbours[i] {
                    let v = add(&mut p, -disc * self.tau_min[i * m + j], 0.0, f64::INFINITY);
                    ut.push((i, j, v));
                }
            }
            u.push(ut);
            s.push(
                (0..m)
                    .map(|i| {
                        let w = self.demand[t][i];
                        (w > 0.0).then(|| add(&mut p, disc * self.lambda, 0.0, w))
                    })
                    .collect(),
            );
            if t > 0 {
                x.push(
                    (0..m)
                        .map(|_| Some(add(&mut p, 0.0, 0.0, f64::INFINITY)))
                        .collect(),
                );
            }
        }
        let supply =
            |x: &Vec<Vec<Option<Variable>>>, t: usize, i: usize| -> (Option<Variable>, f64) {
                if t == 0 {
                    (None, self.x0[i])
                } else {
                    (x[t][i], 0.0)
                }
            };
        // Outflow of each region per slot.
        let mut out: Vec<Vec<Vec<Variable>>> = vec![vec![Vec::new(); m]; t_n];
        let mut inflow: Vec<Vec<Vec<Variable>>> = vec![vec![Vec::new(); m]; t_n];
        for (t, ut) in u.iter().enumerate() {
            for &(i, j, v) in ut {
                out[t][i].push(v);
                inflow[t][j].push(v);
            }
        }
        for t in 0..t_n {
            for i in 0..m {
                // Σ u + s ≤ x
                let mut e = Terms::default();
                for &v in &out[t][i] {
                    e.add(v, 1.0);
                }
                if let Some(sv) = s[t][i] {
                    e.add(sv, 1.0);
                }
                if out[t][i].is_empty() && s[t][i].is_none() {
                    continue;
                }
                let (xv, xc) = supply(&x, t, i);
                if let Some(xv) = xv {
                    e.add(xv, -1.0);
                }
                p.add_constraint(e.expr(), ComparisonOp::Le, xc);
                n_cons += 1;
            }
        }
        // Trips the LP serves in slot t' from region j land in region i in slot
        // t' + ⌊τ_ji/Δt⌋ and are idle from the slot after.
        let mut landing: BTreeMap<(usize, usize), Vec<(Variable, f64)>> = BTreeMap::new();
        for tp in 0..t_n {
            for j in 0..m {
                let Some(sv) = s[tp][j] else { continue };
                for &(i, share) in &self.shares[tp][j] {
                    let k = (self.tau_min[j * m + i] / self.slot_min).floor() as usize;
                    if tp + k + 1 < t_n {
                        landing.entry((tp + k, i)).or_default().push((sv, share));
                    }
                }
            }
        }
        // Dynamics: x[t+1][i] − x[t][i] + Σ u_out + s − Σ u_in − Σ P·s' = O[t+1][i].
        for t in 0..t_n.saturating_sub(1) {
            for i in 0..m {
                let mut e = Terms::default();
                let mut rhs = self.arrivals.get(t + 1).map_or(0.0, |a| a[i]);
                e.add(x[t + 1][i].expect("x exists for t >= 1"), 1.0);
                match supply(&x, t, i) {
                    (Some(xv), _) => e.add(xv, -1.0),
                    (None, c) => rhs += c,
                }
                for &v in &out[t][i] {
                    e.add(v, 1.0);
                }
                if let Some(sv) = s[t][i] {
                    e.add(sv, 1.0);
                }
                for &v in &inflow[t][i] {
                    e.add(v, -1.0);
                }
                for &(sv, share) in landing.get(&(t, i)).map_or(&[][..], |v| v.as_slice()) {
                    e.add(sv, -share);
                }
                p.add_constraint(e.expr(), ComparisonOp::Eq, rhs);
                n_cons += 1;
            }
        }
        let sol = p
            .solve()
            .map_err(|e| e.to_string())?
            .into_solution()
            .map_err(|_| "time_limit".to_string())?;
        Ok(RhcSolution {
            u0: u.first().map_or(Vec::new(), |ut| {
                ut.iter()
                    .map(|&(i, j, v)| (i, j, sol.var_value(v)))
                    .filter(|x| x.2 > 1e-9)
                    .collect()
            }),
            objective: sol.objective(),
            size: (n_vars, n_cons),
        })
    }
}

/// Terms of a linear expression, merging repeated variables (a trip served in region i
/// can land in i itself, so its `s` appears twice in i's dynamics).
#[derive(Default)]
struct Terms(BTreeMap<Variable, f64>);

impl Terms {
    fn add(&mut self, v: Variable, c: f64) {
        *self.0.entry(v).or_default() += c;
    }

    fn expr(self) -> LinearExpr {
        let mut e = LinearExpr::empty();
        for (v, c) in self.0 {
            if c != 0.0 {
                e.add(v, c);
            }
        }
        e
    }
}

/// Rounds continuous dispatches to whole vehicles per source region: the region's total
/// is rounded (and capped at its idle vehicles), each flow floored, and the remainder
/// given to the largest fractional parts (ties to the smaller target index).
pub fn round_dispatches(u0: &[(usize, usize, f64)], idle: &[f64]) -> Vec<(usize, usize, u32)> {
    let mut by_src: BTreeMap<usize, Vec<(usize, f64)>> = BTreeMap::new();
    for &(i, j, v) in u0 {
        by_src.entry(i).or_default().push((j, v));
    }
    let mut out = Vec::new();
    for (i, flows) in by_src {
        let total: f64 = flows.iter().map(|f| f.1).sum();
        let want = (total.round() as i64).clamp(0, idle[i].floor() as i64) as u32;
        let mut whole: Vec<(usize, u32, f64)> = flows
            .iter()
            .map(|&(j, v)| (j, v.floor() as u32, v - v.floor()))
            .collect();
        let mut have: u32 = whole.iter().map(|w| w.1).sum();
        while have > want {
            // Capped by idle vehicles: take from the smallest fractional parts first.
            let k = (0..whole.len())
                .filter(|&k| whole[k].1 > 0)
                .min_by(|&a, &b| {
                    whole[a]
                        .2
                        .total_cmp(&whole[b].2)
                        .then(whole[b].0.cmp(&whole[a].0))
                })
                .expect("have > 0 implies a positive flow");
            whole[k].1 -= 1;
            have -= 1;
        }
        let mut order: Vec<usize> = (0..whole.len()).collect();
        order.sort_by(|&a, &b| {
            whole[b]
                .2
                .total_cmp(&whole[a].2)
                .then(whole[a].0.cmp(&whole[b].0))
        });
        for &k in order.iter().take(want.saturating_sub(have) as usize) {
            whole[k].1 += 1;
        }
        for (j, n, _) in whole {
            if n > 0 {
                out.push((i, j, n));
            }
        }
    }
    out
}

/// Destination shares P(d|o) by hour of week, from training trips.
#[derive(Debug, Clone, Default)]
struct DestShares {
    /// `(hour_of_week, origin) → [(dest, share)]`, shares ≥ the minimum.
    by_hour: BTreeMap<(usize, usize), Vec<(usize, f64)>>,
    /// `origin → [(dest, share)]` over all hours (fallback).
    overall: BTreeMap<usize, Vec<(usize, f64)>>,
}

fn normalise(counts: &BTreeMap<usize, f64>, min_share: f64) -> Vec<(usize, f64)> {
    let total: f64 = counts.values().sum();
    counts
        .iter()
        .map(|(&d, &c)| (d, c / total))
        .filter(|(_, p)| *p >= min_share)
        .collect()
}

impl DestShares {
    fn get(&self, how: usize, o: usize) -> Vec<(usize, f64)> {
        self.by_hour
            .get(&(how, o))
            .or_else(|| self.overall.get(&o))
            .cloned()
            .unwrap_or_else(|| vec![(o, 1.0)])
    }
}

fn hour_of_week(start: NaiveDateTime, t: i64) -> usize {
    let at = start + Duration::seconds(t);
    at.weekday().num_days_from_monday() as usize * 24 + at.hour() as usize
}

/// The RHC policy.
pub struct Rhc {
    lambda: f64,
    gamma: f64,
    horizon: usize,
    cycle_s: i64,
    time_limit_s: Option<f64>,
    grid: ServiceGrid,
    /// Cells of each region (by region index).
    region_cells: Vec<Vec<CellId>>,
    /// Region index of each cell (None outside every region).
    cell_region: Vec<Option<usize>>,
    /// Free-flow minutes between regions.
    tau_free_min: Vec<f64>,
    neighbours_free: Vec<Vec<usize>>,
    max_neighbours: usize,
    congestion: [f32; 24],
    shares: Arc<DestShares>,
    start: NaiveDateTime,
    log: Vec<SolveRecord>,
}

impl Rhc {
    /// Builds the policy for a scenario: regions, travel times, destination shares.
    pub fn new(config: &SimConfig, scenario: &Scenario) -> Result<Self, PolicyBuildError> {
        let fail = |m: String| PolicyBuildError::Scenario {
            policy: "rhc".into(),
            message: m,
        };
        let grid = scenario.grid;
        let router = scenario.router(config).map_err(|e| fail(e.to_string()))?;
        let use_zones = match config.rhc.regions.as_str() {
            "zones" => true,
            "grid" => false,
            _ => scenario.zones.is_some(),
        };
        let (region_cells, table): (Vec<Vec<CellId>>, TravelTable) = if use_zones {
            let zones = scenario.zones.as_ref().ok_or_else(|| {
                fail("rhc.regions = zones needs a prepared scenario with taxi zones".into())
            })?;
            let mut by_zone: BTreeMap<u32, Vec<CellId>> = BTreeMap::new();
            for (c, &z) in zones.cell_zone.iter().enumerate() {
                if z != 0 {
                    by_zone.entry(z).or_default().push(c as CellId);
                }
            }
            // Only zones the movement model reaches: with roads, zones with a cell within
            // 500 m of a node (their centre is those cells'); without, every zone (land).
            let places: Vec<(u32, Vec2, Vec<CellId>)> = by_zone
                .into_iter()
                .filter_map(|(z, cells)| {
                    let reach: Vec<CellId> = match router.network() {
                        Some(net) => cells
                            .iter()
                            .copied()
                            .filter(|&c| {
                                let p = grid.center(c);
                                net.node_pos(net.nearest_node(p)).distance(p) <= 500.0
                            })
                            .collect(),
                        None => cells.clone(),
                    };
                    if reach.is_empty() {
                        return None;
                    }
                    let centre =
                        reach.iter().map(|&c| grid.center(c)).sum::<Vec2>() / reach.len() as f32;
                    Some((z, centre, cells))
                })
                .collect();
            let table = router.travel_table(&places.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>());
            (places.into_iter().map(|p| p.2).collect(), table)
        } else {
            let regions = RegionGrid::new(grid, config.rhc.grid_region_cells);
            let all = grid_region_cells(&regions);
            let mut has = vec![false; regions.len()];
            match router.network() {
                Some(net) => {
                    for n in net.graph().node_weights() {
                        if let Some(c) = grid.cell_of(n.pos) {
                            has[regions.region_of_cell(c) as usize] = true;
                        }
                    }
                }
                None => {
                    for (c, land) in scenario.land_cells().into_iter().enumerate() {
                        if land {
                            has[regions.region_of_cell(c as u32) as usize] = true;
                        }
                    }
                }
            }
            let ids: Vec<u32> = (0..regions.len() as u32)
                .filter(|r| has[*r as usize])
                .collect();
            let places: Vec<(u32, Vec2)> = ids.iter().map(|&r| (r, regions.center(r))).collect();
            let table = router.travel_table(&places);
            (
                ids.iter().map(|&r| all[r as usize].clone()).collect(),
                table,
            )
        };
        let m = region_cells.len();
        if m < 2 {
            return Err(fail(format!(
                "{m} dispatch regions: nothing to dispatch between"
            )));
        }
        let mut cell_region = vec![None; grid.len()];
        for (r, cells) in region_cells.iter().enumerate() {
            for &c in cells {
                cell_region[c as usize] = Some(r);
            }
        }
        let tau_free_min: Vec<f64> = table.seconds.iter().map(|s| *s as f64 / 60.0).collect();
        let neighbours_free = (0..m)
            .map(|i| {
                let mut js: Vec<usize> = (0..m).filter(|&j| j != i).collect();
                js.sort_by(|&a, &b| {
                    tau_free_min[i * m + a]
                        .total_cmp(&tau_free_min[i * m + b])
                        .then(a.cmp(&b))
                });
                js
            })
            .collect();
        let start = config.start_time().map_err(|e| fail(e.to_string()))?;
        let mut counts: BTreeMap<(usize, usize), BTreeMap<usize, f64>> = BTreeMap::new();
        let mut overall: BTreeMap<usize, BTreeMap<usize, f64>> = BTreeMap::new();
        for t in &scenario.history {
            let (Some(oc), Some(dc)) = (grid.cell_of(t.origin), grid.cell_of(t.dest)) else {
                continue;
            };
            let (Some(o), Some(d)) = (cell_region[oc as usize], cell_region[dc as usize]) else {
                continue;
            };
            *counts
                .entry((hour_of_week(start, t.request_s), o))
                .or_default()
                .entry(d)
                .or_default() += 1.0;
            *overall.entry(o).or_default().entry(d).or_default() += 1.0;
        }
        let min_share = config.rhc.min_share;
        let shares = DestShares {
            by_hour: counts
                .iter()
                .map(|(k, c)| (*k, normalise(c, min_share)))
                .collect(),
            overall: overall
                .iter()
                .map(|(k, c)| (*k, normalise(c, min_share)))
                .collect(),
        };
        Ok(Rhc {
            lambda: config.dispatch.lambda as f64,
            gamma: config.rhc.gamma,
            // The paper's sum runs over t0..=t0+T: T + 1 slots.
            horizon: config.dispatch.horizon as usize + 1,
            cycle_s: config.dispatch.cycle_min as i64 * 60,
            time_limit_s: config.rhc.time_limit_s,
            grid,
            region_cells,
            cell_region,
            tau_free_min,
            neighbours_free,
            max_neighbours: config.rhc.max_neighbours as usize,
            congestion: scenario.leg_profile(&router, config).hourly_factor,
            shares: Arc::new(shares),
            start,
            log: Vec::new(),
        })
    }

    /// Number of dispatch regions.
    pub fn regions(&self) -> usize {
        self.region_cells.len()
    }

    fn instance(&self, obs: &FleetObservation<'_>) -> RhcInstance {
        let m = self.regions();
        let slot = self.cycle_s as f64;
        let factor = interpolate_hourly(&self.congestion, obs.calendar.hour) as f64;
        let tau_min: Vec<f64> = self.tau_free_min.iter().map(|t| t * factor).collect();
        let slot_min = slot / 60.0;
        let neighbours: Vec<Vec<usize>> = (0..m)
            .map(|i| {
                self.neighbours_free[i]
                    .iter()
                    .copied()
                    .filter(|&j| tau_min[i * m + j] <= slot_min)
                    .take(self.max_neighbours)
                    .collect()
            })
            .collect();
        let region_of = |p: Vec2| {
            self.grid
                .cell_of(p)
                .and_then(|c| self.cell_region[c as usize])
        };
        let mut x0 = vec![0.0; m];
        let mut arrivals = vec![vec![0.0; m]; self.horizon];
        let now = obs.now_s as f64;
        for v in obs.vehicles {
            if v.state == VehicleStateKind::Idle {
                if let Some(r) = region_of(v.pos) {
                    x0[r] += 1.0;
                }
            } else if let Some(r) = region_of(v.free_at) {
                let t = ((v.free_at_s - now).max(0.0) / slot).floor() as usize + 1;
                if t < self.horizon {
                    arrivals[t][r] += 1.0;
                }
            }
        }
        let demand: Vec<Vec<f64>> = (0..self.horizon)
            .map(|t| {
                let cells = &obs.forecast_slots[t.min(obs.forecast_slots.len().saturating_sub(1))];
                let scale = slot / obs.forecast_slot_s as f64;
                let mut w = vec![0.0; m];
                for (c, &f) in cells.iter().enumerate() {
                    if let Some(r) = self.cell_region[c] {
                        w[r] += f as f64 * scale;
                    }
                }
                w
            })
            .collect();
        let shares = (0..self.horizon)
            .map(|t| {
                let how = hour_of_week(self.start, obs.now_s + t as i64 * self.cycle_s);
                (0..m).map(|j| self.shares.get(how, j)).collect()
            })
            .collect();
        RhcInstance {
            x0,
            arrivals,
            demand,
            tau_min,
            neighbours,
            shares,
            slot_min,
            lambda: self.lambda,
            gamma: self.gamma,
        }
    }
}

impl DispatchPolicy for Rhc {
    fn name(&self) -> &str {
        "rhc"
    }

    fn is_due(&self, clock: &SimClock) -> bool {
        clock.tick_end() % self.cycle_s == 0
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("lambda", self.lambda),
            ("horizon", (self.horizon - 1) as f64),
        ]
    }

    fn tables(&mut self) -> Vec<(&'static str, RecordBatch)> {
        let l = &self.log;
        let batch = RecordBatch::try_from_iter(vec![
            (
                "at_s",
                Arc::new(Int64Array::from_iter_values(l.iter().map(|r| r.at_s))) as ArrayRef,
            ),
            (
                "variables",
                Arc::new(UInt64Array::from_iter_values(l.iter().map(|r| r.variables))) as ArrayRef,
            ),
            (
                "constraints",
                Arc::new(UInt64Array::from_iter_values(
                    l.iter().map(|r| r.constraints),
                )) as ArrayRef,
            ),
            (
                "objective",
                Arc::new(Float64Array::from(
                    l.iter().map(|r| r.objective).collect::<Vec<_>>(),
                )) as ArrayRef,
            ),
            (
                "solve_seconds",
                Arc::new(Float64Array::from_iter_values(
                    l.iter().map(|r| r.solve_seconds),
                )) as ArrayRef,
            ),
            (
                "vehicles_dispatched",
                Arc::new(UInt64Array::from_iter_values(
                    l.iter().map(|r| r.dispatched),
                )) as ArrayRef,
            ),
            (
                "status",
                Arc::new(StringArray::from_iter_values(
                    l.iter().map(|r| r.status.as_str()),
                )) as ArrayRef,
            ),
        ])
        .expect("log columns have equal lengths");
        vec![("rhc_solves.parquet", batch)]
    }

    fn save_state(&self) -> Result<Vec<u8>, PolicyError> {
        // Everything else is built from the configuration and the scenario; the solve
        // log is what `rhc_solves.parquet` is written from at the end.
        bincode::serialize(&self.log).map_err(|e| PolicyError(format!("rhc state: {e}")))
    }

    fn restore_state(&mut self, state: &[u8]) -> Result<(), PolicyError> {
        self.log =
            bincode::deserialize(state).map_err(|e| PolicyError(format!("rhc state: {e}")))?;
        Ok(())
    }

    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        let started = Instant::now();
        let inst = self.instance(obs);
        let result = inst.solve(self.time_limit_s);
        let mut record = SolveRecord {
            at_s: obs.now_s,
            variables: 0,
            constraints: 0,
            objective: None,
            solve_seconds: 0.0,
            dispatched: 0,
            status: String::new(),
        };
        let commands = match result {
            Ok(sol) => {
                record.variables = sol.size.0 as u64;
                record.constraints = sol.size.1 as u64;
                record.objective = Some(sol.objective);
                record.status = "optimal".into();
                let moves: Vec<(u32, u32, u32)> = round_dispatches(&sol.u0, &inst.x0)
                    .into_iter()
                    .map(|(i, j, n)| (i as u32, j as u32, n))
                    .collect();
                let mut idle = IdleByCell::new();
                for v in obs
                    .vehicles
                    .iter()
                    .filter(|v| v.state == VehicleStateKind::Idle)
                {
                    idle.entry(v.cell).or_default().push(v.id);
                }
                let mut map = MismatchMap::new(obs.idle_per_cell, obs.forecast_per_cell);
                place_moves(&mut map, &self.grid, &self.region_cells, &mut idle, &moves)
            }
            Err(status) => {
                record.status = status;
                Vec::new()
            }
        };
        record.dispatched = commands.len() as u64;
        record.solve_seconds = started.elapsed().as_secs_f64();
        self.log.push(record);
        Ok(commands)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_remainder_keeps_the_regions_total() {
        let u = vec![(0, 1, 1.4), (0, 2, 1.3), (0, 3, 0.3), (1, 0, 0.4)];
        let r = round_dispatches(&u, &[10.0, 5.0]);
        // Region 0: total 3.0 → floors 1 + 1 + 0, remainder 1 to the largest fraction (1.4).
        assert_eq!(r, vec![(0, 1, 2), (0, 2, 1)]);
        // Capped by idle vehicles.
        let r = round_dispatches(&[(0, 1, 2.6), (0, 2, 2.5)], &[3.0]);
        assert_eq!(r.iter().map(|x| x.2).sum::<u32>(), 3);
    }
}
