//! Shared helpers of the robustness suites (`tests/robustness*.rs`): the binary, exit
//! code and message checks, input checksums, leftover detection, small real scenarios.
#![allow(dead_code, missing_docs)]

use crate::common::data;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn movi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_movi"))
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

#[track_caller]
pub fn assert_ok(o: &Output) {
    assert!(o.status.success(), "{}", stderr(o));
}

/// An error exit (1), not a panic (101) nor an abort, whose message names `culprit`.
#[track_caller]
pub fn assert_refused(o: &Output, culprit: &str) {
    assert_eq!(o.status.code(), Some(1), "{}", stderr(o));
    let e = stderr(o);
    assert!(e.contains(culprit), "message should name `{culprit}`: {e}");
    assert!(!e.contains("panicked"), "{e}");
}

/// SHA-256 of every file below `dir`, by relative path.
pub fn checksums(dir: &Path) -> BTreeMap<PathBuf, String> {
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

pub fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}

/// No `.NAME.partial-*` directory and no `*.tmp` file below `dir`.
#[track_caller]
pub fn assert_no_partials(dir: &Path) {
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

pub fn prepare_cmd(trips: &[PathBuf], out: &Path) -> Command {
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

pub fn head998() -> PathBuf {
    data().join("trips/yellow_tripdata_2016-06.head998.csv")
}

/// A small real scenario: the 998 first rows of June 2016 (Thursday 9th, 21:05-21:14).
pub fn prepare_small(out: &Path) {
    assert_ok(&prepare_cmd(&[head998()], out).output().unwrap());
}

/// `movi run` on a scenario from `prepare_small`: 21:00-22:00 with 20 vehicles.
pub fn run_small(scenario: &Path, out: &Path, extra: &[&str]) -> Output {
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

pub fn synthetic_run(out: &Path, extra: &[&str]) -> Output {
    movi()
        .args(["run", "-q", "--set", "sim.duration_min=60"])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// A run directory's manifest.
pub fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}
