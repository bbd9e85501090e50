//! The learned models in the simulator: adapters from the engine's traits to the Candle
//! networks of `movi-models`, the training data they learn from, and how a run picks them.
//!
//! - [`eta::LearnedEta`] is a [`TravelTimeProvider`]: every empty leg of a tick goes
//!   through the ETA perceptron in one forward pass.
//! - [`demand::CnnDemand`] is a [`DemandModel`]: on each forecast update the demand CNN
//!   reads the last two half-hour maps and predicts the next half-hour per cell.
//! - The Q-network is used by the `dqn` policies (`crate::policies::dqn`).
//!
//! `models.eta`, `models.demand` and `models.dqn` choose them: `auto` takes the weights
//! shipped in `assets/models/` (embedded at build time) when the scenario is the one they
//! were trained on — same road network checksum and grid, and inside the area its
//! coordinate features learned (a city moved elsewhere falls back, with a warning) — and
//! the non-learned model otherwise; a path loads a checkpoint, refusing one of another
//! kind, feature set or grid, one whose normalisation has a zero or non-finite standard
//! deviation, and one applied to a scenario far outside the area it learned.

pub mod demand;
pub mod eta;

use crate::error::SystemsError;
use movi_engine::config::SimConfig;
use movi_engine::demand::{DemandModel, HistoricalAverage};
use movi_engine::scenario::Scenario;
use movi_engine::travel_time::TravelTimeProvider;
use movi_models::checkpoint::{self, Loaded};
use std::path::Path;

/// Weights embedded at build time from `assets/models/`.
pub mod builtin {
    include!(concat!(env!("OUT_DIR"), "/builtin_models.rs"));
}

/// The scenario a checkpoint was trained on, as recorded in its sidecar's `training`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScenarioStamp {
    /// Scenario name.
    pub name: String,
    /// SHA-256 of its road network.
    pub network_sha256: String,
    /// Its service grid, rows × columns.
    pub grid: [usize; 2],
    /// The grid's south-west and north-east corners, `[lon, lat, lon, lat]` (recorded since
    /// movi 0.1 session 4; older stamps lack it and match on grid and network alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area: Option<[f64; 4]>,
}

impl ScenarioStamp {
    /// The stamp of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        Self::from_parts(
            &scenario.name,
            scenario.network_checksum(),
            &scenario.grid,
            &scenario.projection,
        )
    }

    /// The stamp of the synthetic city `config` describes, without generating its demand.
    pub fn of_synthetic(config: &SimConfig) -> Result<Self, SystemsError> {
        let (city, network, _, grid) = Scenario::synthetic_layout(config)?;
        Ok(Self::from_parts(
            "synthetic",
            network.checksum(),
            &grid,
            &city.projection,
        ))
    }

    fn from_parts(
        name: &str,
        network_sha256: String,
        grid: &movi_engine::grid::ServiceGrid,
        projection: &movi_engine::geo::Projection,
    ) -> Self {
        let (sw, ne) = (
            projection.to_lonlat(grid.min),
            projection.to_lonlat(grid.max()),
        );
        ScenarioStamp {
            name: name.to_string(),
            network_sha256,
            grid: [grid.rows as usize, grid.cols as usize],
            area: Some([sw.0, sw.1, ne.0, ne.1]),
        }
    }

    /// Whether a model stamped `self` was trained on `here`'s city: the same road network
    /// (or the straight model) and grid, and, when both record it, the same area (to a
    /// metre or so). The name is a label: the same city prepared under another name matches.
    pub fn matches(&self, here: &ScenarioStamp) -> bool {
        let area = match (self.area, here.area) {
            (Some(a), Some(b)) => a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5),
            _ => true,
        };
        self.network_sha256 == here.network_sha256 && self.grid == here.grid && area
    }

    /// The stamp recorded in a sidecar, if any.
    pub fn recorded(loaded: &Loaded) -> Option<Self> {
        serde_json::from_value(loaded.sidecar.training.get("scenario")?.clone()).ok()
    }
}

/// Loads built-in weights by their `assets/models` stem.
pub fn load_builtin(entry: (&str, &[u8], &str)) -> Result<Loaded, SystemsError> {
    let (stem, weights, sidecar) = entry;
    let label = Path::new("assets/models").join(format!("{stem}.safetensors"));
    Ok(checkpoint::load_bytes(weights, sidecar, &label)?)
}

