//! The DQN policy: masks never allow an illegal move, a saved and reloaded network acts
//! identically, training is deterministic under a seed and resumes bit-identically, α
//! holds a vehicle for its action cycle, λ and the feature scale belong to the network,
//! and the shipped weights lower the reject rate against no dispatch on several seeds.

mod common;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_models::qnet::{ACTIONS, Config, QModel, STAY};
use movi_systems::SimulationBuilder;
use movi_systems::policies::dqn::{self, Dqn};

#[test]
fn sensible_moves_stay_on_the_map_reachable_and_within_the_time_limit() {
    let c = SimConfig::default();
    let s = Scenario::synthetic(&c).unwrap();
    let layout = dqn::layout(&c, &s);
    // By default no move is longer than the RHC cycle.
    assert_eq!(dqn::network::max_move_min(&c), c.dispatch.cycle_min as f32);
    let limit_s = dqn::network::max_move_min(&c) * 60.0;
    let mut some_move = false;
    for region in 0..layout.regions.len() {
        for factor in [1.0f32, 2.5, 0.0] {
            let mask = layout.sensible(region, factor, limit_s);
            assert!(mask[STAY], "staying must always be allowed");
            for a in (0..ACTIONS).filter(|&a| a != STAY && mask[a]) {
                some_move = true;
                let t = layout
                    .target(region, a)
                    .expect("a sensible move stays on the map");
                let (from, to) = (
                    layout.table_index[region].expect("a moving vehicle's region is reachable"),
                    layout.table_index[t].expect("targets are reachable"),
                );
                assert!(layout.table.get(from, to) * factor <= limit_s);
            }
            // And every such move is sensible (the mask is read from times kept across
            // ticks: `RegionLayout::move_times`).
            for a in (0..ACTIONS).filter(|&a| !mask[a]) {
                let time = layout.target(region, a).and_then(|t| {
                    let from = layout.table_index[region]?;
                    Some(layout.table.get(from, layout.table_index[t]?) * factor)
                });
                assert!(
                    time.is_none_or(|s| !(s.is_finite() && s <= limit_s)),
                    "region {region}, move {a}: {time:?} s is within {limit_s} s"
                );
            }
        }
    }
    assert!(some_move, "no region has any sensible move");
}

#[test]
fn a_moves_auxiliary_values_are_its_position_and_length_on_the_map() {
    use dqn::features::AuxValues;
    let c = SimConfig::default();
    let s = Scenario::synthetic(&c).unwrap();
    let layout = dqn::layout(&c, &s);
    let (rows, cols) = (layout.rows as f32, layout.cols as f32);
    let calendar = [0.1, -0.2, 0.3, -0.4];
    for region in [0, 7, layout.regions.len() - 1] {
        let (r, c) = layout.row_col(region);
        let values = AuxValues::new(&layout, region, calendar);
        for a in 0..ACTIONS {
            let (dy, dx) = ((a / 15) as i64 - 7, (a % 15) as i64 - 7);
            let want = [
                0.1,
                -0.2,
                0.3,
                -0.4,
                if a == STAY { 1.0 } else { 0.0 },
                r as f32 / rows,
                c as f32 / cols,
                (r as f32 + dy as f32) / rows,
                (c as f32 + dx as f32) / cols,
                ((dy * dy + dx * dx) as f32).sqrt() / 98f32.sqrt(),
                0.0,
            ];
            let got = values.of(a, false);
            assert!(
                got.iter()
                    .zip(&want)
                    .all(|(g, w)| g.to_bits() == w.to_bits()),
                "region {region}, move {a}: {got:?} against {want:?}"
            );
            assert_eq!(values.of(a, true)[10], 1.0);
        }
    }
}

fn short_day(minutes: u32) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.duration_min = minutes;
    c.output.requests = false;
    c
}

fn run_with(c: &SimConfig, s: &Scenario, model: QModel) -> (movi_engine::output::SummaryRow, u64) {
    let policy = Dqn::new(c, s, model, false);
    let mut sim = SimulationBuilder::new(c, s)
        .policy(Box::new(policy))
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let out = sim.finish().unwrap();
    (out.summary.clone(), out.summary.dispatches)
}

#[test]
fn a_saved_and_reloaded_network_acts_identically() {
    let mut c = short_day(180);
    // Under the fixed scales an untrained network's main planes are small and it mostly
    // stays; the mean scaling makes it move, which is what this test needs to compare.
    c.dqn.feature_scale = movi_engine::config::FeatureScale::Mean;
    let s = Scenario::synthetic(&c).unwrap();
    let model = QModel::new(&Config::default(), 5, "test").unwrap();
    let dir = common::temp_dir("dqn-save");
    let path = dir.join("q.safetensors");
    model.save(&path).unwrap();
    let (a, dispatches) = run_with(&c, &s, model);
    let (b, _) = run_with(&c, &s, QModel::load(&path).unwrap());
    assert!(
        dispatches > 0,
        "an untrained network still moves some vehicles"
    );
    assert_eq!(a, b);
}

