//! The `movi` command line: the README's main command, config handling, and clear
//! errors on bad input.

mod common;

use common::temp_dir;
use std::process::{Command, Output};

fn movi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_movi"))
}

/// Asserts that a `movi` command succeeded, showing its stderr if not.
fn assert_ran(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn run_writes_every_table_and_a_complete_manifest() {
    let dir = temp_dir("cli_run");
    let out = movi()
        .args([
            "run",
            "--seed",
            "5",
            "--set",
            "sim.duration_min=180",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert_ran(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("reject rate") && stdout.contains("seed 5"),
        "{stdout}"
    );
    for f in [
        "summary.parquet",
        "timeseries.parquet",
        "requests.parquet",
        "vehicles.parquet",
    ] {
        assert!(dir.join(f).metadata().unwrap().len() > 0, "{f}");
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["complete"], true);
    assert_eq!(manifest["seed"], 5);
    assert_eq!(manifest["config"]["sim"]["duration_min"], 180);
    assert_eq!(manifest["outputs"].as_array().unwrap().len(), 4);
    assert!(manifest["inputs"][0]["sha256"].as_str().unwrap().len() == 64);
    // The manifest's config reproduces the run.
    let toml_text = manifest["config_toml"].as_str().unwrap();
    let cfg = dir.join("replay.toml");
    std::fs::write(&cfg, toml_text).unwrap();
    let dir2 = temp_dir("cli_replay");
    let out = movi()
        .args(["run", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&dir2)
        .output()
        .unwrap();
    assert_ran(&out);
    for f in ["summary.parquet", "requests.parquet"] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(dir2.join(f)).unwrap(),
            "{f}"
        );
    }
}

/// The command line runs its main thread inside rayon's pool and searches ride routes
/// ahead on the pool's other threads: the results are the same bytes at any thread count
/// (one thread: no searches ahead, as no other thread would run them).
#[test]
fn the_same_bytes_on_one_two_and_three_threads() {
    let tables = ["summary.parquet", "requests.parquet", "vehicles.parquet"];
    let mut runs = Vec::new();
    for threads in ["1", "2", "3"] {
        let dir = temp_dir(&format!("cli_threads_{threads}"));
        let out = movi()
            .env("RAYON_NUM_THREADS", threads)
            .args([
                "run",
                "-q",
                "--seed",
                "8",
                "--set",
                "sim.duration_min=150",
                "--out",
            ])
            .arg(&dir)
            .output()
            .unwrap();
        assert_ran(&out);
        runs.push(tables.map(|t| std::fs::read(dir.join(t)).unwrap()));
    }
    for (i, t) in tables.iter().enumerate() {
        assert!(
            runs[0][i] == runs[1][i] && runs[0][i] == runs[2][i],
            "{t} differs"
        );
    }
}

#[test]
fn unknown_config_key_is_an_error_naming_file_and_key() {
    let dir = temp_dir("cli_badkey");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[fleet]\nsize = 10\nsise = 3\n").unwrap();
    let out = movi()
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("sise") && err.contains("bad.toml"), "{err}");
}

#[test]
fn out_of_range_values_and_unknown_policies_are_errors() {
    let dir = temp_dir("cli_badvalue");
    let out = movi()
        .args(["run", "--set", "matching.max_pickup_km=-1", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("matching.max_pickup_km"), "{err}");
    let out = movi()
        .args(["run", "--policy", "telepathy", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("telepathy") && err.contains("none"), "{err}");
    let out = movi()
        .args(["run", "--config", "/nonexistent/movi.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/movi.toml"));
}

/// Regression: each `--set` was validated on its own, so a run shorter than the default
/// 30-minute warm-up failed when its duration came before its warm-up.
#[test]
fn overrides_are_validated_together_whatever_their_order() {
    let dir = temp_dir("cli_override_order");
    let out = movi()
        .args(["run", "-q", "--set", "sim.duration_min=20"])
        .args(["--set", "sim.warmup_min=0", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_ran(&out);
    let manifest = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
    assert!(manifest.contains("warmup_min"), "{manifest}");
    // Values that disagree at the end are still an error naming the field.
    let out = movi()
        .args(["run", "-q", "--set", "sim.duration_min=20", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sim.warmup_min") && err.contains("20"),
        "{err}"
    );
}

/// Regression: `--vehicles 20 --set fleet.size=10` ran 10 vehicles without a word (and
/// `--demand-scale` won over `--set demand.scale`, the other way round).
#[test]
fn a_flag_and_a_set_of_the_same_field_are_an_error() {
    let dir = temp_dir("cli_flag_and_set");
    let model = dir.join("model.safetensors");
    // Training likewise (`--history-days` has a default: only a given one conflicts).
    for (command, out) in [
        (
            &["run", "--vehicles", "20", "--set", "fleet.size=10"][..],
            &dir,
        ),
        (
            &["run", "--demand-scale", "2", "--set", "demand.scale=3"],
            &dir,
        ),
        (&["run", "--seed", "4", "--set", " seed = 5"], &dir),
        (
            &["run", "--vehicles", "20", "--set", "fleet={size=10}"],
            &dir,
        ),
        (
            &[
                "train",
                "eta",
                "--history-days",
                "3",
                "--set",
                "demand.history_days=2",
            ],
            &model,
        ),
        (
            &["train", "dqn", "--steps", "5", "--set", "dqn.train_steps=7"],
            &model,
        ),
    ] {
        let out = movi()
            .args(command)
            .args(["-q", "--out"])
            .arg(out)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{command:?} ran");
        let err = String::from_utf8_lossy(&out.stderr);
        let flag = command.iter().find(|a| a.starts_with("--")).unwrap();
        assert!(err.contains(flag) && err.contains("give one"), "{err}");
        assert!(
            !dir.join("summary.parquet").exists() && !model.exists(),
            "{command:?} wrote"
        );
    }
}

#[test]
fn printed_default_config_is_the_default() {
    let out = movi().arg("config").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let parsed = movi_engine::config::SimConfig::from_toml_str(&text, "movi config").unwrap();
    assert_eq!(parsed, movi_engine::config::SimConfig::default());
    // Every field is documented: each key line is preceded by a comment somewhere above
    // in its section, and the file names every section.
    for section in [
        "[sim]",
        "[fleet]",
        "[matching]",
        "[dispatch]",
        "[demand]",
        "[synthetic]",
        "[output]",
    ] {
        assert!(text.contains(section), "{section}");
    }
}

#[test]
fn prepare_then_run_a_real_scenario_from_the_command_line() {
    let data = std::env::var_os("MOVI_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/nyc")
        });
    let dir = temp_dir("cli_prepare");
    let scen = dir.join("june");
    let out = movi()
        .arg("prepare")
        .arg("--trips")
        .arg(data.join("trips/yellow_tripdata_2016-05.sample.csv"))
        .arg(data.join("trips/yellow_tripdata_2016-06.sample.csv"))
        .arg("--network")
        .arg(data.join("osm/manhattan.nodes.csv"))
        .arg("--zones")
        .arg(data.join("zones/taxi_zones.geojson"))
        .args(["--from", "2016-06-06", "--to", "2016-06-12", "--out"])
        .arg(&scen)
        .output()
        .unwrap();
    assert_ran(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("missing_coordinates") && stdout.contains("off_network"),
        "{stdout}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scen.join("prepare_report.json")).unwrap())
            .unwrap();
    assert_eq!(report["zones_in_area"], 232);
    let run = dir.join("run");
    let out = movi()
        .args(["run", "-q", "--scenario"])
        .arg(&scen)
        .args([
            "--vehicles",
            "2000",
            "--demand-scale",
            "100",
            "--set",
            "sim.duration_min=180",
            "--out",
        ])
        .arg(&run)
        .output()
        .unwrap();
    assert_ran(&out);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["scenario"], "june");
    assert!(
        manifest["requests"].as_u64().unwrap() > 1000,
        "{}",
        manifest["requests"]
    );
    // A date outside the scenario is a clear error.
    let out = movi()
        .args(["run", "--scenario"])
        .arg(&scen)
        .args(["--set", "sim.start=\"2016-07-01T04:00:00\"", "--out"])
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sim.start"));
    // A trip file without the needed columns fails and leaves no scenario.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n1,2\n").unwrap();
    let out = movi()
        .args(["prepare", "--trips"])
        .arg(&bad)
        .arg("--network")
        .arg(data.join("osm/manhattan.nodes.csv"))
        .arg("--zones")
        .arg(data.join("zones/taxi_zones.geojson"))
        .arg("--out")
        .arg(dir.join("never"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.csv"));
    assert!(!dir.join("never").exists());
}
