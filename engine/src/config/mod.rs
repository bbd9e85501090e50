//! Run configuration: one TOML document, parsed with serde.
//!
//! Every field has a default (given in its doc comment and in `assets/default.toml`, which a
//! test keeps identical to [`SimConfig::default`]). Unknown keys are an error, so a typo in a
//! config never silently falls back to a default. Values are checked once, by
//! [`SimConfig::validate`], and the rest of the engine trusts them.

use crate::error::{EngineError, Result};
use chrono::NaiveDateTime;
use serde::{Deserialize, Serialize};
use std::path::Path;

mod diff;
mod validate;

pub use diff::{FieldChange, field_changes};

pub use crate::movement::{MovementConfig, MovementModel, StraightPace};
/// Longest run, minutes: 366 days (a leap year).
pub const MAX_DURATION_MIN: u32 = 366 * 1440;

/// Longest planning horizon, dispatch cycles (a day of 15-minute cycles is 96; the
/// paper's T is 1 to 3, and an LP of 24 slots already takes tens of seconds a solve).
pub const MAX_HORIZON: u32 = 24;

/// The whole configuration of one simulation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Root seed of every random stream in the run (default 1). `--seed` overrides it.
    pub seed: u64,
    /// Clock, duration and warm-up.
    pub sim: ClockConfig,
    /// Fleet size and initial placement.
    pub fleet: FleetConfig,
    /// The matching rule.
    pub matching: MatchingConfig,
    /// Which dispatch policy runs, and its shared parameters.
    pub dispatch: DispatchConfig,
    /// Demand maps and forecast.
    pub demand: DemandConfig,
    /// The receding-horizon LP policy (`rhc`).
    pub rhc: RhcConfig,
    /// The built-in synthetic city (used when no scenario directory is given).
    pub synthetic: SyntheticConfig,
    /// What is written to the output directory.
    pub output: OutputConfig,
    /// Which learned models run (ETA, demand CNN, Q-network).
    pub models: ModelsConfig,
    /// The DQN policy (`dqn`, `dqn-star`) and its training.
    pub dqn: DqnConfig,
    /// How vehicles move: road network or straight lines (see [`crate::movement`]).
    pub movement: MovementConfig,
}

/// Which learned models a run uses. Each is `auto`, a built-in alternative, or the path of a
/// checkpoint written by `movi train` (`FILE.safetensors` with `FILE.json` beside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelsConfig {
    /// Travel times of empty legs: `auto` (the shipped ETA perceptron when the scenario is
    /// the synthetic city it was trained on, otherwise `road`), `road` (free-flow road time
    /// × the scenario's hourly congestion) or a checkpoint path (default `auto`).
    pub eta: String,
    /// Demand forecast: `auto` (the shipped demand CNN when the scenario is the synthetic
    /// city it was trained on, otherwise `historical`), `historical` (historical average of
    /// the training trips) or a checkpoint path (default `auto`).
    pub demand: String,
    /// Q-network of the `dqn` policies: `auto` (the weights shipped in `assets/models/`,
    /// trained on the synthetic city) or a checkpoint path (default `auto`). A path may
    /// hold `{lambda}`, replaced by `dispatch.lambda` as the sweep writes it (`10`, `12.5`):
    /// one network per λ, e.g. `nets/dqn-l{lambda}.safetensors`.
    pub dqn: String,
}

/// How the DQN's input maps are scaled (`dqn.feature_scale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureScale {
    /// Counts per region divided by `dqn.feature_constant`.
    Fixed,
    /// Each map divided by its mean over reachable regions.
    Mean,
}

impl FeatureScale {
    /// The name used in configs and sidecars.
    pub fn name(self) -> &'static str {
        match self {
            FeatureScale::Fixed => "fixed",
            FeatureScale::Mean => "mean",
        }
    }
}

