//! Snapshot and resume through the `movi` binary: a run killed at pseudo-random ticks
//! (an abort right after a tick, as kill -9 leaves it, and a real SIGKILL at a random
//! instant) and resumed writes the same Parquet bytes as an uninterrupted run, for every
//! policy; SIGTERM stops a run with a snapshot and exit code 75; foreign, truncated and
//! other runs' snapshots are refused, naming what is wrong.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn movi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_movi"))
}

/// A short synthetic run writing every table (positions every tick, dispatches).
fn base(policy: &str, seed: u64) -> Vec<String> {
    [
        "run",
        "-q",
        "--policy",
        policy,
        "--seed",
        &seed.to_string(),
        "--fleet",
        "60",
        "--set",
        "synthetic.weekday_requests=4000",
        "--set",
        "sim.duration_min=150",
        "--set",
        "sim.warmup_min=30",
        "--set",
        "output.positions_every_s=120",
        "--set",
        "output.dispatches=true",
        "--set",
        "output.forecast=true",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "movi failed ({:?}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every Parquet file of a run directory by name. RHC's solve log has a wall-clock
/// column (`solve_seconds`, a timing): its other columns are compared instead.
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if !name.ends_with(".parquet") {
            continue;
        }
        let bytes = if name == "rhc_solves.parquet" {
            let batches = common::read_parquet(&p);
            let mut text = String::new();
            for b in batches {
                let keep: Vec<usize> = (0..b.num_columns())
                    .filter(|&i| b.schema().field(i).name() != "solve_seconds")
                    .collect();
                text += &format!("{:?}", b.project(&keep).unwrap());
            }
            text.into_bytes()
        } else {
            std::fs::read(&p).unwrap()
        };
        m.insert(name, bytes);
    }
    m
}

