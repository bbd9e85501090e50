//! Nothing lost, nothing silent (issue 13): hostile-but-realistic inputs, faults and
//! interruptions against the `movi` binary. Every case checks the exit code (1, an error,
//! never 101 or 134, a panic or an abort), that the message names the culprit, that no
//! input changed, and that no partial output remains. This file: data loss, stale
//! results, panics and wrong messages; `robustness_values.rs`: silently wrong values,
//! inputs users have, and the fuzzed loader.

mod common;
mod robustness_common;

use common::temp_dir;
use robustness_common::*;
use std::path::Path;
use std::process::Output;

// ---------------------------------------------------------------- data loss

#[test]
fn a_run_never_writes_into_a_scenario_whatever_the_path() {
    let dir = temp_dir("robust_run_into_scenario");
    let s = dir.join("S");
    prepare_small(&s);
    let before = checksums(&s);
    #[cfg(unix)]
    std::os::unix::fs::symlink(&s, dir.join("link")).unwrap();
    let mut outs = vec![
        s.clone(),
        s.join("."),
        dir.join("S/../S/./"),
        s.join("results"),
    ];
    if cfg!(unix) {
        outs.push(dir.join("link"));
    }
    for out in &outs {
        let o = run_small(&s, out, &[]);
        assert_refused(&o, "scenario");
        // Also a synthetic run, which has no scenario of its own.
        assert_refused(&synthetic_run(out, &[]), "scenario");
    }
    // Relative spellings, from inside the directory above.
    let o = movi()
        .current_dir(&dir)
        .args(["run", "-q", "--scenario", "S", "--out", "./S/."])
        .output()
        .unwrap();
    assert_refused(&o, "scenario");
    assert_eq!(checksums(&s), before, "the scenario changed");
    assert!(!s.join("results").exists());
    // The scenario still runs.
    assert_ok(&run_small(&s, &dir.join("run"), &[]));
}

#[test]
fn prepare_never_replaces_a_run_or_files_it_did_not_write() {
    let dir = temp_dir("robust_prepare_over");
    // Over a run directory: refused, run untouched.
    let r = dir.join("R");
    assert_ok(&synthetic_run(&r, &[]));
    let run_files = checksums(&r);
    assert_refused(&prepare_cmd(&[head998()], &r).output().unwrap(), "run");
    assert_eq!(checksums(&r), run_files);
    // Over a scenario holding the user's notes and plots: refused without --force.
    let s = dir.join("S");
    prepare_small(&s);
    std::fs::write(s.join("NOTES.md"), "my notes").unwrap();
    std::fs::create_dir_all(s.join("plots")).unwrap();
    std::fs::write(s.join("plots/a.png"), "png").unwrap();
    let before = checksums(&s);
    let o = prepare_cmd(&[head998()], &s).output().unwrap();
    assert_refused(&o, "NOTES.md");
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(checksums(&s), before);
    // With --force, movi's files are replaced and the user's kept.
    let o = prepare_cmd(&[head998()], &s)
        .arg("--force")
        .output()
        .unwrap();
    assert_ok(&o);
    assert_eq!(
        std::fs::read_to_string(s.join("NOTES.md")).unwrap(),
        "my notes"
    );
    assert!(s.join("plots/a.png").exists());
    assert!(s.join("scenario.json").exists());
    // An earlier scenario alone is replaced without --force.
    let t = dir.join("T");
    prepare_small(&t);
    prepare_small(&t);
    assert_no_partials(&dir);
}

#[test]
fn stale_partials_are_swept_and_failures_leave_nothing() {
    let dir = temp_dir("robust_partials");
    // A prepare killed earlier left its partial directory; pid 4_000_000_000 cannot be
    // alive (Linux pids stay below 2^22).
    let stale = dir.join(".S.partial-4000000000");
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("requests.parquet.tmp"), "half").unwrap();
    prepare_small(&dir.join("S"));
    assert!(!stale.exists(), "the stale partial was not swept");
    // A prepare that fails (bad trips) leaves no partial and no scenario.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n1,2\n").unwrap();
    let o = prepare_cmd(&[bad], &dir.join("never")).output().unwrap();
    assert_refused(&o, "bad.csv");
    assert!(!dir.join("never").exists());
    assert_no_partials(&dir);
}

