//! Nothing lost, nothing silent (issue 13): hostile-but-realistic inputs, faults and
//! interruptions against the `movi` binary. Every case checks the exit code (1, an error,
//! never 101 or 134, a panic or an abort), that the message names the culprit, that no
//! input changed, and that no partial output remains.

mod common;

use common::{data, temp_dir};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn movi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_movi"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

#[track_caller]
fn assert_ok(o: &Output) {
    assert!(o.status.success(), "{}", stderr(o));
}

/// An error exit (1), not a panic (101) nor an abort, whose message names `culprit`.
#[track_caller]
fn assert_refused(o: &Output, culprit: &str) {
    assert_eq!(o.status.code(), Some(1), "{}", stderr(o));
    let e = stderr(o);
    assert!(e.contains(culprit), "message should name `{culprit}`: {e}");
    assert!(!e.contains("panicked"), "{e}");
}

/// SHA-256 of every file below `dir`, by relative path.
fn checksums(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let bytes = std::fs::read(&p).unwrap();
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    format!("{:x}", Sha256::digest(&bytes)),
                );
            }
        }
    }
    out
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}

/// No `.NAME.partial-*` directory and no `*.tmp` file below `dir`.
#[track_caller]
fn assert_no_partials(dir: &Path) {
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let n = p.file_name().unwrap().to_string_lossy().to_string();
            assert!(
                !n.contains(".partial-") && !n.ends_with(".tmp"),
                "left behind: {}",
                p.display()
            );
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
}

fn prepare_cmd(trips: &[PathBuf], out: &Path) -> Command {
    let d = data();
    let mut c = movi();
    c.arg("prepare").arg("--trips").args(trips);
    c.arg("--network")
        .arg(d.join("osm/manhattan.nodes.csv"))
        .arg("--zones")
        .arg(d.join("zones/taxi_zones.geojson"))
        .args(["--from", "2016-06-09", "--to", "2016-06-09", "--out"])
        .arg(out);
    c
}

fn head998() -> PathBuf {
    data().join("trips/yellow_tripdata_2016-06.head998.csv")
}

/// A small real scenario: the 998 first rows of June 2016 (Thursday 9th, 21:05-21:14).
fn prepare_small(out: &Path) {
    assert_ok(&prepare_cmd(&[head998()], out).output().unwrap());
}

