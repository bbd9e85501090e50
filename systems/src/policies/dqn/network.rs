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

/// Loads the network `models.dqn` names for `config`, without checking it against the run;
/// returns it with its source's name.
pub fn load_unchecked(config: &SimConfig) -> Result<(QModel, String), PolicyBuildError> {
    let path = model_path(config);
    let loaded = match path.as_str() {
        "auto" => {
            let entry = crate::learned::builtin::DQN.ok_or_else(|| {
                fail("no Q-network was shipped in assets/models/ at build time; train one with `movi train dqn` and set models.dqn = PATH".into())
            })?;
            crate::learned::load_builtin(entry).map_err(|e| fail(e.to_string()))?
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
            movi_models::checkpoint::load_file(file).map_err(|e| fail(e.to_string()))?
        }
    };
    let source = loaded.source.display().to_string();
    let model = QModel::from_loaded(loaded).map_err(|e| fail(e.to_string()))?;
    Ok((model, source))
}

/// Loads and checks the network for `config`; returns it with the check's warnings.
pub fn load_checked(config: &SimConfig) -> Result<(QModel, Vec<String>), PolicyBuildError> {
    let (model, source) = load_unchecked(config)?;
    let warnings = check(&model, &source, config).map_err(fail)?;
    Ok((model, warnings))
}

/// Gives a run without an explicit λ the λ its network was trained with (the CLI calls
/// this for `dqn` and `dqn-star` when neither `--lambda`, `--set dispatch.lambda` nor the
/// config file set it). Returns the adopted λ and the network's name; nothing when the
/// network records none or `models.dqn` is a per-λ template (then λ picks the network).
pub fn adopt_lambda(config: &mut SimConfig) -> Result<Option<(f32, String)>, PolicyBuildError> {
    if per_lambda(config) {
        return Ok(None);
    }
    let (model, source) = load_unchecked(config)?;
    Ok(recorded(&model).lambda.map(|l| {
        config.dispatch.lambda = l;
        (l, source)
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
    fn a_per_lambda_path_names_the_network_to_train() {
        let mut c = SimConfig::default();
        c.models.dqn = "/nonexistent/dqn-l{lambda}.safetensors".into();
        c.dispatch.lambda = 12.5;
        assert_eq!(model_path(&c), "/nonexistent/dqn-l12.5.safetensors");
        let e = load_checked(&c).unwrap_err().to_string();
        assert!(
            e.contains("movi train dqn --lambda 12.5 --out /nonexistent/dqn-l12.5.safetensors"),
            "{e}"
        );
        assert_eq!(adopt_lambda(&mut c).unwrap(), None);
    }
}
