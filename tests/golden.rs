//! Golden summaries: the headline metrics of fixed runs, checked against files in
//! `tests/goldenfiles/`. A change in behaviour shows up here first. After an intended
//! change, regenerate with `UPDATE_GOLDEN=1 cargo test --test golden` and explain the
//! difference in the commit message.

mod common;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::SimulationBuilder;
use std::path::Path;

fn golden(name: &str, config: &SimConfig) {
    let scenario = Scenario::synthetic(config).unwrap();
    let mut sim = SimulationBuilder::new(config, &scenario).build().unwrap();
    sim.run(|_| {}).unwrap();
    let s = sim.finish().unwrap().summary;
    let text = format!(
        "policy = {}\nseed = {}\nfleet_size = {}\nrequests = {}\naccepted = {}\nrejected = {}\n\
         mean_wait_s = {:.6}\nidle_cruising_s_per_accepted = {:.6}\nutilisation_mean = {:.6}\n\
         utilisation_min = {:.6}\ndispatches = {}\n",
        s.policy,
        s.seed,
        s.fleet_size,
        s.requests,
        s.accepted,
        s.rejected,
        s.mean_wait_s.unwrap(),
        s.idle_cruising_s_per_accepted.unwrap(),
        s.utilisation_mean,
        s.utilisation_min,
        s.dispatches,
    );
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/goldenfiles")
        .join(name);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (run with UPDATE_GOLDEN=1 to create it)",
            path.display()
        )
    });
    assert_eq!(text, want, "golden summary {name} changed");
}

#[test]
fn default_day_no_dispatch_seed_1() {
    golden("default_none_seed1.txt", &SimConfig::default());
}

#[test]
fn saturday_no_dispatch_seed_7() {
    let mut c = SimConfig {
        seed: 7,
        ..Default::default()
    };
    c.sim.start = "2016-06-11T04:00:00".into();
    golden("saturday_none_seed7.txt", &c);
}
