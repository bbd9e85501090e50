//! The DQN policy (`dqn`, and `dqn-star` on RHC's dispatch cycle): every idle vehicle
//! picks its own move with a Q-network, as in Oda & Joe-Wong's Algorithm 2.
//!
//! Each tick, idle vehicles that have not decided for `dqn.action_cycle_min` minutes
//! decide, one after another in id order (in training, each acts with probability α and
//! otherwise stays for its action cycle, as if it had chosen to). A vehicle reads the main planes around its
//! region and its auxiliary planes, takes the sensible move with the highest Q-value
//! (ε-greedy when exploring), and — if it moves — is sent to the cell of the target region
//! with the lowest η (the paper's mismatch placement). Its move then updates the supply
//! maps the next vehicle reads (it leaves its region now, and arrives in the target region
//! in 15 or 30 minutes if the drive is that short): the sequential update is exact.
//!
//! ## Speed
//! The network is convolutional, so at the start of a tick one pass over the whole padded
//! region map gives every region's Q-map (see `movi_models::qnet`); each vehicle adds only
//! its auxiliary term. After a move the supply maps differ, and the exact mode's reference
//! is a pass over the vehicle's own 23 × 23 window of the updated canvas — for every
//! decision: the whole-map pass at the tick's start is `WindowNet`'s, whose values are the
//! windows' bit for bit. [`exact`] keeps the same decisions without most of those passes:
//! it bounds how far a move can have moved each target region's value and decides from the
//! bounds when they settle the best move, recomputing exactly (bit for bit the window
//! pass) only the targets a decision reads when they do not. The window pass per region
//! for every decision is kept behind [`Dqn::with_reference_windows`], the reference the
//! tests compare decisions against. The approximate mode (`dqn.refresh_after_moves` > 1)
//! refreshes with candle's whole-map pass.

//! ## Learning
//! Under `movi train dqn` the same policy acts with exploration and the α schedule, turns
//! each decision and the vehicle's next one into a transition (reward `λ·pickups −
//! dispatch minutes` in between, in exact seconds, discount `γ^minutes`: see [`reward`]),
//! and takes one Double-DQN step per simulation step (see [`train`]). λ and the input
//! scaling belong to the network ([`network`]).

pub mod exact;
pub mod features;
pub mod network;
pub mod resume;
pub mod reward;
pub mod sensible;
pub mod train;