/// The DQN policy and its training (`movi train dqn`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    /// A vehicle decides at most once per this many minutes, δ (default 10). `dqn-star`
    /// additionally decides only on the dispatch cycle (`dispatch.cycle_min`).
    pub action_cycle_min: u32,
    /// Moves whose region-to-region driving time (at the hour's congestion) exceeds this
    /// many minutes are masked as not sensible (default: unset, `dispatch.cycle_min`, the
    /// RHC cycle — the paper's "constraint on vehicle travel times in the RHC" — in
    /// training, and the limit a trained network records when it runs).
    pub max_move_min: Option<f32>,
    /// How the DQN's region maps are scaled before the network reads them (default
    /// `fixed`: counts per region divided by `feature_constant`, as the authors' simulator
    /// did, so the network sees how tight supply is in absolute terms; `mean`: each map
    /// divided by its own mean over reachable regions). A network records the scaling it
    /// was trained with and refuses to run with the other.
    pub feature_scale: FeatureScale,
    /// The constant of `feature_scale = "fixed"` (default 100, the original's).
    pub feature_constant: f32,
    /// Exploration rate while running (not training) (default 0: greedy).
    pub epsilon: f64,
    /// Recompute the Q-maps after every this many moves within a tick (default 1: every
    /// vehicle sees every earlier move, the paper's exact sequential update; larger values
    /// trade that for speed — one whole-map pass per k moves).
    pub refresh_after_moves: u32,
    /// Discount per simulated minute, γ (default 0.98).
    pub gamma_per_min: f64,
    /// Training: gradient steps, one per simulation step (default 20000, the paper's).
    pub train_steps: u32,
    /// Training: minibatch size (default 16).
    pub batch_size: u32,
    /// Training: transitions kept in the replay memory, the most recent (default 10000).
    pub replay_capacity: u32,
    /// Training: RMSProp learning rate (default 0.00025).
    pub learning_rate: f64,
    /// Training: steps between target-network syncs (default 50).
    pub target_sync_steps: u32,
    /// Training: ε at the start, decaying linearly to `epsilon_end` (default 1.0).
    pub epsilon_start: f64,
    /// Training: final ε (default 0.05).
    pub epsilon_end: f64,
    /// Training: steps over which ε decays (default 3000).
    pub epsilon_steps: u32,
    /// Training: share of deciding vehicles that act at the start, α (default 0.3), rising
    /// linearly to 1 over `alpha_steps`.
    pub alpha_start: f64,
    /// Training: steps over which α rises to 1 (default 5000, the paper's).
    pub alpha_steps: u32,
    /// Training: transitions gathered before the first gradient step (default 500).
    pub learn_start: u32,
}

impl Default for ModelsConfig {
    fn default() -> Self {
        ModelsConfig {
            eta: "auto".into(),
            demand: "auto".into(),
            dqn: "auto".into(),
        }
    }
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig {
            action_cycle_min: 10,
            max_move_min: None,
            feature_scale: FeatureScale::Fixed,
            feature_constant: 100.0,
            epsilon: 0.0,
            refresh_after_moves: 1,
            gamma_per_min: 0.98,
            train_steps: 20_000,
            batch_size: 16,
            replay_capacity: 10_000,
            learning_rate: 2.5e-4,
            target_sync_steps: 50,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_steps: 3000,
            alpha_start: 0.3,
            alpha_steps: 5000,
            learn_start: 500,
        }
    }
}

/// Clock settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockConfig {
    /// Local date and time the simulation starts, `YYYY-MM-DDTHH:MM:SS`
    /// (default `2016-06-06T04:00:00`, the Monday 4 a.m. that opens the paper's test week).
    pub start: String,
    /// Simulated duration in minutes (default 1440: one day, 4 a.m. to 4 a.m.).
    pub duration_min: u32,
    /// Simulation step Δt in seconds (default 60).
    pub step_s: u32,
    /// Minutes at the start that run without dispatch and are excluded from every metric
    /// (default 30).
    pub warmup_min: u32,
}

/// Fleet settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    /// Number of vehicles (default 800).
    pub size: u32,
    /// Initial placement (default `first_requests`: at the pickup points of the first `size`
    /// requests, as the paper does).
    pub initial: InitialPlacement,
}