#[test]
fn a_failed_parquet_write_leaves_no_tmp_file() {
    use arrow_array::{ArrayRef, Int64Array, RecordBatch};
    let dir = temp_dir("robust_write_fail");
    // The destination is a non-empty directory: the final rename fails.
    let dest = dir.join("t.parquet");
    std::fs::create_dir_all(dest.join("x")).unwrap();
    let batch = RecordBatch::try_from_iter(vec![(
        "a",
        std::sync::Arc::new(Int64Array::from(vec![1, 2, 3])) as ArrayRef,
    )])
    .unwrap();
    assert!(movi_engine::output::write_batch(&dest, &batch).is_err());
    assert_eq!(names(&dir), vec!["t.parquet".to_string()]);
}

// ---------------------------------------------------------------- stale results

#[test]
fn after_a_run_the_directory_holds_exactly_what_its_manifest_lists() {
    let dir = temp_dir("robust_rerun");
    let out = dir.join("run");
    assert_ok(&synthetic_run(&out, &["--policy", "rhc"]));
    assert!(out.join("rhc_solves.parquet").exists());
    std::fs::write(out.join("my-notes.txt"), "kept").unwrap();
    // Fewer outputs, another policy.
    assert_ok(&synthetic_run(
        &out,
        &["--policy", "none", "--set", "output.requests=false"],
    ));
    let m = manifest(&out);
    let mut listed: Vec<String> = m["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["file"].as_str().unwrap().to_string())
        .collect();
    listed.extend(["manifest.json".to_string(), "my-notes.txt".to_string()]);
    listed.sort();
    assert_eq!(names(&out), listed);
    assert!(!out.join("requests.parquet").exists());
    assert!(!out.join("rhc_solves.parquet").exists());
}

fn sweep(out: &Path, extra: &[&str]) -> Output {
    movi()
        .args([
            "sweep",
            "-q",
            "--set",
            "sim.duration_min=60",
            "--seeds",
            "2",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn sweep_resume_checks_every_file_and_compare_refuses_bad_groups() {
    let dir = temp_dir("robust_sweep");
    let out = dir.join("sw");
    assert_ok(&sweep(&out, &[]));
    let p1 = out.join("policy=none/sim_duration_min=60/seed=1");
    // Truncated: redone.
    let summary = p1.join("summary.parquet");
    let bytes = std::fs::read(&summary).unwrap();
    std::fs::write(&summary, &bytes[..bytes.len() / 2]).unwrap();
    let o = sweep(&out, &[]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("(1 run, 1 already complete)"),
        "{}",
        stdout(&o)
    );
    // Same size, one byte changed: redone (SHA-256).
    let vehicles = p1.join("vehicles.parquet");
    let mut bytes = std::fs::read(&vehicles).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0xff;
    std::fs::write(&vehicles, &bytes).unwrap();
    let o = sweep(&out, &[]);
    assert!(
        stdout(&o).contains("(1 run, 1 already complete)"),
        "{}",
        stdout(&o)
    );
    // Deleted: redone.
    std::fs::remove_file(p1.join("timeseries.parquet")).unwrap();
    let o = sweep(&out, &[]);
    assert!(
        stdout(&o).contains("(1 run, 1 already complete)"),
        "{}",
        stdout(&o)
    );

    // A clean sweep compares without warnings.
    let o = movi().arg("compare").arg(&out).output().unwrap();
    assert_ok(&o);
    assert!(!stdout(&o).contains("WARNING"), "{}", stdout(&o));
    // An incomplete point (killed: no manifest) makes compare refuse, naming it; with
    // --allow-mixed it is left out and its group flagged.
    std::fs::remove_file(p1.join("manifest.json")).unwrap();
    let o = movi().arg("compare").arg(&out).output().unwrap();
    assert_refused(&o, "policy=none/sim_duration_min=60/seed=1 incomplete");
    assert!(stderr(&o).contains("--allow-mixed"), "{}", stderr(&o));
    assert!(stdout(&o).is_empty(), "no table: {}", stdout(&o));
    let o = movi()
        .arg("compare")
        .arg(&out)
        .arg("--allow-mixed")
        .output()
        .unwrap();
    assert_ok(&o);
    let t = stdout(&o);
    assert!(
        t.contains("!policy=none/sim_duration_min=60")
            && t.contains("WARNING")
            && t.contains("seed=1 incomplete"),
        "{t}"
    );
    assert!(stderr(&o).contains("WARNING"), "{}", stderr(&o));
    // A point re-run by hand with another fleet: refused, naming both points and the
    // field with both values; flagged under --allow-mixed.
    assert_ok(&synthetic_run(&p1, &["--seed", "1", "--vehicles", "500"]));
    let o = movi().arg("compare").arg(&out).output().unwrap();
    assert_refused(&o, "different configurations");
    let e = stderr(&o);
    assert!(
        e.contains("policy=none/sim_duration_min=60/seed=1")
            && e.contains("policy=none/sim_duration_min=60/seed=2")
            && e.contains("config.fleet.size = ")
            && e.contains("500"),
        "{e}"
    );
    let o = movi()
        .arg("compare")
        .arg(&out)
        .arg("--allow-mixed")
        .output()
        .unwrap();
    assert_ok(&o);
    let t = stdout(&o);
    assert!(
        t.contains("!policy=none") && t.contains("config.fleet.size"),
        "{t}"
    );
}

#[test]
fn a_path_valued_sweep_axis_is_one_directory_level() {
    let dir = temp_dir("robust_axis_path");
    let o = movi()
        .args([
            "sweep",
            "--set",
            "models.eta=models/a b/eta.safetensors,road",
            "--list",
            "--out",
        ])
        .arg(dir.join("sw"))
        .output()
        .unwrap();
    assert_ok(&o);
    let lines: Vec<String> = stdout(&o).lines().map(str::to_string).collect();
    assert_eq!(
        lines[0],
        "0\tpolicy=none/models_eta=models%2Fa%20b%2Feta.safetensors/seed=1"
    );
    assert_eq!(lines[1], "1\tpolicy=none/models_eta=road/seed=1");
}

// ---------------------------------------------------------------- panics and aborts

#[test]
fn seeds_beyond_toml_integers_are_refused() {
    let dir = temp_dir("robust_seed");
    let o = synthetic_run(&dir.join("r"), &["--seed", "9223372036854775808"]);
    assert_refused(&o, "seed");
    assert!(!dir.join("r").exists());
    assert_ok(&synthetic_run(
        &dir.join("r"),
        &["--seed", "9223372036854775807"],
    ));
}

/// Rewrites a scenario's `requests.parquet` through `f` on its batches.
fn edit_requests(s: &Path, f: impl Fn(Vec<arrow_array::RecordBatch>) -> arrow_array::RecordBatch) {
    let path = s.join("requests.parquet");
    let batches = common::read_parquet(&path);
    movi_engine::output::write_batch(&path, &f(batches)).unwrap();
}

#[test]
fn a_scenario_with_duplicate_or_backwards_requests_is_an_error() {
    use arrow_array::RecordBatch;
    let dir = temp_dir("robust_bad_requests");
    let s = dir.join("S");
    prepare_small(&s);
    // Every row twice.
    edit_requests(&s, |b| {
        let all: Vec<RecordBatch> = b.iter().chain(b.iter()).cloned().collect();
        arrow_select_concat(&all)
    });
    let o = run_small(&s, &dir.join("r1"), &[]);
    assert_refused(&o, "trip_id");
    assert!(stderr(&o).contains("requests.parquet"), "{}", stderr(&o));
    // Drop-off before pickup: the two time columns swapped.
    let s2 = dir.join("S2");
    prepare_small(&s2);
    edit_requests(&s2, |b| {
        let b = arrow_select_concat(&b);
        let schema = b.schema();
        let mut cols = b.columns().to_vec();
        let (p, d) = (
            schema.index_of("pickup_time").unwrap(),
            schema.index_of("dropoff_time").unwrap(),
        );
        cols.swap(p, d);
        RecordBatch::try_new(schema, cols).unwrap()
    });
    let o = run_small(&s2, &dir.join("r2"), &[]);
    assert_refused(&o, "dropoff_time precedes pickup_time");
    // A negative congestion factor.
    let s3 = dir.join("S3");
    prepare_small(&s3);
    let meta_path = s3.join("scenario.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["congestion"][21] = serde_json::json!(-2.0);
    std::fs::write(&meta_path, serde_json::to_string(&meta).unwrap()).unwrap();
    assert_refused(&run_small(&s3, &dir.join("r3"), &[]), "congestion[21]");
    assert!(!dir.join("r1/manifest.json").exists());
}

/// Concatenates batches of one schema.
fn arrow_select_concat(b: &[arrow_array::RecordBatch]) -> arrow_array::RecordBatch {
    use arrow_array::{Array, ArrayRef, RecordBatch};
    let schema = b[0].schema();
    let cols: Vec<ArrayRef> = (0..schema.fields().len())
        .map(|i| {
            let parts: Vec<&dyn Array> = b.iter().map(|x| x.column(i).as_ref()).collect();
            concat(&parts)
        })
        .collect();
    RecordBatch::try_new(schema, cols).unwrap()
}

fn concat(parts: &[&dyn arrow_array::Array]) -> arrow_array::ArrayRef {
    use arrow_array::cast::AsArray;
    use arrow_array::types::*;
    use arrow_array::{ArrayRef, PrimitiveArray};
    use arrow_schema::DataType;
    use std::sync::Arc;
    fn cat<T: arrow_array::ArrowPrimitiveType>(parts: &[&dyn arrow_array::Array]) -> ArrayRef {
        let v: Vec<T::Native> = parts
            .iter()
            .flat_map(|p| p.as_primitive::<T>().values().iter().copied())
            .collect();
        let dt = parts[0].data_type().clone();
        Arc::new(PrimitiveArray::<T>::new(v.into(), None).with_data_type(dt))
    }
    match parts[0].data_type() {
        DataType::UInt64 => cat::<UInt64Type>(parts),
        DataType::Float64 => cat::<Float64Type>(parts),
        DataType::Timestamp(_, _) => cat::<TimestampMillisecondType>(parts),
        other => panic!("unexpected column type {other}"),
    }
}

#[test]
fn bad_cleaning_rules_and_absurd_sizes_are_refused_before_allocating() {
    let dir = temp_dir("robust_sizes");
    let rules = dir.join("inverted.toml");
    std::fs::write(
        &rules,
        "[service_area]\nlon_min = -73.75\nlon_max = -74.05\nlat_min = 40.6\nlat_max = 40.9\n",
    )
    .unwrap();
    let o = prepare_cmd(&[head998()], &dir.join("S"))
        .arg("--rules")
        .arg(&rules)
        .output()
        .unwrap();
    assert_refused(&o, "service_area.lon_max");
    let world = dir.join("world.toml");
    std::fs::write(
        &world,
        "[service_area]\nlon_min = -180\nlon_max = 180\nlat_min = -85\nlat_max = 85\n",
    )
    .unwrap();
    let o = prepare_cmd(&[head998()], &dir.join("S"))
        .arg("--rules")
        .arg(&world)
        .output()
        .unwrap();
    assert_refused(&o, "rules.service_area");
    assert!(!dir.join("S").exists());
    assert_no_partials(&dir);

    let o = synthetic_run(
        &dir.join("r"),
        &["--set", "synthetic.weekday_requests=1e12"],
    );
    assert_refused(&o, "synthetic.weekday_requests");
    assert!(stderr(&o).contains("GiB"), "{}", stderr(&o));
    let o = synthetic_run(&dir.join("r"), &["--demand-scale", "1e9"]);
    assert_refused(&o, "demand.scale");
    let o = synthetic_run(&dir.join("r"), &["--vehicles", "4000000000"]);
    assert_refused(&o, "fleet.size");
    assert!(!dir.join("r").exists());
}

// ---------------------------------------------------------------- wrong messages

#[test]
fn errors_name_the_field_the_user_gave() {
    let dir = temp_dir("robust_names");
    // Without `synthetic_run`'s `--set sim.duration_min`: with it, the flag and the override
    // of one field would be refused before the day count is read.
    let days = movi()
        .args(["run", "-q", "--days", "100000", "--out"])
        .arg(dir.join("r"))
        .output()
        .unwrap();
    assert_refused(&days, "--days 100000: expected a number of days");
    assert_refused(
        &synthetic_run(&dir.join("r"), &["--set", "synthetic.streets=1"]),
        "synthetic.streets",
    );
    assert_refused(
        &synthetic_run(&dir.join("r"), &["--set", "synthetic.origin_lat=95"]),
        "synthetic.origin_lat",
    );
}

#[test]
fn horizons_the_lp_cannot_solve_in_time_are_refused() {
    let dir = temp_dir("robust_horizon");
    let o = synthetic_run(&dir.join("r"), &["--policy", "rhc", "--horizon", "100"]);
    assert_refused(&o, "dispatch.horizon");
}