use crate::placement::MismatchMap;
use crate::policies::PolicyBuildError;
use features::{AuxValues, Canvas, MAIN_FEATURES, RegionLayout, RegionMaps, Scaling, aux_planes};
use movi_engine::components::VehicleId;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use movi_engine::scenario::Scenario;
use movi_engine::travel_time::CongestedRoadTimes;
use movi_models::dqn::State;
use movi_models::qnet::{ACTIONS, AUX_PLANES, MAIN_SIDE, QModel, STAY, WindowNet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resume::PolicySnapshot;
use sensible::MaskEdges;
use std::sync::{Arc, Mutex};
use train::Trainer;

/// The auxiliary planes' part of move `a`'s Q-value: the network's aux head is linear in
/// them, summed in plane order (the same order everywhere, so every caller gets the same
/// bits). `aux` is `AUX_PLANES.len()` planes of `ACTIONS` values.
pub fn aux_q(aux_w: &[f32], aux: &[f32], a: usize) -> f32 {
    aux_q_of(aux_w, std::array::from_fn(|k| aux[k * ACTIONS + a]))
}

/// [`aux_q`] of one move's auxiliary values ([`AuxValues::of`]): the same sum, without
/// the planes.
fn aux_q_of(aux_w: &[f32], values: [f32; AUX_PLANES.len()]) -> f32 {
    (0..AUX_PLANES.len())
        .map(|k| aux_w[k] * values[k])
        .sum::<f32>()
}

/// What every vehicle deciding in one region at one tick shares.
struct RegionTick {
    moves: Arc<RegionMoves>,
    /// Each sensible move's auxiliary Q-term ([`aux_q`]; zero for the others).
    aux_q: [f32; ACTIONS],
}

/// The sensible moves from one region ([`RegionLayout::sensible`]).
struct RegionMoves {
    sensible: [bool; ACTIONS],
    /// The sensible moves, in action order.
    legal: Vec<usize>,
    /// The target region of each of `legal` (the exact mode's bounds are by target: found
    /// once here, not at every decision).
    targets: Vec<usize>,
    /// The congestion factor they were found at, and the others they hold at.
    factor: f32,
    edges: MaskEdges,
}

/// Each region's sensible moves at the last congestion factor it decided at, and the
/// moves' free-flow times they are found from: 225 travel-table lookups per region and
/// tick were a quarter of the per-region work. The factor is interpolated between hour
/// midpoints (session 17 assumed by the hour), so it changes every tick; a region's moves
/// are found anew only where [`MaskEdges`] cannot say they hold (their 225 comparisons and
/// list were most of a region's work at each tick).
#[derive(Default)]
struct SensibleMoves {
    /// The bits of the longest sensible move (s) they were found for.
    key: Option<u32>,
    regions: Vec<Option<Arc<RegionMoves>>>,
    /// Each region's moves' free-flow times ([`RegionLayout::move_times`]), kept for the
    /// whole run: the factor changes every tick.
    times: Vec<Option<Box<[f32; ACTIONS]>>>,
}

/// Counters of a run's decisions (`dqn_decisions.parquet` is one row per tick with any).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DecisionCounts {
    /// Vehicles that decided.
    pub decisions: u64,
    /// Of which moved.
    pub moves: u64,
    /// Whole-map forward passes (the exact mode's one per tick, `WindowNet`'s; candle's
    /// in the approximate mode).
    pub map_passes: u64,
    /// Window passes: the reference's per region, the exact mode's over the targets a
    /// decision reads (after a move).
    pub window_passes: u64,
    /// Vehicles that were due but sat their action cycle out (training's α draw).
    pub sat_out: u64,
}

/// Who picks the actions.
enum Brain {
    Fixed(Box<QModel>),
    Learning(Arc<Mutex<Trainer>>),
}

/// The DQN policy.
pub struct Dqn {
    name: &'static str,
    layout: RegionLayout,
    reachable: Vec<bool>,
    brain: Brain,
    lambda: f32,
    action_cycle_s: f64,
    cycle_s: Option<i64>,
    max_move_s: f32,
    scaling: Scaling,
    epsilon: f64,
    gamma_per_min: f64,
    refresh_after_moves: u32,
    /// The exact mode's per-window passes (the reference the bounds of [`exact`] are
    /// tested against), instead of the bounds.
    reference_windows: bool,
    certifier: Option<exact::Certifier>,
    congestion: CongestedRoadTimes,
    last_decision: Vec<f64>,
    ledger: reward::Ledger<State>,
    counts: DecisionCounts,
    per_tick: Vec<(i64, DecisionCounts)>,
    replaying: Option<Replaying>,
    sensible_moves: SensibleMoves,
}

/// A resumed training's episode up to its checkpoint: the recorded orders are given back
/// tick by tick, then the policy's saved state takes over.
struct Replaying {
    commands: std::collections::BTreeMap<i64, Vec<DispatchCommand>>,
    snapshot: PolicySnapshot,
}

impl std::fmt::Debug for Dqn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dqn")
            .field("name", &self.name)
            .field("regions", &(self.layout.rows, self.layout.cols))
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