/// Refuses a checkpoint whose normalisation would divide by zero or is not finite (a
/// feature constant in its training data, or a damaged sidecar).
pub fn check_normalisation(loaded: &Loaded) -> Result<(), SystemsError> {
    let n = &loaded.sidecar.normalisation;
    let bad = |what: String| {
        Err(SystemsError::Scenario(format!(
            "model {}: its sidecar's {what}; a model normalised so cannot be used (retrain it)",
            loaded.source.display()
        )))
    };
    for (i, (m, s)) in n.input_mean.iter().zip(&n.input_std).enumerate() {
        let name = loaded.sidecar.features.get(i).map_or("?", String::as_str);
        if !(s.is_finite() && *s > 0.0) {
            return bad(format!(
                "input_std[{i}] (feature {name}) is {s}, expected > 0"
            ));
        }
        if !m.is_finite() {
            return bad(format!("input_mean[{i}] (feature {name}) is {m}"));
        }
    }
    if !(n.target_std.is_finite() && n.target_std > 0.0 && n.target_mean.is_finite()) {
        return bad(format!(
            "target normalisation is mean {} std {}, expected a finite mean and std > 0",
            n.target_mean, n.target_std
        ));
    }
    Ok(())
}

/// How many training standard deviations a scenario's coordinates may lie from the
/// mean of a model's coordinate features (a city spans about ±2.5).
const MAX_COORD_Z: f32 = 6.0;

/// Why `scenario` lies outside the area a model learned, if it does: a corner of its
/// grid is more than [`MAX_COORD_Z`] training standard deviations away in a latitude or
/// longitude feature (the synthetic city moved to latitude 60, say).
pub fn outside_domain(loaded: &Loaded, scenario: &Scenario) -> Option<String> {
    let n = &loaded.sidecar.normalisation;
    let corners =
        [scenario.grid.min, scenario.grid.max()].map(|p| scenario.projection.to_lonlat(p));
    for (i, f) in loaded.sidecar.features.iter().enumerate() {
        let lat = f.ends_with("_lat");
        if !(lat || f.ends_with("_lon")) {
            continue;
        }
        let (Some(m), Some(s)) = (n.input_mean.get(i), n.input_std.get(i)) else {
            continue;
        };
        for c in corners {
            let v = (if lat { c.1 } else { c.0 }) as f32;
            let z = (v - m) / s;
            if z.is_nan() || z.abs() > MAX_COORD_Z {
                return Some(format!(
                    "the scenario's {f} reaches {v:.3}, {z:.0} standard deviations from the \
                     model's training mean {m:.3} (at most {MAX_COORD_Z})"
                ));
            }
        }
    }
    None
}