/// Where vehicles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialPlacement {
    /// At the pickup locations of the first `size` requests of the run.
    FirstRequests,
    /// Uniformly at random over the road network's nodes (seeded).
    UniformNodes,
}

/// A vehicle state, as used by configuration and outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleStateKind {
    /// Parked, empty, available.
    Idle,
    /// Driving empty to a dispatch target.
    Dispatched,
    /// Assigned to a request, driving empty to its pickup.
    EnRoute,
    /// Carrying a passenger to the drop-off.
    Occupied,
}

impl VehicleStateKind {
    /// All states, in output order.
    pub const ALL: [VehicleStateKind; 4] = [
        VehicleStateKind::Idle,
        VehicleStateKind::Dispatched,
        VehicleStateKind::EnRoute,
        VehicleStateKind::Occupied,
    ];

    /// The snake_case name used in configs and outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            VehicleStateKind::Idle => "idle",
            VehicleStateKind::Dispatched => "dispatched",
            VehicleStateKind::EnRoute => "en_route",
            VehicleStateKind::Occupied => "occupied",
        }
    }

    /// Index into per-state arrays.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Whether the state is idle cruising in the paper's sense: driving empty, to a
    /// pickup or a dispatch target.
    pub fn is_cruising(self) -> bool {
        matches!(
            self,
            VehicleStateKind::EnRoute | VehicleStateKind::Dispatched
        )
    }
}

/// Matching settings (the paper's rule: closest matchable vehicle within a radius).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchingConfig {
    /// Largest straight-line distance from vehicle to pickup, km (default 5.0).
    pub max_pickup_km: f32,
    /// If set, a request whose pickup ETA exceeds this many minutes is rejected
    /// (default unset: the paper has no such limit; the authors' later code used 15).
    pub max_pickup_eta_min: Option<f32>,
    /// Vehicle states that may take a request (default `["idle", "dispatched"]`).
    pub matchable: Vec<VehicleStateKind>,
}

/// Dispatch settings shared by every policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DispatchConfig {
    /// Policy name (default `none`). `--policy` overrides it.
    pub policy: String,
    /// Reject penalty λ in the policy's reward (default 20, the paper's RHC value).
    pub lambda: f32,
    /// Planning horizon T in dispatch cycles: plans cover slots t0..=t0+T (default 3).
    pub horizon: u32,
    /// Dispatch cycle in minutes: how often the policy is asked (default 15).
    pub cycle_min: u32,
    /// Side of a dispatch region in service-grid cells (default 5, i.e. 750 m on 150 m
    /// cells; the paper's DQN regions are about 800 m).
    pub region_cells: u32,
    /// A dispatch move lasts at most this many minutes: a vehicle whose drive to its
    /// target would take longer stops (idle) where it is when the time is up (default 15,
    /// the RHC cycle, as in the authors' original simulator).
    pub max_move_min: f32,
}

/// Settings of the RHC policy (the paper's Section III); λ, T and the cycle are in
/// [`DispatchConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RhcConfig {
    /// Discount γ per dispatch cycle (default 0.9).
    pub gamma: f64,
    /// Each region may send vehicles to at most this many nearest regions (by travel
    /// time), among those reachable within one cycle (default 24).
    pub max_neighbours: u32,
    /// Regions: `auto` (taxi zones when the scenario has them, else grid regions of
    /// `grid_region_cells`), `zones` or `grid` (default `auto`).
    pub regions: String,
    /// Side of an RHC grid region in 150 m cells (default 10: 1.5 km, about the size of a
    /// Manhattan taxi zone).
    pub grid_region_cells: u32,
    /// Wall-clock limit of one LP solve, seconds; a solve that hits it dispatches nothing
    /// that cycle and is logged (default unset: no limit, so results never depend on the
    /// machine's speed).
    pub time_limit_s: Option<f64>,
    /// Destination shares P(d|o) below this are dropped from the LP's dynamics, to keep
    /// it sparse (default 0.01).
    pub min_share: f64,
}