fn assert_same(a: &Path, b: &Path) {
    let (x, y) = (outputs(a), outputs(b));
    assert_eq!(
        x.keys().collect::<Vec<_>>(),
        y.keys().collect::<Vec<_>>(),
        "{} and {} hold different tables",
        a.display(),
        b.display()
    );
    for (name, bytes) in &x {
        assert!(
            bytes == &y[name],
            "{name} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert!(
        !b.join(".movi-snapshot").exists(),
        "a finished run keeps no snapshot"
    );
}

/// A tick in `lo..hi` from a seed (SplitMix64).
fn pick(seed: u64, lo: u64, hi: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    lo + (z ^ (z >> 31)) % (hi - lo)
}

fn uninterrupted(root: &Path, args: &[String]) -> PathBuf {
    let dir = root.join("whole");
    ok(&movi().args(args).arg("--out").arg(&dir).output().unwrap());
    dir
}

/// Kills (an abort right after tick `t`, snapshots every `every` ticks), resumes.
fn killed_at(args: &[String], dir: &Path, every: u64, t: u64, resume: bool) {
    let mut c = movi();
    c.args(args)
        .args(["--snapshot-every-ticks", &every.to_string()]);
    if resume {
        c.arg("--resume").arg(dir);
    } else {
        c.arg("--out").arg(dir);
    }
    let out = c
        .env("MOVI_TEST_ABORT_AFTER_TICK", t.to_string())
        .output()
        .unwrap();
    assert!(!out.status.success(), "the run was not killed at tick {t}");
}

fn resume(args: &[String], dir: &Path) -> Output {
    movi().args(args).arg("--resume").arg(dir).output().unwrap()
}

fn killed_and_resumed_runs_match(policy: &str) {
    let root = common::temp_dir(&format!("snapshot-kill-{policy}"));
    for seed in [3u64, 11] {
        let args = base(policy, seed);
        let whole = uninterrupted(&root, &args);
        // Killed twice: once in the first run, once in the resumed one; the snapshot
        // each resumes from is some ticks before the kill, so rows written in between
        // must be discarded.
        let dir = root.join(format!("killed-{seed}"));
        let every = pick(seed, 4, 9);
        let t1 = pick(seed ^ 1, 10, 70);
        let t2 = pick(seed ^ 2, t1 + 10, 140);
        killed_at(&args, &dir, every, t1, false);
        assert!(dir.join(".movi-snapshot/snapshot.bin").is_file());
        killed_at(&args, &dir, every, t2, true);
        ok(&resume(&args, &dir));
        assert_same(&whole, &dir);
    }
}

#[test]
fn killed_runs_without_dispatch_resume_to_the_same_bytes() {
    killed_and_resumed_runs_match("none");
}

#[test]
fn killed_rhc_runs_resume_to_the_same_bytes() {
    killed_and_resumed_runs_match("rhc");
}

#[test]
fn killed_dqn_runs_resume_to_the_same_bytes() {
    killed_and_resumed_runs_match("dqn");
}

/// Waits until `path` exists (or the child exits); false if it never did.
fn wait_for(path: &Path, child: &mut std::process::Child) -> bool {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if path.is_file() {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// A longer run, so a signal arrives while it is still going.
fn long(policy: &str) -> Vec<String> {
    let mut a = base(policy, 5);
    a.extend(["--set".into(), "sim.duration_min=1440".into()]);
    a
}

#[test]
fn a_real_sigkill_at_a_random_instant_resumes_to_the_same_bytes() {
    let root = common::temp_dir("snapshot-sigkill");
    let args = long("none");
    let whole = uninterrupted(&root, &args);
    let dir = root.join("killed");
    let mut child = movi()
        .args(&args)
        .args(["--snapshot-every-ticks", "3", "--out"])
        .arg(&dir)
        .spawn()
        .unwrap();
    assert!(
        wait_for(&dir.join(".movi-snapshot/snapshot.bin"), &mut child),
        "no snapshot appeared"
    );
    std::thread::sleep(Duration::from_millis(pick(
        std::process::id() as u64,
        0,
        200,
    )));
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run finished before it was killed");
    ok(&resume(&args, &dir));
    assert_same(&whole, &dir);
}

#[test]
fn sigterm_writes_a_snapshot_exits_75_and_the_run_resumes() {
    let root = common::temp_dir("snapshot-sigterm");
    let args = long("none");
    let whole = uninterrupted(&root, &args);
    let dir = root.join("stopped");
    let mut child = movi()
        .args(&args)
        .args(["--snapshot-every-ticks", "20", "--out"])
        .arg(&dir)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // A first snapshot: the loop runs and the handlers are in place.
    assert!(
        wait_for(&dir.join(".movi-snapshot/snapshot.bin"), &mut child),
        "the run never started"
    );
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(75), "{stderr}");
    assert!(stderr.contains("stopped by a signal"), "{stderr}");
    assert!(dir.join(".movi-snapshot/snapshot.bin").is_file());
    assert!(!dir.join("manifest.json").exists());
    ok(&resume(&args, &dir));
    assert_same(&whole, &dir);
}

fn refused(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted; expected `{needle}`");
    assert!(stderr.contains(needle), "expected `{needle}` in: {stderr}");
}

#[test]
fn foreign_truncated_and_other_runs_snapshots_are_refused() {
    let root = common::temp_dir("snapshot-refusals");
    let args = base("none", 2);
    let dir = root.join("run");
    killed_at(&args, &dir, 5, 40, false);
    let snap = dir.join(".movi-snapshot/snapshot.bin");
    let good = std::fs::read(&snap).unwrap();

    // Another configuration: the differing field is named.
    // (The fleet flag changed: a flag and a --set of one field are an error.)
    let mut other = args.clone();
    let fleet = other
        .iter()
        .position(|a| a == "--fleet")
        .expect("a fleet flag")
        + 1;
    other[fleet] = "61".into();
    refused(
        &resume(&other, &dir),
        "fleet.size is 60 in the snapshot, 61 here",
    );
    // Another policy's snapshot.
    refused(&resume(&base("rhc", 2), &dir), "dispatch.policy");

    // Another movi version (the JSON header rewritten, same length).
    let version = env!("CARGO_PKG_VERSION");
    let needle = format!("\"movi_version\":\"{version}\"");
    let at = good
        .windows(needle.len())
        .position(|w| w == needle.as_bytes())
        .expect("the header names the version")
        + 16;
    let mut patched = good.clone();
    let fake: String = version
        .chars()
        .map(|c| if c.is_ascii_digit() { '9' } else { c })
        .collect();
    patched[at..at + version.len()].copy_from_slice(fake.as_bytes());
    std::fs::write(&snap, &patched).unwrap();
    refused(&resume(&args, &dir), &format!("written by movi {fake}"));

    // Truncated, and not a snapshot at all.
    std::fs::write(&snap, &good[..good.len() / 2]).unwrap();
    refused(&resume(&args, &dir), "truncated");
    std::fs::write(&snap, b"PAR1 this is no snapshot").unwrap();
    refused(&resume(&args, &dir), "not a movi snapshot");

    // The good one still resumes after all that; resuming again says it is finished.
    std::fs::write(&snap, &good).unwrap();
    ok(&resume(&args, &dir));
    refused(&resume(&args, &dir), "finished");
    // A directory without a snapshot.
    refused(&resume(&args, &root.join("nothing")), "holds no snapshot");
}

/// `movi train dqn` killed (SIGKILL, at a random instant after its first checkpoint) and
/// resumed with `--resume` writes the uninterrupted training's weights, bit for bit.
#[test]
fn a_killed_dqn_training_resumes_to_the_same_weights() {
    let root = common::temp_dir("snapshot-train");
    let train = |out: &Path| {
        let mut c = movi();
        c.args([
            "train",
            "dqn",
            "-q",
            "--steps",
            "120",
            "--seed",
            "4",
            "--checkpoint-every",
            "10",
            "--set",
            "fleet.size=120",
            "--set",
            "synthetic.weekday_requests=6000",
            "--set",
            "dqn.learn_start=20",
            "--set",
            "dqn.batch_size=4",
            "--set",
            "dqn.replay_capacity=500",
            "--out",
        ])
        .arg(out);
        c
    };
    let whole = root.join("whole.safetensors");
    ok(&train(&whole).output().unwrap());
    let cut = root.join("cut.safetensors");
    let state = root.join("cut.state");
    let mut child = train(&cut).spawn().unwrap();
    assert!(wait_for(&state, &mut child), "no training state appeared");
    std::thread::sleep(Duration::from_millis(pick(
        std::process::id() as u64,
        0,
        300,
    )));
    child.kill().unwrap();
    child.wait().unwrap();
    ok(&train(&cut).arg("--resume").output().unwrap());
    assert!(
        std::fs::read(&whole).unwrap() == std::fs::read(&cut).unwrap(),
        "the resumed training's weights differ"
    );
    assert_eq!(
        outputs_of(&root.join("whole.training.parquet")),
        outputs_of(&root.join("cut.training.parquet")),
        "the training logs differ"
    );
}

fn outputs_of(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap()
}