/// `movi run` on a scenario from `prepare_small`: 21:00-22:00 with 20 vehicles.
fn run_small(scenario: &Path, out: &Path, extra: &[&str]) -> Output {
    movi()
        .args(["run", "-q", "--scenario"])
        .arg(scenario)
        .args([
            "--vehicles",
            "20",
            "--set",
            "sim.start=\"2016-06-09T21:00:00\"",
            "--set",
            "sim.duration_min=60",
            "--set",
            "sim.warmup_min=5",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn synthetic_run(out: &Path, extra: &[&str]) -> Output {
    movi()
        .args(["run", "-q", "--set", "sim.duration_min=60"])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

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

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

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
fn sweep_resume_checks_every_file_and_compare_flags_bad_groups() {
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
    // An incomplete point (killed: no manifest) is left out and its group flagged.
    std::fs::remove_file(p1.join("manifest.json")).unwrap();
    let o = movi().arg("compare").arg(&out).output().unwrap();
    assert_ok(&o);
    let t = stdout(&o);
    assert!(
        t.contains("!policy=none/sim_duration_min=60")
            && t.contains("WARNING")
            && t.contains("seed=1 incomplete"),
        "{t}"
    );
    assert!(stderr(&o).contains("WARNING"), "{}", stderr(&o));
    // A point re-run by hand with another fleet is flagged as a different configuration.
    assert_ok(&synthetic_run(&p1, &["--seed", "1", "--vehicles", "500"]));
    let t = stdout(&movi().arg("compare").arg(&out).output().unwrap());
    assert!(
        t.contains("different configurations") && t.contains("config.fleet.size"),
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
    assert_refused(
        &synthetic_run(&dir.join("r"), &["--days", "100000"]),
        "--days",
    );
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

// ---------------------------------------------------------------- silently wrong values

fn rules() -> movi_engine::ingest::clean::CleaningRules {
    movi_engine::ingest::clean::CleaningRules::default()
}

fn read(
    path: &Path,
) -> (
    Vec<movi_engine::ingest::tlc::CleanTrip>,
    movi_engine::ingest::clean::CleaningReport,
) {
    let rules = rules();
    let filter = movi_engine::ingest::tlc::TripFilter::rules_only(&rules);
    let mut report = Default::default();
    let trips = movi_engine::ingest::tlc::read_trips(path, 0, &filter, &mut report).unwrap();
    (trips, report)
}

/// The head998 file with `f` applied to every data line's fields.
fn edited_csv(out: &Path, f: impl Fn(usize, &mut Vec<String>)) {
    let text = std::fs::read_to_string(head998()).unwrap();
    let mut lines = text.lines();
    let mut outt = String::new();
    outt.push_str(lines.next().unwrap());
    outt.push('\n');
    for (i, l) in lines.enumerate() {
        let mut fields: Vec<String> = l.split(',').map(str::to_string).collect();
        f(i, &mut fields);
        outt.push_str(&fields.join(","));
        outt.push('\n');
    }
    std::fs::write(out, outt).unwrap();
}

#[test]
fn zoned_times_become_new_york_local_and_impossible_dates_are_unparseable() {
    let dir = temp_dir("robust_times");
    let (plain, plain_rep) = read(&head998());
    assert_eq!(plain_rep.rows_with_offset, 0);
    // The same trips written in UTC (June: New York is UTC-4), two spellings.
    let utc = dir.join("utc.csv");
    edited_csv(&utc, |i, f| {
        for k in [1, 2] {
            let t = chrono::NaiveDateTime::parse_from_str(&f[k], "%Y-%m-%d %H:%M:%S").unwrap()
                + chrono::Duration::hours(4);
            f[k] = if i % 2 == 0 {
                t.format("%Y-%m-%dT%H:%M:%SZ").to_string()
            } else {
                (t + chrono::Duration::hours(2))
                    .format("%Y-%m-%d %H:%M:%S+02:00")
                    .to_string()
            };
        }
    });
    let (zoned, rep) = read(&utc);
    assert_eq!(zoned, plain);
    assert_eq!(rep.rows_with_offset, plain_rep.rows_read);
    // 2016-06-31 does not exist: unparseable, not 1 July.
    let bad = dir.join("bad-date.csv");
    edited_csv(&bad, |i, f| {
        if i < 3 {
            f[1] = f[1].replace("2016-06-09", "2016-06-31");
        }
    });
    let (_, rep) = read(&bad);
    assert_eq!(rep.dropped["unparseable"], 3, "{:?}", rep.dropped);
    assert!(
        rep.bad_rows[0].problem.contains("2016-06-31"),
        "{:?}",
        rep.bad_rows
    );
}

#[test]
fn non_finite_numbers_are_dropped_and_counted() {
    let dir = temp_dir("robust_nan");
    let (plain, _) = read(&head998());
    let nan = dir.join("nan.csv");
    edited_csv(&nan, |i, f| {
        if i < 10 {
            f[4] = "NaN".into();
        } else if i < 15 {
            f[5] = "inf".into();
        }
    });
    let (trips, rep) = read(&nan);
    assert_eq!(rep.dropped["non_finite_value"], 15, "{:?}", rep.dropped);
    assert!(trips.len() < plain.len());
    assert!(
        trips
            .iter()
            .all(|t| t.distance_m.is_finite() && t.o_lon.is_finite())
    );
}

#[test]
fn bad_network_values_are_network_problems_on_stdout_and_in_the_report() {
    let dir = temp_dir("robust_network");
    let d = data();
    let nodes = std::fs::read_to_string(d.join("osm/manhattan.nodes.csv")).unwrap();
    let mut lines: Vec<String> = nodes.lines().map(str::to_string).collect();
    let f: Vec<String> = lines[1].split(',').map(str::to_string).collect();
    lines[1] = format!("{},NaN,{}", f[0], f[2]);
    std::fs::write(dir.join("net.nodes.csv"), lines.join("\n") + "\n").unwrap();
    let edges = std::fs::read_to_string(d.join("osm/manhattan.edges.csv")).unwrap();
    let mut lines: Vec<String> = edges.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[1].split(',').map(str::to_string).collect();
    f[4] = "-5".into();
    lines[1] = f.join(",");
    let mut f: Vec<String> = lines[2].split(',').map(str::to_string).collect();
    f[5] = "0".into();
    lines[2] = f.join(",");
    std::fs::write(dir.join("net.edges.csv"), lines.join("\n") + "\n").unwrap();
    let s = dir.join("S");
    let o = movi()
        .args(["prepare", "--trips"])
        .arg(head998())
        .arg("--network")
        .arg(dir.join("net.nodes.csv"))
        .arg("--zones")
        .arg(d.join("zones/taxi_zones.geojson"))
        .args(["--from", "2016-06-09", "--to", "2016-06-09", "--out"])
        .arg(&s)
        .output()
        .unwrap();
    assert_ok(&o);
    let out = stdout(&o);
    for want in [
        "network nodes dropped non_finite_coordinates",
        "network edges dropped bad_length",
        "network edges dropped bad_speed",
    ] {
        assert!(out.contains(want), "{want}: {out}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.join("prepare_report.json")).unwrap())
            .unwrap();
    assert_eq!(report["osm"]["nodes_skipped"]["non_finite_coordinates"], 1);
    assert_eq!(report["osm"]["edges_skipped"]["bad_length"], 1);
}

/// The taxi zones with every coordinate pair mapped by `f`.
fn zones_mapped(out: &Path, f: impl Fn(f64, f64) -> (f64, f64) + Copy) {
    fn walk(v: &mut serde_json::Value, f: impl Fn(f64, f64) -> (f64, f64) + Copy) {
        if let Some(a) = v.as_array_mut() {
            if a.len() == 2 && a[0].is_number() && a[1].is_number() {
                let (x, y) = f(a[0].as_f64().unwrap(), a[1].as_f64().unwrap());
                *v = serde_json::json!([x, y]);
            } else {
                for x in a {
                    walk(x, f);
                }
            }
        }
    }
    let mut doc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data().join("zones/taxi_zones.geojson")).unwrap(),
    )
    .unwrap();
    for feat in doc["features"].as_array_mut().unwrap() {
        walk(&mut feat["geometry"]["coordinates"], f);
    }
    std::fs::write(out, serde_json::to_string(&doc).unwrap()).unwrap();
}

#[test]
fn zones_in_the_wrong_coordinate_system_are_an_error_naming_the_cause() {
    let dir = temp_dir("robust_zones");
    for (name, f, cause) in [
        (
            "feet.geojson",
            (|x: f64, y: f64| (x * 3e4 + 3e6, y * 3e4)) as fn(f64, f64) -> (f64, f64),
            "projected",
        ),
        ("swapped.geojson", |x: f64, y: f64| (y, x), "swapped"),
    ] {
        let z = dir.join(name);
        zones_mapped(&z, f);
        let d = data();
        let o = movi()
            .args(["prepare", "--trips"])
            .arg(head998())
            .arg("--network")
            .arg(d.join("osm/manhattan.nodes.csv"))
            .arg("--zones")
            .arg(&z)
            .args(["--from", "2016-06-09", "--to", "2016-06-09", "--out"])
            .arg(dir.join("S"))
            .output()
            .unwrap();
        assert_refused(&o, cause);
        assert!(stderr(&o).contains(name), "{}", stderr(&o));
    }
    assert!(!dir.join("S").exists());
    assert_no_partials(&dir);
}

#[test]
fn the_same_trip_file_twice_and_an_empty_window_are_warned_about() {
    let dir = temp_dir("robust_warnings");
    let s = dir.join("S");
    let o = prepare_cmd(&[head998(), head998()], &s).output().unwrap();
    assert_ok(&o);
    assert!(stderr(&o).contains("same file"), "{}", stderr(&o));
    // 05:00-06:00 on the 9th holds none of the file's trips.
    let o = movi()
        .args(["run", "-q", "--scenario"])
        .arg(&s)
        .args([
            "--vehicles",
            "5",
            "--set",
            "sim.start=\"2016-06-09T05:00:00\"",
            "--set",
            "sim.duration_min=60",
            "--out",
        ])
        .arg(dir.join("r"))
        .output()
        .unwrap();
    assert_ok(&o);
    assert!(stderr(&o).contains("no requests"), "{}", stderr(&o));
}

#[test]
fn learned_models_only_where_they_learned() {
    let dir = temp_dir("robust_models");
    // The shipped ETA on the synthetic city moved to latitude 60: not used, and said so.
    let r = dir.join("north");
    let o = synthetic_run(&r, &["--set", "synthetic.origin_lat=60"]);
    assert_ok(&o);
    assert!(
        stderr(&o).contains("not using the built-in"),
        "{}",
        stderr(&o)
    );
    let m = manifest(&r);
    assert!(
        !m["travel_times"].as_str().unwrap().contains("eta_mlp"),
        "{}",
        m["travel_times"]
    );
    // A checkpoint whose sidecar has a zero standard deviation is refused.
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    std::fs::copy(
        assets.join("eta-synthetic.safetensors"),
        dir.join("eta.safetensors"),
    )
    .unwrap();
    let mut side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(assets.join("eta-synthetic.json")).unwrap())
            .unwrap();
    side["normalisation"]["input_std"][4] = serde_json::json!(0.0);
    std::fs::write(dir.join("eta.json"), side.to_string()).unwrap();
    let eta = format!("models.eta=\"{}\"", dir.join("eta.safetensors").display());
    let o = synthetic_run(&dir.join("r"), &["--set", &eta]);
    assert_refused(&o, "input_std[4]");
}

// ---------------------------------------------------------------- inputs users have

#[test]
fn compressed_csv_reads_like_the_plain_file() {
    use std::io::Write;
    let dir = temp_dir("robust_compressed");
    let raw = std::fs::read(head998()).unwrap();
    let gz = dir.join("t.csv.gz");
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(&raw).unwrap();
    std::fs::write(&gz, e.finish().unwrap()).unwrap();
    let zst = dir.join("t.csv.zst");
    std::fs::write(&zst, zstd::stream::encode_all(&raw[..], 3).unwrap()).unwrap();
    let bz = dir.join("t.csv.bz2");
    let mut e = bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::default());
    e.write_all(&raw).unwrap();
    std::fs::write(&bz, e.finish().unwrap()).unwrap();
    let (plain, plain_rep) = read(&head998());
    for f in [&gz, &zst, &bz] {
        let (trips, rep) = read(f);
        assert_eq!(trips, plain, "{}", f.display());
        assert_eq!(
            (rep.rows_read, rep.rows_kept, &rep.dropped),
            (plain_rep.rows_read, plain_rep.rows_kept, &plain_rep.dropped),
            "{}",
            f.display()
        );
    }
    // And through prepare.
    let o = prepare_cmd(std::slice::from_ref(&gz), &dir.join("S"))
        .output()
        .unwrap();
    assert_ok(&o);
}

// ---------------------------------------------------------------- fuzzing the loader

mod loader_fuzz {
    //! Property test: a damaged `scenario.json` never makes the loader panic.
    use super::*;
    use proptest::prelude::*;

    const FIELDS: &[&str] = &[
        "/grid/cols",
        "/grid/rows",
        "/grid/cell_m",
        "/grid/min/0",
        "/projection/lat0",
        "/projection/lon0",
        "/region_cells",
        "/requests_span/0",
        "/requests_span/1",
        "/history_span/0",
        "/congestion/3",
        "/congestion",
        "/service_area/lat_max",
        "/format",
        "/test",
    ];

    fn value() -> impl Strategy<Value = serde_json::Value> {
        prop_oneof![
            any::<i64>().prop_map(serde_json::Value::from),
            any::<u32>().prop_map(serde_json::Value::from),
            (-1e12f64..1e12).prop_map(serde_json::Value::from),
            Just(serde_json::json!(0)),
            Just(serde_json::json!(-1)),
            Just(serde_json::json!(1e300)),
            Just(serde_json::Value::Null),
            Just(serde_json::json!("x")),
            Just(serde_json::json!([])),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn a_damaged_scenario_json_is_an_error_not_a_panic(
            edits in proptest::collection::vec((0..FIELDS.len(), value()), 1..3)
        ) {
            let s = fixture();
            let dir = temp_dir(&format!("robust_fuzz_{}", std::process::id()));
            let copy = dir.join("S");
            std::fs::create_dir_all(&copy).unwrap();
            for e in std::fs::read_dir(&s).unwrap() {
                let p = e.unwrap().path();
                std::fs::copy(&p, copy.join(p.file_name().unwrap())).unwrap();
            }
            let mut meta: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(copy.join("scenario.json")).unwrap(),
            )
            .unwrap();
            for (k, v) in &edits {
                if let Some(slot) = meta.pointer_mut(FIELDS[*k]) {
                    *slot = v.clone();
                }
            }
            std::fs::write(copy.join("scenario.json"), meta.to_string()).unwrap();
            let mut config = movi_engine::config::SimConfig::default();
            config.sim.start = "2016-06-09T21:00:00".into();
            config.sim.duration_min = 60;
            config.sim.warmup_min = 5;
            config.fleet.size = 10;
            let _ = movi_engine::prepared::load(&copy, &config);
        }
    }

    /// One small scenario prepared once for all cases.
    fn fixture() -> PathBuf {
        static ONCE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
        ONCE.get_or_init(|| {
            let dir = temp_dir("robust_fuzz_fixture");
            let s = dir.join("S");
            prepare_small(&s);
            s
        })
        .clone()
    }
}
