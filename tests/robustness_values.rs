//! Nothing lost, nothing silent (issue 13), part two: values that parse but are wrong
//! (zoned times, non-finite numbers, bad networks, zones in another coordinate system,
//! duplicate inputs, models out of their domain), compressed inputs users have, and a
//! property test of the scenario loader. Same checks as `robustness.rs`.

mod common;
mod robustness_common;

use common::{data, temp_dir};
use robustness_common::*;
use std::path::{Path, PathBuf};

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