/// The region layout of a scenario for `dispatch.region_cells`: reachable regions are
/// those holding a road node on road movement, and those with land (a cell inside a taxi
/// zone, or any cell without zones) on straight movement; the travel-time table between
/// their centres comes from the same movement model.
pub fn layout(config: &SimConfig, scenario: &Scenario) -> RegionLayout {
    let regions = movi_engine::grid::RegionGrid::new(scenario.grid, config.dispatch.region_cells);
    // `SimulationBuilder::build` checks the movement model before building a policy; a
    // road model on a scenario without roads never gets here.
    let router = scenario.router(config).unwrap_or_else(|_| {
        movi_engine::movement::Router::Straight(movi_engine::movement::StraightLine::of(
            &config.movement,
        ))
    });
    let mut has = vec![false; regions.len()];
    match router.network() {
        Some(net) => {
            for n in net.graph().node_weights() {
                if let Some(c) = scenario.grid.cell_of(n.pos) {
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
    let places: Vec<(u32, glam::Vec2)> = ids.iter().map(|&r| (r, regions.center(r))).collect();
    let table = router.travel_table(&places);
    let mut table_index = vec![None; regions.len()];
    for (i, &r) in ids.iter().enumerate() {
        table_index[r as usize] = Some(i);
    }
    RegionLayout {
        regions,
        rows: regions.rows as usize,
        cols: regions.cols as usize,
        table_index,
        table,
    }
}

/// The Q-network `models.dqn` names for this run, checked against its λ and feature
/// scale (see [`network`]; its warnings about legacy checkpoints are dropped here:
/// [`network::load_checked`] returns them).
pub fn load_model(config: &SimConfig, scenario: &Scenario) -> Result<QModel, PolicyBuildError> {
    let here = crate::learned::ScenarioStamp::of(scenario);
    network::load_checked(config, Some(&here)).map(|(m, _)| m)
}

impl Dqn {
    /// `dqn` (or `dqn-star` when `star`) acting greedily with `model`, scaling its inputs
    /// and limiting its moves as it was trained ([`network::scaling_for`],
    /// [`network::max_move_for`]).
    pub fn new(config: &SimConfig, scenario: &Scenario, model: QModel, star: bool) -> Self {
        let scaling = network::scaling_for(&model, config);
        let max_move_s = network::max_move_for(&model, config) * 60.0;
        let mut d = Self::with_brain(config, scenario, Brain::Fixed(Box::new(model)), star);
        d.scaling = scaling;
        d.max_move_s = max_move_s;
        d
    }

    /// The learning policy of `movi train dqn`.
    pub fn learning(config: &SimConfig, scenario: &Scenario, trainer: Arc<Mutex<Trainer>>) -> Self {
        Self::with_brain(config, scenario, Brain::Learning(trainer), false)
    }

    /// The learning policy resuming an episode: it replays `commands` (the episode's
    /// orders up to the checkpoint) and then continues from `snapshot`.
    pub fn resuming(
        config: &SimConfig,
        scenario: &Scenario,
        trainer: Arc<Mutex<Trainer>>,
        snapshot: PolicySnapshot,
        commands: Vec<(i64, DispatchCommand)>,
    ) -> Self {
        let mut d = Self::learning(config, scenario, trainer);
        let mut by_tick = std::collections::BTreeMap::<i64, Vec<DispatchCommand>>::new();
        for (t, c) in commands {
            by_tick.entry(t).or_default().push(c);
        }
        d.replaying = Some(Replaying {
            commands: by_tick,
            snapshot,
        });
        d
    }

    fn with_brain(config: &SimConfig, scenario: &Scenario, brain: Brain, star: bool) -> Self {
        let layout = layout(config, scenario);
        let reachable = layout.table_index.iter().map(|i| i.is_some()).collect();
        Dqn {
            name: if star { "dqn-star" } else { "dqn" },
            layout,
            reachable,
            brain,
            lambda: config.dispatch.lambda,
            action_cycle_s: config.dqn.action_cycle_min as f64 * 60.0,
            cycle_s: star.then_some(config.dispatch.cycle_min as i64 * 60),
            max_move_s: network::max_move_min(config) * 60.0,
            scaling: Scaling::of(config.dqn.feature_scale, config.dqn.feature_constant),
            epsilon: config.dqn.epsilon,
            gamma_per_min: config.dqn.gamma_per_min,
            refresh_after_moves: config.dqn.refresh_after_moves.max(1),
            reference_windows: false,
            certifier: None,
            congestion: match scenario.router(config) {
                Ok(router) => scenario.leg_profile(&router, config),
                Err(_) => scenario.travel_times.clone(),
            },
            last_decision: Vec::new(),
            ledger: reward::Ledger::default(),
            counts: DecisionCounts::default(),
            per_tick: Vec::new(),
            replaying: None,
            sensible_moves: SensibleMoves::default(),
        }
    }

    /// Runs the exact mode (`dqn.refresh_after_moves = 1`) with one window pass per
    /// region before the first move and after every move, without the bounds of
    /// [`exact`]: the reference their tests compare against (same decisions, much
    /// slower).
    #[doc(hidden)]
    pub fn with_reference_windows(mut self) -> Self {
        self.reference_windows = true;
        self
    }

    /// Decisions so far.
    pub fn counts(&self) -> DecisionCounts {
        self.counts
    }

    fn raw_maps(&self, obs: &FleetObservation<'_>) -> [Vec<f32>; MAIN_FEATURES] {
        features::raw_maps(&self.layout.regions, obs)
    }
}

/// Q-values for one region: from the whole-map pass if no move has changed the maps since,
/// else from a pass over the region's window of the current canvas.
struct QCache {
    map: Option<(Vec<f32>, usize)>,
    windows: Vec<Option<Vec<f32>>>,
}

impl DispatchPolicy for Dqn {
    fn name(&self) -> &str {
        self.name
    }

    /// It reads the positions of idle vehicles only (the idle map, where a deciding
    /// vehicle is); supply comes from where and when vehicles will be free.
    fn reads_moving_positions(&self) -> bool {
        false
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("lambda", self.lambda as f64),
            ("action_cycle_min", self.action_cycle_s / 60.0),
        ]
    }

    fn tables(&mut self) -> Vec<(&'static str, arrow_array::RecordBatch)> {
        use arrow_array::{ArrayRef, Int64Array, UInt64Array};
        let rows = std::mem::take(&mut self.per_tick);
        let col = |f: fn(&DecisionCounts) -> u64| -> ArrayRef {
            Arc::new(UInt64Array::from_iter_values(
                rows.iter().map(|(_, c)| f(c)),
            ))
        };
        let batch = arrow_array::RecordBatch::try_from_iter(vec![
            (
                "time_s",
                Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| r.0))) as ArrayRef,
            ),
            ("decisions", col(|c| c.decisions)),
            ("moves", col(|c| c.moves)),
            ("map_passes", col(|c| c.map_passes)),
            ("window_passes", col(|c| c.window_passes)),
            ("sat_out", col(|c| c.sat_out)),
        ])
        .expect("columns of equal length");
        vec![("dqn_decisions.parquet", batch)]
    }

    fn save_state(&self) -> Result<Vec<u8>, PolicyError> {
        // A training episode has its own checkpoints (`movi train dqn --resume`); a run
        // acts with a fixed network, so its state is when each vehicle last decided and
        // the decision log (the certifier's tables are rebuilt from the network).
        if matches!(self.brain, Brain::Learning(_)) || self.replaying.is_some() {
            return Err(PolicyError(
                "a learning DQN is checkpointed by `movi train dqn`, not by run snapshots".into(),
            ));
        }
        bincode::serialize(&(&self.last_decision, &self.counts, &self.per_tick))
            .map_err(|e| PolicyError(format!("dqn state: {e}")))
    }

    fn restore_state(&mut self, state: &[u8]) -> Result<(), PolicyError> {
        if matches!(self.brain, Brain::Learning(_)) {
            return Err(PolicyError(
                "a learning DQN resumes from `movi train dqn --resume`, not a run snapshot".into(),
            ));
        }
        let (last, counts, per_tick): (Vec<f64>, DecisionCounts, Vec<(i64, DecisionCounts)>) =
            bincode::deserialize(state).map_err(|e| PolicyError(format!("dqn state: {e}")))?;
        self.last_decision = last;
        self.counts = counts;
        self.per_tick = per_tick;
        Ok(())
    }

    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        if let Some(r) = self.replaying.as_mut() {
            if obs.now_s <= r.snapshot.now_s {
                let commands = r.commands.remove(&obs.now_s).unwrap_or_default();
                if let Brain::Learning(t) = &self.brain {
                    let mut t = t.lock().expect("trainer lock poisoned");
                    t.episode_commands
                        .extend(commands.iter().map(|c| (obs.now_s, *c)));
                }
                return Ok(commands);
            }
            let snap = self.replaying.take().expect("just matched").snapshot;
            self.last_decision = snap.last_decision;
            self.ledger = snap.ledger;
            self.counts = snap.counts;
        }
        let n = obs.vehicles.len();
        if self.last_decision.len() < n {
            self.last_decision.resize(n, f64::NEG_INFINITY);
        }
        let learning = matches!(self.brain, Brain::Learning(_));
        if learning {
            self.ledger.observe(obs.now_s as f64, obs.vehicles);
        }
        let on_cycle = self.cycle_s.is_none_or(|c| obs.now_s % c == 0);
        let now = obs.now_s as f64;
        let due: Vec<usize> = if on_cycle {
            (0..n)
                .filter(|&i| {
                    let v = &obs.vehicles[i];
                    v.state == VehicleStateKind::Idle
                        && now - self.last_decision[v.id as usize] >= self.action_cycle_s
                })
                .collect()
        } else {
            Vec::new()
        };
        let mut commands = Vec::new();
        let before = self.counts;
        if !due.is_empty() {
            commands = self.decide_due(obs, &due, rng)?;
        }
        if let Brain::Learning(trainer) = &self.brain {
            let mut t = trainer.lock().expect("trainer lock poisoned");
            t.tick_counts = (
                self.counts.decisions - before.decisions,
                self.counts.sat_out - before.sat_out,
            );
            t.end_of_step()
                .map_err(|e| PolicyError(format!("DQN training step: {e}")))?;
            t.episode_commands
                .extend(commands.iter().map(|c| (obs.now_s, *c)));
            if t.wants_snapshot() {
                t.snapshot = Some(PolicySnapshot {
                    now_s: obs.now_s,
                    last_decision: self.last_decision.clone(),
                    ledger: self.ledger.clone(),
                    counts: self.counts,
                });
            }
        }
        Ok(commands)
    }
}