/// Demand inference settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemandConfig {
    /// Forecast horizon in minutes: the forecast is requests per cell in the next this many
    /// minutes (default 30, as the paper's demand model).
    pub horizon_min: u32,
    /// Minutes between forecast updates (default 15).
    pub update_min: u32,
    /// Days of synthetic history from which the historical-average forecast is built when
    /// the scenario has no training trips of its own (default 7).
    pub history_days: u32,
    /// If set, replace the scenario's requests by a Poisson resampling at this multiple
    /// of their rate per hour of the week (default unset: replay the trips as recorded;
    /// 500 turns a 0.2 % TLC sample into full density). `--demand-scale` sets it.
    pub scale: Option<f64>,
    /// How `scale` resamples (see [`crate::resample`]): `pooled` (volume from the run's own
    /// sample per hour of the week; origins and destinations drawn from every trip of the
    /// scenario — test and training — of the same day type and half-hour, both ends moved
    /// by a Gaussian kernel of `kernel_m`) or `hour_of_week` (movi's earlier resampler:
    /// copies of the run's own sample trips of the same hour of the week, ends jittered
    /// within their cell) (default `pooled`).
    pub resampler: Resampler,
    /// Standard deviation of the `pooled` resampler's kernel, metres, per axis
    /// (default 150: the closest to the dense June slice of those measured, README).
    pub kernel_m: f32,
}

/// The demand resampler of `demand.resampler`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Resampler {
    /// Every trip of the scenario by day type and half-hour, ends moved by a kernel.
    Pooled,
    /// The run's own trips of the same hour of the week, ends jittered within the cell.
    HourOfWeek,
}

/// The synthetic city generator's parameters. The generator and its defaults are described
/// in [`crate::synthetic`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticConfig {
    /// Number of north–south avenues (default 14).
    pub avenues: u32,
    /// Number of east–west streets (default 155).
    pub streets: u32,
    /// Spacing between avenues in metres (default 280).
    pub avenue_spacing_m: f32,
    /// Spacing between streets in metres (default 140).
    pub street_spacing_m: f32,
    /// Every n-th avenue is a two-way arterial (default 3); the others are one-way,
    /// alternating direction.
    pub arterial_every_avenues: u32,
    /// Every n-th street is a two-way crosstown arterial (default 6).
    pub arterial_every_streets: u32,
    /// Free-flow speed on local streets, km/h (default 25).
    pub local_speed_kmh: f32,
    /// Free-flow speed on arterials, km/h (default 40).
    pub arterial_speed_kmh: f32,
    /// Requests on an average weekday (default 40000).
    pub weekday_requests: f32,
    /// Number of demand hotspots (default 8).
    pub hotspots: u32,
    /// Share of trip ends drawn from the hotspots rather than uniformly (default 0.75).
    pub hotspot_share: f32,
    /// Median straight-line length of a displacement-drawn trip, km (default 2.6; the
    /// street-grid distance driven is about 1.3 times longer).
    pub median_trip_km: f32,
    /// Latitude of the city's south-west corner, for lon/lat outputs (default 40.70).
    pub origin_lat: f64,
    /// Longitude of the city's south-west corner (default -74.02).
    pub origin_lon: f64,
    /// Seed of the city's layout (hotspot places and sizes), fixed apart from the run's
    /// seed so that every seed is another day in the same city (default 2016).
    pub layout_seed: u64,
}

/// Output settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Width of a `timeseries.parquet` bin in minutes (default 1: one row per tick).
    pub timeseries_bin_min: u32,
    /// Write `requests.parquet`, one row per request (default true).
    pub requests: bool,
    /// Write `vehicles.parquet`, one row per vehicle (default true).
    pub vehicles: bool,
    /// Write `positions.parquet`: every vehicle's position and state every this many
    /// seconds, a whole number of `sim.step_s` (default 0: off).
    pub positions_every_s: u32,
    /// Vehicles whose positions are written (default `[]`: all).
    pub positions_vehicles: Vec<u32>,
    /// Write `dispatches.parquet`, one row per dispatch order carried out (default false).
    pub dispatches: bool,
    /// Write `forecast.parquet`: at every demand-forecast update (`demand.update_min`),
    /// each cell's forecast requests over `demand.horizon_min` beside its recent requests
    /// and idle vehicles (default false).
    pub forecast: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            sim: ClockConfig::default(),
            fleet: FleetConfig::default(),
            matching: MatchingConfig::default(),
            dispatch: DispatchConfig::default(),
            demand: DemandConfig::default(),
            rhc: RhcConfig::default(),
            synthetic: SyntheticConfig::default(),
            output: OutputConfig::default(),
            models: ModelsConfig::default(),
            dqn: DqnConfig::default(),
            movement: MovementConfig::default(),
        }
    }
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            start: "2016-06-06T04:00:00".into(),
            duration_min: 1440,
            step_s: 60,
            warmup_min: 30,
        }
    }
}