#[test]
fn training_is_deterministic_under_a_seed() {
    let c = small_training(60);
    let s = Scenario::synthetic(&c).unwrap();
    let train = || dqn::train::train(&c, &s, &Config::default(), 3, |_| {}).unwrap();
    let (x, y) = (train(), train());
    assert_eq!(x.log.len(), 60);
    assert!(
        x.log.iter().any(|l| l.loss.is_some()),
        "no gradient step was taken"
    );
    assert_eq!(x.log, y.log);
    let main = vec![0.5f32; movi_models::dqn::MAIN_LEN];
    let aux = vec![0.25f32; movi_models::dqn::AUX_LEN];
    assert_eq!(
        x.model.q_values(&main, &aux).unwrap(),
        y.model.q_values(&main, &aux).unwrap()
    );
}

fn small_training(steps: u32) -> SimConfig {
    let mut c = short_day(1440);
    c.fleet.size = 120;
    c.synthetic.weekday_requests = 6000.0;
    c.dqn.train_steps = steps;
    c.dqn.learn_start = 20;
    c.dqn.batch_size = 4;
    c.dqn.replay_capacity = 500;
    c
}

#[test]
fn a_resumed_training_ends_with_the_same_weights_as_an_uninterrupted_one() {
    let c = small_training(60);
    let s = Scenario::synthetic(&c).unwrap();
    let net = Config::default();
    let straight = dqn::train::train(&c, &s, &net, 3, |_| {}).unwrap();
    let dir = common::temp_dir("dqn-resume");
    let state = dqn::resume::state_path(&dir.join("q.safetensors"));
    // 30 steps with a checkpoint at step 30, as if interrupted there ...
    let first = dqn::train::Checkpointing {
        every: 30,
        path: Some(state.clone()),
        resume: false,
    };
    let mut half = c.clone();
    half.dqn.train_steps = 30;
    dqn::train::train_with(&half, &s, &net, 3, &first, |_| {}).unwrap();
    assert!(state.exists());
    // ... then 30 more from the state.
    let again = dqn::train::Checkpointing {
        resume: true,
        ..first
    };
    let resumed = dqn::train::train_with(&c, &s, &net, 3, &again, |_| {}).unwrap();
    assert_eq!(resumed.log, straight.log);
    assert_eq!(
        resumed.model.weights().unwrap(),
        straight.model.weights().unwrap(),
        "weights differ after resuming"
    );
    // A state is only resumed under the configuration it was made with.
    let mut other = c.clone();
    other.fleet.size = 121;
    other.dqn.learning_rate = 1e-3;
    let e = dqn::train::train_with(&other, &s, &net, 3, &again, |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("fleet.size (state: 120, now: 121)") && e.contains("dqn.learning_rate"),
        "{e}"
    );
    let e = dqn::train::train_with(&c, &s, &net, 4, &again, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("seed (state: 3, now: 4)"), "{e}");
}

#[test]
fn under_alpha_a_vehicle_that_sits_out_stays_for_its_action_cycle() {
    // Acting only (no gradient step), for a whole day, with α held fixed.
    let day = |alpha: f64| {
        let mut c = small_training(1400);
        c.dqn.learn_start = u32::MAX;
        c.dqn.alpha_start = alpha;
        c.dqn.alpha_steps = u32::MAX;
        let s = Scenario::synthetic(&c).unwrap();
        let t = dqn::train::train(&c, &s, &Config::default(), 5, |_| {}).unwrap();
        assert_eq!(t.episodes, 1);
        let acted: u64 = t.log.iter().map(|l| l.decisions).sum();
        let sat: u64 = t.log.iter().map(|l| l.sat_out).sum();
        (acted, acted + sat)
    };
    let (acted, due) = day(0.3);
    let share = acted as f64 / due as f64;
    assert!(
        (0.27..=0.33).contains(&share),
        "{acted} of {due} due vehicles acted ({share:.3}), expected about 30 %"
    );
    // A vehicle that sat out is not due again within its cycle: the day has about as many
    // due vehicles as with α = 1 (re-drawing every minute would make it about 3×).
    let (_, due_all) = day(1.0);
    let ratio = due as f64 / due_all as f64;
    assert!(
        (0.7..=1.6).contains(&ratio),
        "due {due} at α = 0.3, {due_all} at α = 1"
    );
}

