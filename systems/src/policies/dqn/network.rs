//! Which Q-network a run uses, and what it was trained with.
//!
//! λ and the input scaling belong to the network: `movi train dqn` records both in the
//! sidecar (`training.lambda`, `training.feature_scale`, `training.feature_constant`). A
//! run whose `dispatch.lambda` or `dqn.feature_scale` differs from the network's is refused,
//! naming both; the CLI gives a run without an explicit λ the network's
//! ([`adopt_lambda`]). `models.dqn` may hold `{lambda}`, so one path names one network per
//! λ — what a sweep over λ needs. Checkpoints written before these fields existed load
//! with a warning naming the file: no λ means no check, and a recorded training without a
//! feature scale was trained with the mean normalisation, so it runs with it.

use super::features::Scaling;
use crate::learned::{ScenarioStamp, builtin, load_builtin};
use crate::policies::PolicyBuildError;
use movi_engine::config::SimConfig;
use movi_models::qnet::QModel;

/// What a checkpoint's sidecar says about its training.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// The reward's λ, if recorded.
    pub lambda: Option<f32>,
    /// The input scaling, if recorded.
    pub scaling: Option<Scaling>,
    /// Trained before scalings were recorded (a training record without one): mean.
    pub legacy: bool,
}

/// Reads the training record of `model`'s sidecar (an untrained network records nothing).
pub fn recorded(model: &QModel) -> Recorded {
    let t = &model.sidecar.training;
    let lambda = t.get("lambda").and_then(|v| v.as_f64()).map(|v| v as f32);
    let constant = t
        .get("feature_constant")
        .and_then(|v| v.as_f64())
        .map(|v| v as f32);
    let scaling = match t.get("feature_scale").and_then(|v| v.as_str()) {
        Some("fixed") => constant.map(Scaling::Fixed),
        Some("mean") => Some(Scaling::Mean),
        _ => None,
    };
    Recorded {
        lambda,
        scaling,
        legacy: t.is_object() && t.get("feature_scale").is_none(),
    }
}

/// The sidecar fields `movi train dqn` records for a run's config.
pub fn record(config: &SimConfig) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    m.insert("lambda".into(), serde_json::json!(config.dispatch.lambda));
    m.insert(
        "feature_scale".into(),
        serde_json::json!(config.dqn.feature_scale.name()),
    );
    m.insert(
        "feature_constant".into(),
        serde_json::json!(config.dqn.feature_constant),
    );
    m.insert(
        "max_move_min".into(),
        serde_json::json!(max_move_min(config)),
    );
    m
}

/// The longest sensible move, minutes: `dqn.max_move_min`, else the RHC cycle.
pub fn max_move_min(config: &SimConfig) -> f32 {
    config
        .dqn
        .max_move_min
        .unwrap_or(config.dispatch.cycle_min as f32)
}

/// The move limit `model` runs with, minutes: `dqn.max_move_min` when the run sets it, else
/// the limit the network was trained with (its record's `max_move_min`, or its training
/// config's `dqn.max_move_min` for checkpoints from before that), else the RHC cycle.
pub fn max_move_for(model: &QModel, config: &SimConfig) -> f32 {
    if let Some(m) = config.dqn.max_move_min {
        return m;
    }
    let t = &model.sidecar.training;
    t.get("max_move_min")
        .or_else(|| t.get("dqn").and_then(|d| d.get("max_move_min")))
        .and_then(|v| v.as_f64())
        .map_or_else(|| max_move_min(config), |m| m as f32)
}

/// The scaling `model` runs with: the recorded one, the mean for a legacy network, the
/// config's for an untrained one.
pub fn scaling_for(model: &QModel, config: &SimConfig) -> Scaling {
    let r = recorded(model);
    match (r.scaling, r.legacy) {
        (Some(s), _) => s,
        (None, true) => Scaling::Mean,
        (None, false) => Scaling::of(config.dqn.feature_scale, config.dqn.feature_constant),
    }
}

fn describe(s: Scaling) -> String {
    match s {
        Scaling::Fixed(k) => format!("`fixed` (counts ÷ {k})"),
        Scaling::Mean => "`mean` (each map ÷ its mean)".into(),
    }
}

