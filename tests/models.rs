//! The learned models: the ETA perceptron beats its distance/speed baseline on real 2016
//! trips of another month; the demand CNN beats the historical average on the synthetic
//! city; runs use the shipped weights out of the box and refuse checkpoints for another
//! grid.

mod common;

use movi_engine::config::SimConfig;
use movi_engine::ingest::clean::{CleaningReport, CleaningRules};
use movi_engine::ingest::tlc::{TripFilter, read_trips};
use movi_engine::scenario::Scenario;
use movi_models::eta::{self, EtaSample, EtaTraining};
use movi_systems::SimulationBuilder;
use movi_systems::learned;

fn tlc_samples(file: &str) -> (Vec<EtaSample>, CleaningReport) {
    let rules = CleaningRules::default();
    let filter = TripFilter::rules_only(&rules);
    let mut report = CleaningReport::default();
    let path = common::data().join("trips").join(file);
    let trips = read_trips(&path, 0, &filter, &mut report).unwrap();
    (learned::eta::samples_from_clean(&trips), report)
}

#[test]
fn eta_trained_on_may_beats_the_distance_baseline_on_june() {
    let (may, report) = tlc_samples("yellow_tripdata_2016-05.sample.csv");
    // Dirty rows are dropped and counted, not silently kept.
    assert!(report.dropped_total() > 0 && report.rows_kept as usize == may.len());
    let (june, _) = tlc_samples("yellow_tripdata_2016-06.sample.csv");
    let mut training = EtaTraining::default();
    training.fit.epochs = 8;
    let (model, rep) = eta::train(&may, &training, "test", &mut |_| {}).unwrap();
    assert!(
        rep.validation_rmse_min < rep.baseline_validation_rmse_min,
        "{rep:?}"
    );
    let refs: Vec<&EtaSample> = june.iter().collect();
    let rows: Vec<[f32; 9]> = june.iter().map(|s| s.features).collect();
    let pred = model.predict_minutes(&rows).unwrap();
    let base: Vec<f32> = june
        .iter()
        .map(|s| (rep.baseline[0] + rep.baseline[1] * s.features[8] as f64) as f32)
        .collect();
    let (m, b) = (eta::rmse(&refs, &pred), eta::rmse(&refs, &base));
    assert!(
        m < 0.9 * b,
        "June RMSE: model {m:.3} min, baseline {b:.3} min"
    );
    // Near the paper's 4.74 minutes on May 2016.
    assert!(m < 6.0, "June RMSE {m:.3} min");
}

fn small_city(history_days: u32) -> SimConfig {
    let mut c = SimConfig::default();
    c.synthetic.avenues = 6;
    c.synthetic.streets = 60;
    c.synthetic.weekday_requests = 12_000.0;
    c.synthetic.hotspots = 4;
    c.demand.history_days = history_days;
    c
}

#[test]
fn demand_cnn_beats_the_historical_average_on_the_synthetic_city() {
    let c = small_city(14);
    let scenario = Scenario::synthetic(&c).unwrap();
    let series = learned::demand::series(
        &scenario.history,
        c.start_time().unwrap(),
        &scenario.grid,
        scenario.history_span,
    );
    assert_eq!(series.maps.len(), 14 * 48);
    let mut training = movi_models::demand_cnn::DemandTraining::default();
    training.fit.epochs = 4;
    let (_, rep) = movi_models::demand_cnn::train(&series, &training, "test", &mut |_| {}).unwrap();
    assert!(
        rep.curve.last().unwrap().train_loss < rep.curve[0].train_loss,
        "{rep:?}"
    );
    assert!(
        rep.validation_rmse < rep.baseline_validation_rmse,
        "CNN {:.4} vs historical average {:.4}",
        rep.validation_rmse,
        rep.baseline_validation_rmse
    );
}

#[test]
fn the_default_run_uses_the_shipped_models_and_another_grid_falls_back() {
    let c = SimConfig::default();
    let s = Scenario::synthetic(&c).unwrap();
    let sim = SimulationBuilder::new(&c, &s).build().unwrap();
    assert!(
        sim.demand_model_name().starts_with("demand_cnn:"),
        "{}",
        sim.demand_model_name()
    );
    assert!(
        sim.travel_times_name().starts_with("eta_mlp:"),
        "{}",
        sim.travel_times_name()
    );
    // `auto` on a city the weights were not trained on: the non-learned models.
    let other = small_city(7);
    let s2 = Scenario::synthetic(&other).unwrap();
    let sim = SimulationBuilder::new(&other, &s2).build().unwrap();
    assert_eq!(sim.demand_model_name(), "historical_average");
    assert_eq!(sim.travel_times_name(), "congested_road_times");
}

#[test]
fn a_demand_checkpoint_for_another_grid_is_a_clear_error() {
    let dir = common::temp_dir("models-grid");
    // Write the shipped CNN to disk and name it explicitly for a smaller city.
    let entry = learned::builtin::DEMAND.expect("assets/models/demand-synthetic is shipped");
    let path = dir.join("demand.safetensors");
    std::fs::write(&path, entry.1).unwrap();
    std::fs::write(dir.join("demand.json"), entry.2).unwrap();
    let mut c = small_city(7);
    c.models.demand = path.display().to_string();
    let s = Scenario::synthetic(&c).unwrap();
    let err = SimulationBuilder::new(&c, &s)
        .build()
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("demand.safetensors") && err.contains("grid") && err.contains("145 × 26"),
        "{err}"
    );
    // A missing sidecar names the file it wanted.
    std::fs::remove_file(dir.join("demand.json")).unwrap();
    let err = SimulationBuilder::new(&c, &s)
        .build()
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("demand.json"), "{err}");
}

#[test]
fn the_manifest_records_the_checksums_of_the_models_a_run_used() {
    use sha2::{Digest, Sha256};
    let mut c = SimConfig::default();
    c.sim.duration_min = 60;
    let s = Scenario::synthetic(&c).unwrap();
    let dir = common::temp_dir("models-manifest");
    let report =
        movi_systems::run_to_dir(&c, &s, &dir, &movi_systems::BuildInfo::default(), |_| {})
            .unwrap();
    let asset = |f: &str| {
        let bytes = std::fs::read(std::path::Path::new("assets/models").join(f)).unwrap();
        format!("{:x}", Sha256::digest(bytes))
    };
    let find = |n: &str| {
        report
            .manifest
            .inputs
            .iter()
            .find(|i| i.name == n)
            .map(|i| i.sha256.clone())
    };
    assert_eq!(
        find("model.eta (auto)"),
        Some(asset("eta-synthetic.safetensors"))
    );
    assert_eq!(
        find("model.demand (auto)"),
        Some(asset("demand-synthetic.safetensors"))
    );
    // No DQN ran, so none is recorded.
    assert_eq!(find("model.dqn (auto)"), None);
}