impl Default for FleetConfig {
    fn default() -> Self {
        FleetConfig {
            size: 800,
            initial: InitialPlacement::FirstRequests,
        }
    }
}

impl Default for MatchingConfig {
    fn default() -> Self {
        MatchingConfig {
            max_pickup_km: 5.0,
            max_pickup_eta_min: None,
            matchable: vec![VehicleStateKind::Idle, VehicleStateKind::Dispatched],
        }
    }
}

impl Default for DispatchConfig {
    fn default() -> Self {
        DispatchConfig {
            policy: "none".into(),
            lambda: 20.0,
            horizon: 3,
            cycle_min: 15,
            region_cells: 5,
            max_move_min: 15.0,
        }
    }
}

impl Default for RhcConfig {
    fn default() -> Self {
        RhcConfig {
            gamma: 0.9,
            max_neighbours: 24,
            regions: "auto".into(),
            grid_region_cells: 10,
            time_limit_s: None,
            min_share: 0.01,
        }
    }
}

impl Default for DemandConfig {
    fn default() -> Self {
        DemandConfig {
            horizon_min: 30,
            update_min: 15,
            history_days: 7,
            scale: None,
            resampler: Resampler::Pooled,
            kernel_m: 150.0,
        }
    }
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            avenues: 14,
            streets: 155,
            avenue_spacing_m: 280.0,
            street_spacing_m: 140.0,
            arterial_every_avenues: 3,
            arterial_every_streets: 6,
            local_speed_kmh: 25.0,
            arterial_speed_kmh: 40.0,
            weekday_requests: 40_000.0,
            hotspots: 8,
            hotspot_share: 0.75,
            median_trip_km: 2.6,
            origin_lat: 40.70,
            origin_lon: -74.02,
            layout_seed: 2016,
        }
    }
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            timeseries_bin_min: 1,
            requests: true,
            vehicles: true,
            positions_every_s: 0,
            positions_vehicles: Vec::new(),
            dispatches: false,
            forecast: false,
        }
    }
}