impl Dqn {
    fn decide_due(
        &mut self,
        obs: &FleetObservation<'_>,
        due: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        let fail = |e: movi_models::ModelError| PolicyError(format!("Q-network: {e}"));
        let layout = &self.layout;
        let mut maps = RegionMaps::new(self.raw_maps(obs), &self.reachable, self.scaling);
        let mut canvas = Canvas::build(&maps, layout.rows, layout.cols);
        let factor = self.congestion.factor(obs.calendar.hour);
        let key = self.max_move_s.to_bits();
        if self.sensible_moves.key != Some(key) {
            let moves = &mut self.sensible_moves;
            moves.key = Some(key);
            moves.regions.clear();
            moves.regions.resize(layout.regions.len(), None);
            moves.times.resize(layout.regions.len(), None);
        }
        let calendar = obs.calendar.cyclic();
        let now = obs.now_s as f64;
        let (epsilon, alpha) = match &self.brain {
            Brain::Fixed(_) => (self.epsilon, 1.0),
            Brain::Learning(t) => t.lock().expect("trainer lock poisoned").schedules(),
        };
        let trainer = match &self.brain {
            Brain::Learning(t) => Some(t.clone()),
            Brain::Fixed(_) => None,
        };
        let mut guard = trainer
            .as_ref()
            .map(|t| t.lock().expect("trainer lock poisoned"));
        // Training draws α and ε from the trainer's own stream (see `train`).
        let mut own_rng = guard
            .as_mut()
            .map(|g| std::mem::replace(&mut g.act_rng, ChaCha8Rng::seed_from_u64(0)));
        let rng: &mut ChaCha8Rng = own_rng.as_mut().unwrap_or(rng);
        let model: &QModel = match (&self.brain, &guard) {
            (Brain::Fixed(m), _) => m,
            (Brain::Learning(_), Some(g)) => &g.learner.online,
            _ => unreachable!("a learning brain holds its trainer"),
        };
        let aux_w = model.net.aux_weights().map_err(|e| fail(e.into()))?;
        // The exact mode decides from bounds after a move (see `exact`); its tables are
        // built once per network (every tick while learning: the network changes).
        let bounded = self.refresh_after_moves == 1 && !self.reference_windows;
        let certifier = match (bounded, &self.brain, self.certifier.take()) {
            (false, _, _) => None,
            (true, Brain::Fixed(_), Some(c)) => Some(c),
            (true, brain, _) => Some(
                exact::Certifier::new(&model.net, layout.cols, matches!(brain, Brain::Fixed(_)))
                    .map_err(|e| fail(e.into()))?,
            ),
        };
        let mut tracker: Option<exact::Tracker> = None;
        // Under the bounds the canvas is refilled only where something reads it: `None`
        // while all of it is current, else the rectangle (canvas rows, columns) whose
        // averages are (the crop planes are always current).
        type Rect = ((usize, usize), (usize, usize));
        let mut canvas_current: Option<Rect> = None;
        let within =
            |a: Rect, b: Rect| b.0.0 <= a.0.0 && a.0.1 <= b.0.1 && b.1.0 <= a.1.0 && a.1.1 <= b.1.1;
        macro_rules! current_canvas {
            ($rect:expr) => {
                let rect: Rect = $rect;
                if canvas_current.is_some_and(|c| !within(rect, c)) {
                    // Moves change the supply and idle maps, never the forecast.
                    let moved = &features::MOVED_FEATURES;
                    canvas.refill_rect(&maps, layout.rows, layout.cols, moved, rect.0, rect.1);
                    canvas_current = Some(rect);
                }
            };
        }
        // A vehicle's 23 × 23 window, in canvas rows and columns.
        let window =
            |row: usize, col: usize| -> Rect { ((row, row + MAIN_SIDE), (col, col + MAIN_SIDE)) };
        let mut window_net: Option<WindowNet> = None;
        let mut cache = QCache {
            map: None,
            windows: vec![None; layout.regions.len()],
        };
        let mut mismatch = MismatchMap::new(obs.idle_per_cell, obs.forecast_per_cell);
        let mut tick = DecisionCounts::default();
        let mut commands = Vec::new();
        let (mut crop, mut aux) = (Vec::new(), Vec::new());
        // A region's sensible moves and auxiliary Q-terms are the same for every vehicle
        // deciding there this tick (the calendar and congestion are the tick's): both found
        // at its first decision, the moves from the move times `sensible_moves` keeps (and
        // kept while the congestion factor holds: the whole run without congestion, one
        // tick with it).
        let mut per_region: Vec<Option<Box<RegionTick>>> = Vec::new();
        per_region.resize_with(layout.regions.len(), || None);
        let mut transitions = Vec::new();
        // Refreshing every k > 1 moves: candle's whole-map passes at the start and after
        // each refresh. The exact mode (k = 1): its reference is a window pass for every
        // decision, the first ones too (candle's whole-map pass sums in another order: the
        // same values to rounding, not the same bits).
        let mut map_mode = self.refresh_after_moves > 1;
        let mut moves_since_refresh = 0u32;

        for &i in due {
            let v = obs.vehicles[i];
            let vid = v.id as usize;
            // The α schedule: a vehicle that loses the draw stays for its whole action
            // cycle, as if it had chosen to (a transition with action "stay" in training).
            let acts = !(alpha < 1.0 && rng.random::<f64>() >= alpha);
            self.last_decision[vid] = now;
            let region = layout.regions.region_of(v.pos) as usize;
            let (row, col) = layout.row_col(region);
            let here = per_region[region].get_or_insert_with(|| {
                let SensibleMoves { regions, times, .. } = &mut self.sensible_moves;
                let max_s = self.max_move_s;
                let kept = &mut regions[region];
                let holds = |m: &Arc<RegionMoves>| {
                    m.factor.to_bits() == factor.to_bits() || m.edges.hold_at(factor, max_s)
                };
                if !kept.as_ref().is_some_and(holds) {
                    let times =
                        times[region].get_or_insert_with(|| Box::new(layout.move_times(region)));
                    let sensible = features::sensible_at(times, factor, max_s);
                    let legal: Vec<usize> = (0..ACTIONS).filter(|&a| sensible[a]).collect();
                    let targets = legal
                        .iter()
                        .map(|&a| {
                            layout
                                .target(region, a)
                                .expect("sensible moves stay on the map")
                        })
                        .collect();
                    *kept = Some(Arc::new(RegionMoves {
                        legal,
                        targets,
                        factor,
                        edges: MaskEdges::new(times, &sensible),
                        sensible,
                    }));
                }
                let moves = kept.clone().expect("found above");
                let values = AuxValues::new(layout, region, calendar);
                Box::new(RegionTick {
                    // Only sensible moves are ever read (every pick is among them).
                    aux_q: std::array::from_fn(|a| {
                        if moves.sensible[a] {
                            aux_q_of(&aux_w, values.of(a, true))
                        } else {
                            0.0
                        }
                    }),
                    moves,
                })
            });
            let (legal, aux_q) = (&here.moves.legal, &here.aux_q);
            if guard.is_some() {
                // Training stores the planes in its transitions.
                aux_planes(layout, region, calendar, &here.moves.sensible, &mut aux);
            }
            if !acts {
                tick.sat_out += 1;
                if guard.is_some() {
                    current_canvas!(window(row, col));
                    canvas.crop(row, col, &mut crop);
                    let state = State::new(&crop, &aux);
                    if let Some(c) = self.ledger.decide(vid, now, state.clone(), STAY) {
                        transitions.push(self.transition(c, state));
                    }
                }
                continue;
            }
            // Under the bounds: the pick they settle, a random one when exploring, or the
            // reference's after an exact pass over the targets it reads.
            let mut pick = None;
            if let Some(cert) = certifier.as_ref() {
                let tr = tracker.get_or_insert_with(|| {
                    tick.map_passes += 1;
                    exact::Tracker::start(cert, layout, &canvas)
                });
                pick = if epsilon > 0.0 && rng.random::<f64>() < epsilon {
                    Some(legal[rng.random_range(0..legal.len())])
                } else {
                    match tr.certify(cert, legal, &here.moves.targets, aux_q) {
                        exact::Verdict::Settled(a) => Some(a),
                        // Only the moves the bounds cannot rule out need exact values.
                        exact::Verdict::Contenders(contenders) => {
                            if let Some(targets) = tr.stale_targets(layout, region, &contenders) {
                                current_canvas!(targets.canvas_rect());
                                tr.refresh(cert, &canvas, targets);
                            }
                            Some(tr.exact_best(layout, region, &contenders, aux_q))
                        }
                    }
                };
            }
            let action = if let Some(a) = pick {
                a
            } else {
                debug_assert!(certifier.is_none(), "the bounds always pick");
                // The main-branch Q-map of this region, current with every earlier move.
                if cache.windows[region].is_none() {
                    let q_main: Vec<f32> = if let Some((map, mw)) = &cache.map {
                        (0..ACTIONS)
                            .map(|a| map[(row + a / 15) * mw + col + a % 15])
                            .collect()
                    } else if map_mode {
                        let map = model
                            .main_map(&canvas.data, canvas.h, canvas.w)
                            .map_err(fail)?;
                        tick.map_passes += 1;
                        let mw = canvas.w - 8;
                        let q = (0..ACTIONS)
                            .map(|a| map[(row + a / 15) * mw + col + a % 15])
                            .collect();
                        cache.map = Some((map, mw));
                        q
                    } else {
                        canvas.crop(row, col, &mut crop);
                        tick.window_passes += 1;
                        if window_net.is_none() {
                            window_net =
                                Some(WindowNet::new(&model.net).map_err(|e| fail(e.into()))?);
                        }
                        window_net.as_ref().expect("just built").main_q(&crop)
                    };
                    cache.windows[region] = Some(q_main);
                }
                let q_main = cache.windows[region].as_ref().expect("just filled");
                let q: Vec<f32> = (0..ACTIONS).map(|a| q_main[a] + aux_q[a]).collect();
                if epsilon > 0.0 && rng.random::<f64>() < epsilon {
                    legal[rng.random_range(0..legal.len())]
                } else {
                    *legal
                        .iter()
                        .max_by(|&&a, &&b| q[a].total_cmp(&q[b]).then(b.cmp(&a)))
                        .expect("staying is always sensible")
                }
            };
            tick.decisions += 1;
            if guard.is_some() {
                current_canvas!(window(row, col));
                canvas.crop(row, col, &mut crop);
                let state = State::new(&crop, &aux);
                if let Some(c) = self.ledger.decide(vid, now, state.clone(), action) {
                    transitions.push(self.transition(c, state));
                }
            }
            if action == STAY {
                continue;
            }
            let target = layout
                .target(region, action)
                .expect("sensible moves stay on the map");
            let cells = layout.regions.cells_of(target as u32);
            let Some(dst) = mismatch.target_cell(&cells) else {
                continue;
            };
            let src = v.cell;
            mismatch.move_vehicle(src, dst);
            let order = DispatchCommand {
                vehicle: v.id as VehicleId,
                target: obs.grid.center(dst),
            };
            // Its route is searched on the pool while the later vehicles decide here.
            obs.route_ahead(order.vehicle, order.target);
            commands.push(order);
            if guard.is_some() {
                self.ledger.dispatched(vid, now);
            }
            tick.moves += 1;
            // The exact sequential update: the vehicle leaves now and arrives later.
            if certifier.is_some() {
                canvas_current = Some(((0, 0), (0, 0)));
            }
            // At most six changes: four where it leaves, two where it arrives.
            let mut changes = [(0, 0, 0f64); 6];
            let mut n = 0;
            features::apply_move(
                &mut maps,
                layout,
                region,
                target,
                factor,
                |f, at, change| {
                    debug_assert!(n < changes.len(), "apply_move makes at most six changes");
                    changes[n] = (f, at, change);
                    n += 1;
                },
            );
            if let (Some(tr), Some(cert)) = (tracker.as_mut(), certifier.as_ref()) {
                tr.moved(cert, &changes[..n]);
            }
            if certifier.is_some() {
                continue;
            }
            moves_since_refresh += 1;
            if moves_since_refresh >= self.refresh_after_moves {
                moves_since_refresh = 0;
                canvas = Canvas::build(&maps, layout.rows, layout.cols);
                cache.map = None;
                cache.windows.iter_mut().for_each(|w| *w = None);
                map_mode = self.refresh_after_moves > 1;
            }
        }
        if let Some(g) = guard.as_mut() {
            for t in transitions {
                g.replay.push(t);
            }
            if let Some(r) = own_rng {
                g.act_rng = r;
            }
        }
        if let Some(tr) = &tracker {
            tick.window_passes += tr.passes;
        }
        if matches!(self.brain, Brain::Fixed(_)) {
            self.certifier = certifier;
        }
        self.counts.decisions += tick.decisions;
        self.counts.moves += tick.moves;
        self.counts.map_passes += tick.map_passes;
        self.counts.window_passes += tick.window_passes;
        self.counts.sat_out += tick.sat_out;
        if tick.decisions + tick.sat_out > 0 {
            self.per_tick.push((obs.now_s, tick));
        }
        Ok(commands)
    }

    fn transition(&self, c: reward::Closed<State>, next: State) -> movi_models::dqn::Transition {
        movi_models::dqn::Transition {
            reward: c.reward(self.lambda),
            discount: c.discount(self.gamma_per_min),
            state: c.state,
            action: c.action,
            next,
        }
    }
}