/// `dispatch.lambda` as a path or directory name writes it (`10`, `12.5`).
pub fn lambda_label(lambda: f32) -> String {
    format!("{lambda}")
}

/// The checkpoint `models.dqn` names for this config (`{lambda}` filled in), or `auto`.
pub fn model_path(config: &SimConfig) -> String {
    config
        .models
        .dqn
        .replace("{lambda}", &lambda_label(config.dispatch.lambda))
}

/// Whether `models.dqn` is a per-λ template.
pub fn per_lambda(config: &SimConfig) -> bool {
    config.models.dqn.contains("{lambda}")
}

/// Checks a loaded network against the run; returns warnings (legacy checkpoints) or an
/// error naming both sides of a mismatch.
pub fn check(model: &QModel, source: &str, config: &SimConfig) -> Result<Vec<String>, String> {
    let r = recorded(model);
    let mut warnings = Vec::new();
    let asked = config.dispatch.lambda;
    match r.lambda {
        Some(l) if l != asked => {
            return Err(format!(
                "the Q-network {source} was trained with λ = {l}, this run asks for λ = {asked}: \
                 a DQN's λ is fixed by its training; train one with `movi train dqn --lambda \
                 {asked} --out FILE` and set models.dqn to it (a path may hold {{lambda}}, one \
                 network per λ), or run without --lambda to use the network's λ = {l}"
            ));
        }
        Some(_) => {}
        None if model.sidecar.training.is_object() => warnings.push(format!(
            "the Q-network {source} records no training λ (written before networks carried \
             it): running it as λ = {asked} unchecked"
        )),
        None => {}
    }
    let wanted = Scaling::of(config.dqn.feature_scale, config.dqn.feature_constant);
    match (r.scaling, r.legacy) {
        (Some(s), _) if s != wanted => {
            return Err(format!(
                "the Q-network {source} was trained with feature scale {}, this run asks for {}: \
                 set dqn.feature_scale (and dqn.feature_constant) to the network's, or retrain it",
                describe(s),
                describe(wanted)
            ));
        }
        (None, true) => warnings.push(format!(
            "the Q-network {source} records no feature scale (trained before fixed scales): \
             it runs with the mean normalisation it was trained with; retrain it with \
             dqn.feature_scale = \"fixed\""
        )),
        _ => {}
    }
    Ok(warnings)
}

fn fail(message: String) -> PolicyBuildError {
    PolicyBuildError::Scenario {
        policy: "dqn".into(),
        message,
    }
}