/// The built-in checkpoint if it was trained on `scenario` (same stamp, and the scenario
/// inside the area it learned; a stamp that matches a city moved elsewhere falls back
/// with a warning).
fn builtin_for(
    entry: Option<(&'static str, &'static [u8], &'static str)>,
    scenario: &Scenario,
) -> Result<Option<Loaded>, SystemsError> {
    let (loaded, warning) = builtin_applies(entry, scenario)?;
    if let Some(w) = warning {
        eprintln!("warning: {w}");
    }
    Ok(loaded)
}

/// [`builtin_for`] without printing: the checkpoint if it applies, else why not when the
/// reason deserves a warning (the stamp matches, the place does not).
fn builtin_applies(
    entry: Option<(&'static str, &'static [u8], &'static str)>,
    scenario: &Scenario,
) -> Result<(Option<Loaded>, Option<String>), SystemsError> {
    let Some(entry) = entry else {
        return Ok((None, None));
    };
    let loaded = load_builtin(entry)?;
    let here = ScenarioStamp::of(scenario);
    if !ScenarioStamp::recorded(&loaded).is_some_and(|r| r.matches(&here)) {
        return Ok((None, None));
    }
    check_normalisation(&loaded)?;
    if let Some(why) = outside_domain(&loaded, scenario) {
        let w = format!(
            "not using the built-in {}: {why}; the non-learned model runs instead",
            loaded.source.display()
        );
        return Ok((None, Some(w)));
    }
    Ok((Some(loaded), None))
}

/// A checkpoint named by path: loaded, its normalisation checked, and refused where the
/// scenario lies outside the area it learned.
fn checkpoint_for(path: &str, scenario: &Scenario) -> Result<Loaded, SystemsError> {
    let loaded = checkpoint::load_file(Path::new(path))?;
    check_normalisation(&loaded)?;
    if let Some(why) = outside_domain(&loaded, scenario) {
        return Err(SystemsError::Scenario(format!("model {path}: {why}")));
    }
    Ok(loaded)
}

/// The travel-time provider `models.eta` names.
pub fn travel_times(
    config: &SimConfig,
    scenario: &Scenario,
) -> Result<Box<dyn TravelTimeProvider>, SystemsError> {
    // `road`: the movement model's own times (free-flow road time × congestion, or the
    // straight line's detour and speed).
    let router = scenario.router(config)?;
    let road =
        || -> Box<dyn TravelTimeProvider> { Box::new(scenario.leg_profile(&router, config)) };
    match config.models.eta.as_str() {
        "road" => Ok(road()),
        "auto" => match builtin_for(builtin::ETA, scenario)? {
            Some(loaded) => Ok(Box::new(eta::LearnedEta::new(loaded, scenario)?)),
            None => Ok(road()),
        },
        path => {
            let loaded = checkpoint_for(path, scenario)?;
            Ok(Box::new(eta::LearnedEta::new(loaded, scenario)?))
        }
    }
}

/// The demand model `models.demand` names.
pub fn demand_model(
    config: &SimConfig,
    scenario: &Scenario,
) -> Result<Box<dyn DemandModel>, SystemsError> {
    let start = config.start_time()?;
    let ha = || {
        HistoricalAverage::from_trips(
            &scenario.history,
            start,
            &scenario.grid,
            scenario.history_span,
        )
        .scaled(scenario.history_weight)
    };
    match config.models.demand.as_str() {
        "historical" => Ok(Box::new(ha())),
        "auto" => {
            match builtin_for(builtin::DEMAND, scenario)? {
                // The shipped CNN learned counts at the synthetic city's own density.
                Some(loaded) if scenario.history_weight == 1.0 => Ok(Box::new(
                    demand::CnnDemand::new(loaded, config, scenario, ha())?,
                )),
                _ => Ok(Box::new(ha())),
            }
        }
        path => {
            let loaded = checkpoint_for(path, scenario)?;
            Ok(Box::new(demand::CnnDemand::new(
                loaded,
                config,
                scenario,
                ha(),
            )?))
        }
    }
}

/// Checksums of the checkpoints a run of `policy` uses (`model.eta`, `model.demand`,
/// `model.dqn`: SHA-256 of the safetensors bytes), for the manifest's inputs.
pub fn model_inputs(
    config: &SimConfig,
    scenario: &Scenario,
    policy: &str,
) -> Result<Vec<movi_engine::manifest::InputChecksum>, SystemsError> {
    use sha2::{Digest, Sha256};
    let digest = |bytes: &[u8]| format!("{:x}", Sha256::digest(bytes));
    let mut out = Vec::new();
    let mut add = |name: &str,
                   choice: &str,
                   builtin: Option<(&str, &[u8], &str)>,
                   auto_applies: bool|
     -> Result<(), SystemsError> {
        let sha = match choice {
            "auto" => builtin.filter(|_| auto_applies).map(|b| digest(b.1)),
            "road" | "historical" => None,
            path => Some(movi_engine::manifest::file_sha256(Path::new(path))?),
        };
        if let Some(sha256) = sha {
            out.push(movi_engine::manifest::InputChecksum {
                name: format!("{name} ({choice})"),
                sha256,
            });
        }
        Ok(())
    };
    let trained_here = |b: Option<(&'static str, &'static [u8], &'static str)>| {
        builtin_applies(b, scenario).is_ok_and(|(l, _)| l.is_some())
    };
    add(
        "model.eta",
        &config.models.eta,
        builtin::ETA,
        trained_here(builtin::ETA),
    )?;
    add(
        "model.demand",
        &config.models.demand,
        builtin::DEMAND,
        trained_here(builtin::DEMAND) && scenario.history_weight == 1.0,
    )?;
    if policy.starts_with("dqn") {
        let path = crate::policies::dqn::network::model_path(config);
        let shipped = if path == "auto" {
            let here = ScenarioStamp::of(scenario);
            let (entry, _) = crate::policies::dqn::network::auto_choice(Some(&here))
                .map_err(|e| SystemsError::Scenario(e.to_string()))?;
            Some(entry)
        } else {
            None
        };
        add("model.dqn", &path, shipped, true)?;
    }
    Ok(out)
}