impl SimConfig {
    /// Parses a TOML document; `origin` names it in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let config: SimConfig = toml::from_str(text).map_err(|e| EngineError::ConfigParse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| EngineError::ConfigRead {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as TOML (the resolved form written into every manifest).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("SimConfig always serialises: it holds only plain values")
    }

    /// Applies a `section.key=value` override, the value in TOML syntax (bare words are
    /// taken as strings), and validates the result.
    pub fn apply_override(&mut self, assignment: &str) -> Result<()> {
        self.set_override(assignment)?;
        self.validate()
    }

    /// [`SimConfig::apply_override`] without the validation: the key must exist and the
    /// value must have the field's type (both checked here, naming the override), but
    /// ranges and fields checked against each other are left to [`SimConfig::validate`],
    /// which the caller runs once every override is in, so that their order does not
    /// matter (`--set sim.duration_min=60 --set sim.warmup_min=0` failed until 2026-12-25,
    /// when each override was validated on its own).
    pub fn set_override(&mut self, assignment: &str) -> Result<()> {
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| EngineError::ConfigValue {
                field: assignment.to_string(),
                value: String::new(),
                expected: "an override of the form section.key=value".into(),
            })?;
        let key = key.trim();
        let raw = raw.trim();
        let value: toml::Value = toml::from_str(&format!("v = {raw}"))
            .map(|t: toml::Table| t["v"].clone())
            .unwrap_or_else(|_| toml::Value::String(raw.to_string()));
        // Only a value TOML cannot hold (a seed of 2^63 or more) fails here.
        let mut doc = toml::Value::try_from(&*self).map_err(|e| EngineError::ConfigValue {
            field: "seed".into(),
            value: self.seed.to_string(),
            expected: format!("a configuration TOML can hold: {e}"),
        })?;
        let mut node = &mut doc;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let table = node
                .as_table_mut()
                .ok_or_else(|| EngineError::ConfigValue {
                    field: key.to_string(),
                    value: raw.to_string(),
                    expected: format!("`{}` is not a section", parts[..i].join(".")),
                })?;
            if i + 1 == parts.len() {
                table.insert(part.to_string(), value.clone());
                break;
            }
            node = table
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(Default::default()));
        }
        let text = toml::to_string(&doc).expect("a toml::Value table serialises");
        *self = toml::from_str(&text).map_err(|e| EngineError::ConfigParse {
            origin: format!("override `{assignment}`"),
            message: e.to_string(),
        })?;
        Ok(())
    }

    /// The start time, parsed.
    pub fn start_time(&self) -> Result<NaiveDateTime> {
        NaiveDateTime::parse_from_str(&self.sim.start, "%Y-%m-%dT%H:%M:%S").map_err(|e| {
            EngineError::ConfigValue {
                field: "sim.start".into(),
                value: self.sim.start.clone(),
                expected: format!("a local date-time like 2016-06-06T04:00:00 ({e})"),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let err = SimConfig::from_toml_str("[fleet]\nsise = 3\n", "t.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("sise") && msg.contains("t.toml"), "{msg}");
    }

    #[test]
    fn overrides_reach_nested_fields_and_are_validated() {
        let mut c = SimConfig::default();
        c.apply_override("fleet.size=42").unwrap();
        c.apply_override("dispatch.policy=none").unwrap();
        c.apply_override("matching.max_pickup_eta_min=15").unwrap();
        assert_eq!(c.fleet.size, 42);
        assert_eq!(c.matching.max_pickup_eta_min, Some(15.0));
        let err = c.apply_override("fleet.size=0").unwrap_err().to_string();
        assert!(err.contains("fleet.size"), "{err}");
        assert!(c.apply_override("fleet.nope=1").is_err());
    }

    /// Regression: each `--set` was validated on its own, so making a run shorter than the
    /// default warm-up failed when the duration came first, though the final values agree.
    #[test]
    fn overrides_are_validated_together_in_any_order() {
        let with = |overrides: &[&str]| -> Result<SimConfig> {
            let mut c = SimConfig::default();
            for o in overrides {
                c.set_override(o)?;
            }
            c.validate()?;
            Ok(c)
        };
        for order in [
            ["sim.duration_min=60", "sim.warmup_min=0"],
            ["sim.warmup_min=0", "sim.duration_min=60"],
        ] {
            let c = with(&order).unwrap_or_else(|e| panic!("{order:?}: {e}"));
            assert_eq!((c.sim.duration_min, c.sim.warmup_min), (60, 0));
        }
        // The final values are still validated, naming the field...
        let err = with(&["sim.duration_min=20"]).unwrap_err().to_string();
        assert!(
            err.contains("sim.warmup_min") && err.contains("20"),
            "{err}"
        );
        // ...and a key or type error still names its override.
        let err = with(&["sim.warmup_min=0", "fleet.size=\"many\""])
            .unwrap_err()
            .to_string();
        assert!(err.contains("fleet.size"), "{err}");
    }

    #[test]
    fn bad_start_time_names_the_field() {
        let err = SimConfig::from_toml_str("[sim]\nstart = \"June 6\"\n", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("sim.start"), "{err}");
    }

    #[test]
    fn round_trips_through_toml() {
        let c = SimConfig::default();
        let back = SimConfig::from_toml_str(&c.to_toml_string(), "roundtrip").unwrap();
        assert_eq!(c, back);
    }
}