/// A shipped network: its `assets/models` stem, weights and sidecar.
pub type Shipped = (&'static str, &'static [u8], &'static str);

/// The shipped network `models.dqn = "auto"` runs on a scenario stamped `here`: the one
/// trained on that city ([`ScenarioStamp::matches`]: same grid, road network or straight
/// model, and area) — `dqn-nyc` on the paper's whole-NYC grid, `dqn-synthetic` on the
/// synthetic city — else `dqn-synthetic` with a warning that it learned another city.
/// `here = None` (no scenario at hand) takes `dqn-synthetic` without a word.
pub fn auto_choice(
    here: Option<&ScenarioStamp>,
) -> Result<(Shipped, Option<String>), PolicyBuildError> {
    let shipped: Vec<Shipped> = [builtin::DQN, builtin::DQN_NYC]
        .into_iter()
        .flatten()
        .collect();
    let fallback = builtin::DQN.or(builtin::DQN_NYC).ok_or_else(|| {
        fail("no Q-network was shipped in assets/models/ at build time; train one with `movi train dqn` and set models.dqn = PATH".into())
    })?;
    let Some(here) = here else {
        return Ok((fallback, None));
    };
    let mut trained_on = Vec::new();
    for entry in shipped {
        let loaded = load_builtin(entry).map_err(|e| fail(e.to_string()))?;
        match ScenarioStamp::recorded(&loaded) {
            Some(r) if r.matches(here) => return Ok((entry, None)),
            Some(r) => trained_on.push(format!(
                "{} ({}, grid {} × {})",
                entry.0, r.name, r.grid[0], r.grid[1]
            )),
            None => trained_on.push(format!("{} (no scenario recorded)", entry.0)),
        }
    }
    let note = format!(
        "no shipped Q-network was trained on this scenario ({}, grid {} × {}, network {}): \
         running assets/models/{}.safetensors, which learned another city; the shipped ones: \
         {}. For results about this city train one on it (`movi train dqn --scenario DIR \
         --out FILE`) and set models.dqn = FILE",
        here.name,
        here.grid[0],
        here.grid[1],
        short(&here.network_sha256),
        fallback.0,
        trained_on.join(", ")
    );
    Ok((fallback, Some(note)))
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// Loads the network `models.dqn` names for `config` (for `auto`, the shipped one trained on
/// the scenario stamped `here`, see [`auto_choice`]), without checking it against the run;
/// returns it with its source's name and a note when `auto` fell back to another city's.
pub fn load_unchecked(
    config: &SimConfig,
    here: Option<&ScenarioStamp>,
) -> Result<(QModel, String, Option<String>), PolicyBuildError> {
    let path = model_path(config);
    let (loaded, note) = match path.as_str() {
        "auto" => {
            let (entry, note) = auto_choice(here)?;
            (load_builtin(entry).map_err(|e| fail(e.to_string()))?, note)
        }
        p => {
            let file = std::path::Path::new(p);
            if !file.exists() {
                let l = lambda_label(config.dispatch.lambda);
                return Err(fail(format!(
                    "no Q-network at {p} (models.dqn = `{}`, λ = {l}); train it with \
                     `movi train dqn --lambda {l} --out {p}`",
                    config.models.dqn
                )));
            }
            let loaded =
                movi_models::checkpoint::load_file(file).map_err(|e| fail(e.to_string()))?;
            // A network named by path runs where it is asked to, but not silently on a city
            // it did not learn.
            let note = match (here, ScenarioStamp::recorded(&loaded)) {
                (Some(here), Some(r)) if !r.matches(here) => Some(format!(
                    "the Q-network {p} was trained on scenario {} (grid {} × {}, network {}), \
                     this run's is {} (grid {} × {}, network {}): its values describe another city",
                    r.name,
                    r.grid[0],
                    r.grid[1],
                    short(&r.network_sha256),
                    here.name,
                    here.grid[0],
                    here.grid[1],
                    short(&here.network_sha256)
                )),
                _ => None,
            };
            (loaded, note)
        }
    };
    let source = loaded.source.display().to_string();
    let model = QModel::from_loaded(loaded).map_err(|e| fail(e.to_string()))?;
    Ok((model, source, note))
}

/// Loads and checks the network for `config` on the scenario stamped `here`; returns it with
/// the check's warnings (and `auto`'s, when it fell back to another city's network).
pub fn load_checked(
    config: &SimConfig,
    here: Option<&ScenarioStamp>,
) -> Result<(QModel, Vec<String>), PolicyBuildError> {
    let (model, source, note) = load_unchecked(config, here)?;
    let mut warnings: Vec<String> = note.into_iter().collect();
    warnings.extend(check(&model, &source, config).map_err(fail)?);
    Ok((model, warnings))
}

/// Gives a run without an explicit λ the λ its network was trained with (the CLI calls
/// this for `dqn` and `dqn-star` when neither `--lambda`, `--set dispatch.lambda` nor the
/// config file set it). Returns the adopted λ and the network's name; nothing when the
/// network records none or `models.dqn` is a per-λ template (then λ picks the network).
pub fn adopt_lambda(
    config: &mut SimConfig,
    here: Option<&ScenarioStamp>,
) -> Result<Option<(f32, String)>, PolicyBuildError> {
    if per_lambda(config) {
        return Ok(None);
    }
    let (model, source, _) = load_unchecked(config, here)?;
    Ok(recorded(&model).lambda.map(|l| {
        config.dispatch.lambda = l;
        (l, source)
    }))
}

/// Whether a TOML configuration document sets `dispatch.lambda` itself (then λ is the
/// run's, not the network's). Text that is not TOML sets nothing; parsing the config
/// reports it.
pub fn lambda_set_in_toml(text: &str) -> bool {
    toml::from_str::<toml::Table>(text)
        .is_ok_and(|t| t.get("dispatch").and_then(|d| d.get("lambda")).is_some())
}

/// Readies a `dqn` or `dqn-star` run on the scenario stamped `here` (`movi run`, sweeps,
/// `movi.run`): adopts the network's λ unless λ was set `explicit`ly, then checks the
/// network against the run. Returns lines to tell the user (the λ adopted, warnings about
/// old checkpoints or a shipped network that learned another city). Other policies: nothing.
pub fn prepare_run(
    config: &mut SimConfig,
    explicit: bool,
    here: Option<&ScenarioStamp>,
) -> Result<Vec<String>, PolicyBuildError> {
    if !config.dispatch.policy.starts_with("dqn") {
        return Ok(Vec::new());
    }
    let mut notes = Vec::new();
    if !explicit && let Some((l, source)) = adopt_lambda(config, here)? {
        notes.push(format!(
            "λ = {l}, the λ the Q-network {source} was trained with"
        ));
    }
    let (_, warnings) = load_checked(config, here)?;
    notes.extend(warnings.into_iter().map(|w| format!("warning: {w}")));
    Ok(notes)
}

/// The stamp `models.dqn = "auto"` chooses a shipped network by, for a run of `config` on
/// `scenario_dir` (or the synthetic city): `None` unless the run is a DQN on `auto` (the
/// stamp of a prepared scenario costs loading it).
pub fn auto_stamp(
    config: &SimConfig,
    scenario_dir: Option<&std::path::Path>,
) -> Result<Option<ScenarioStamp>, crate::SystemsError> {
    if !config.dispatch.policy.starts_with("dqn") || model_path(config) != "auto" {
        return Ok(None);
    }
    Ok(Some(match scenario_dir {
        Some(dir) => ScenarioStamp::of(&movi_engine::prepared::load(dir, config)?),
        None => ScenarioStamp::of_synthetic(config)?,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_models::qnet::Config;

    fn model(training: serde_json::Value) -> QModel {
        let mut m = QModel::new(&Config::default(), 1, "test").unwrap();
        m.sidecar.training = training;
        m
    }

    #[test]
    fn a_network_refuses_another_lambda_or_scale_and_names_both() {
        let mut c = SimConfig::default();
        c.dispatch.lambda = 20.0;
        let m = model(serde_json::Value::Object(record(&{
            let mut t = c.clone();
            t.dispatch.lambda = 10.0;
            t
        })));
        let e = check(&m, "net.safetensors", &c).unwrap_err();
        assert!(e.contains("λ = 10") && e.contains("λ = 20"), "{e}");
        c.dispatch.lambda = 10.0;
        assert_eq!(check(&m, "net.safetensors", &c), Ok(vec![]));
        c.dqn.feature_scale = movi_engine::config::FeatureScale::Mean;
        let e = check(&m, "net.safetensors", &c).unwrap_err();
        assert!(
            e.contains("`fixed` (counts ÷ 100)") && e.contains("`mean`"),
            "{e}"
        );
        assert_eq!(scaling_for(&m, &c), Scaling::Fixed(100.0));
    }

    #[test]
    fn a_network_runs_with_the_move_limit_it_learned_unless_the_run_sets_one() {
        let mut c = SimConfig::default();
        let cycle = c.dispatch.cycle_min as f32;
        assert_eq!(max_move_for(&model(serde_json::Value::Null), &c), cycle);
        let legacy = model(serde_json::json!({"dqn": {"max_move_min": 20.0}}));
        assert_eq!(max_move_for(&legacy, &c), 20.0);
        let recorded =
            model(serde_json::json!({"max_move_min": 12.0, "dqn": {"max_move_min": null}}));
        assert_eq!(max_move_for(&recorded, &c), 12.0);
        c.dqn.max_move_min = Some(7.0);
        assert_eq!(max_move_for(&recorded, &c), 7.0);
    }

    #[test]
    fn a_legacy_network_runs_as_trained_with_warnings_naming_the_file() {
        let c = SimConfig::default();
        // Trained before λ and scales were recorded.
        let m = model(serde_json::json!({"seed": 1, "steps": 20000}));
        let w = check(&m, "old.safetensors", &c).unwrap();
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w.iter().all(|w| w.contains("old.safetensors")), "{w:?}");
        assert_eq!(scaling_for(&m, &c), Scaling::Mean);
        // An untrained network follows the config and warns about nothing.
        let fresh = model(serde_json::Value::Null);
        assert_eq!(check(&fresh, "fresh", &c), Ok(vec![]));
        assert_eq!(scaling_for(&fresh, &c), Scaling::Fixed(100.0));
    }

    #[test]
    fn auto_runs_the_shipped_network_trained_on_the_city_and_warns_elsewhere() {
        // The synthetic city's layout is what dqn-synthetic learned.
        let here = ScenarioStamp::of_synthetic(&SimConfig::default()).unwrap();
        let ((stem, _, _), note) = auto_choice(Some(&here)).unwrap();
        assert_eq!((stem, note), ("dqn-synthetic", None));
        // Without a scenario at hand: dqn-synthetic, silently (as before stamps were used).
        assert_eq!(auto_choice(None).unwrap().0.0, "dqn-synthetic");
        // Another grid, or the same grid somewhere else: the fallback, with a warning.
        let mut other = here.clone();
        other.grid = [10, 10];
        let ((stem, _, _), note) = auto_choice(Some(&other)).unwrap();
        assert_eq!(stem, "dqn-synthetic");
        assert!(note.unwrap().contains("grid 10 × 10"));
        let mut moved = here.clone();
        moved.area = moved.area.map(|[a, b, c, d]| [a, b + 1.0, c, d + 1.0]);
        assert!(
            !ScenarioStamp {
                area: None,
                ..here.clone()
            }
            .matches(&other)
        );
        assert!(
            !here.matches(&moved)
                && ScenarioStamp {
                    area: None,
                    ..here.clone()
                }
                .matches(&moved)
        );
    }

    #[test]
    fn a_network_named_by_path_warns_on_a_city_it_did_not_learn() {
        let c = SimConfig::default();
        let here = ScenarioStamp::of_synthetic(&c).unwrap();
        let mut elsewhere = here.clone();
        elsewhere.name = "elsewhere".into();
        elsewhere.grid = [10, 10];
        let mut training = record(&c);
        training.insert("scenario".into(), serde_json::to_value(&elsewhere).unwrap());
        let m = model(serde_json::Value::Object(training.clone()));
        let dir = std::env::temp_dir().join(format!("movi-network-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("elsewhere.safetensors");
        m.save(&path).unwrap();
        let mut run = c.clone();
        run.models.dqn = path.display().to_string();
        let (_, w) = load_checked(&run, Some(&here)).unwrap();
        assert!(
            w.len() == 1 && w[0].contains("trained on scenario elsewhere (grid 10 × 10"),
            "{w:?}"
        );
        // Trained here: nothing to say.
        training.insert("scenario".into(), serde_json::to_value(&here).unwrap());
        model(serde_json::Value::Object(training))
            .save(&path)
            .unwrap();
        assert_eq!(
            load_checked(&run, Some(&here)).unwrap().1,
            Vec::<String>::new()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_per_lambda_path_names_the_network_to_train() {
        let mut c = SimConfig::default();
        c.models.dqn = "/nonexistent/dqn-l{lambda}.safetensors".into();
        c.dispatch.lambda = 12.5;
        assert_eq!(model_path(&c), "/nonexistent/dqn-l12.5.safetensors");
        let e = load_checked(&c, None).unwrap_err().to_string();
        assert!(
            e.contains("movi train dqn --lambda 12.5 --out /nonexistent/dqn-l12.5.safetensors"),
            "{e}"
        );
        assert_eq!(adopt_lambda(&mut c, None).unwrap(), None);
    }
}