#[test]
fn lambda_and_feature_scale_belong_to_the_network() {
    let mut c = short_day(60);
    // The shipped network records λ = 10 and its fixed feature scale: it loads silently.
    c.dispatch.lambda = 10.0;
    let (_, warnings) = dqn::network::load_checked(&c, None).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    c.dispatch.lambda = 20.0;
    let e = dqn::network::load_checked(&c, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("λ = 10") && e.contains("λ = 20"), "{e}");
    // Without an explicit λ a run takes the network's.
    let mut adopted = c.clone();
    let (l, _) = dqn::network::adopt_lambda(&mut adopted, None)
        .unwrap()
        .unwrap();
    assert_eq!((l, adopted.dispatch.lambda), (10.0, 10.0));
    // A network trained with fixed scales refuses the mean ones, naming both.
    let mut m = QModel::new(&Config::default(), 1, "test").unwrap();
    m.sidecar.training = serde_json::Value::Object(dqn::network::record(&c));
    let dir = common::temp_dir("dqn-scale");
    let path = dir.join("fixed.safetensors");
    m.save(&path).unwrap();
    c.models.dqn = dir.join("fixed.safetensors").display().to_string();
    assert!(dqn::network::load_checked(&c, None).unwrap().1.is_empty());
    c.dqn.feature_scale = movi_engine::config::FeatureScale::Mean;
    let e = dqn::network::load_checked(&c, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`fixed` (counts ÷ 100)") && e.contains("`mean`"),
        "{e}"
    );
    // An older checkpoint without λ loads with a warning naming its file.
    let mut old = m;
    old.sidecar.training = serde_json::json!({"seed": 1});
    let old_path = dir.join("old.safetensors");
    old.save(&old_path).unwrap();
    c.models.dqn = old_path.display().to_string();
    let (_, w) = dqn::network::load_checked(&c, None).unwrap();
    assert!(
        w.iter()
            .any(|w| w.contains("old.safetensors") && w.contains("no training λ")),
        "{w:?}"
    );
    // One with λ but from before recorded feature scales runs with the mean normalisation
    // it was trained with, and says so naming its file.
    old.sidecar.training = serde_json::json!({"seed": 1, "lambda": c.dispatch.lambda});
    let mean_path = dir.join("unscaled.safetensors");
    old.save(&mean_path).unwrap();
    c.models.dqn = mean_path.display().to_string();
    c.dqn.feature_scale = movi_engine::config::FeatureScale::Fixed;
    let (_, w) = dqn::network::load_checked(&c, None).unwrap();
    assert!(
        w.len() == 1
            && w[0].contains("unscaled.safetensors")
            && w[0].contains("mean normalisation"),
        "{w:?}"
    );
}

#[test]
fn the_shipped_dqn_rejects_fewer_requests_than_no_dispatch() {
    let mut better = 0;
    let mut lines = Vec::new();
    for seed in 1..=3 {
        let mut c = short_day(720);
        c.seed = seed;
        c.dispatch.lambda = 10.0;
        let s = Scenario::synthetic(&c).unwrap();
        let none = {
            let mut sim = SimulationBuilder::new(&c, &s).build().unwrap();
            sim.run(|_| {}).unwrap();
            sim.finish().unwrap().summary
        };
        let model = dqn::load_model(&c, &s).unwrap();
        let (d, _) = run_with(&c, &s, model);
        lines.push(format!(
            "seed {seed}: none {:?}, dqn {:?}",
            none.reject_rate, d.reject_rate
        ));
        if d.reject_rate.unwrap() < none.reject_rate.unwrap() {
            better += 1;
        }
    }
    assert_eq!(better, 3, "{lines:?}");
}

#[test]
fn the_cli_runs_a_dqn_at_its_networks_lambda_and_refuses_another() {
    use std::process::Command;
    let dir = common::temp_dir("dqn-cli-lambda");
    let movi = || Command::new(env!("CARGO_BIN_EXE_movi"));
    let base = [
        "--set",
        "sim.duration_min=40",
        "--set",
        "output.requests=false",
    ];
    let out = movi()
        .args(["run", "--policy", "dqn", "--out"])
        .arg(dir.join("adopt"))
        .args(base)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("λ = 10"), "{stderr}");
    // The shipped network is current: no warning on an ordinary run.
    assert!(!stderr.contains("warning"), "{stderr}");
    assert!(
        stdout.contains("lambda") && stdout.contains("10"),
        "{stdout}"
    );
    let out = movi()
        .args(["run", "--policy", "dqn", "--lambda", "20", "--out"])
        .arg(dir.join("refuse"))
        .args(base)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("λ = 10") && stderr.contains("λ = 20"),
        "{stderr}"
    );
    // A sweep over λ names the network each missing λ needs, before running anything.
    let template = dir.join("dqn-l{lambda}.safetensors");
    let config = dir.join("per-lambda.toml");
    std::fs::write(
        &config,
        format!("[models]\ndqn = \"{}\"\n", template.display()),
    )
    .unwrap();
    let out = movi()
        .args([
            "sweep",
            "--policy",
            "dqn",
            "--set",
            "lambda=10,20",
            "--config",
        ])
        .arg(&config)
        .args(["--set", "sim.duration_min=40", "--out"])
        .arg(dir.join("sweep"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("movi train dqn --lambda 20 --out")
            && stderr.contains(&dir.join("dqn-l20.safetensors").display().to_string()),
        "{stderr}"
    );
    assert!(
        !dir.join("sweep").join("policy=dqn").exists(),
        "nothing may have run"
    );
}
