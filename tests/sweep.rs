//! `movi sweep`: the product of points, exactly one point with `--point K`, resumption,
//! the hive layout, and a valid Slurm job array.

mod common;

use common::temp_dir;
use std::process::Command;

fn movi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_movi"))
}

const AXES: [&str; 8] = [
    "--set",
    "lambda=10,20",
    "--set",
    "sim.duration_min=90",
    "--policy",
    "none,rhc",
    "--seeds",
    "2",
];

fn run(args: &[&str], out: &std::path::Path) -> String {
    let o = movi()
        .arg("sweep")
        .args(AXES)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

#[test]
fn list_point_resume_and_slurm() {
    let dir = temp_dir("sweep");
    let out = dir.join("s");
    let list = run(&["--list"], &out);
    let lines: Vec<&str> = list.lines().collect();
    assert_eq!(lines.len(), 2 * 2 * 2);
    assert_eq!(
        lines[0],
        "0\tpolicy=none/lambda=10/sim_duration_min=90/seed=1"
    );
    assert_eq!(
        lines[5],
        "5\tpolicy=rhc/lambda=10/sim_duration_min=90/seed=2"
    );
    assert!(!out.exists(), "--list runs nothing");

    // --point K runs exactly point K.
    run(&["--point", "5", "-q"], &out);
    let summaries: Vec<_> = walk(&out)
        .into_iter()
        .filter(|p| p.ends_with("summary.parquet"))
        .collect();
    assert_eq!(summaries.len(), 1, "{summaries:?}");
    assert!(
        summaries[0]
            .to_string_lossy()
            .contains("policy=rhc/lambda=10/sim_duration_min=90/seed=2")
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            out.join("policy=rhc/lambda=10/sim_duration_min=90/seed=2/manifest.json"),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(manifest["seed"], 2);
    assert_eq!(manifest["config"]["dispatch"]["lambda"], 10.0);
    assert_eq!(manifest["config"]["dispatch"]["policy"], "rhc");

    // The whole sweep then runs the other seven and skips the finished one; a rerun skips all.
    let text = run(&["-q", "--jobs", "2"], &out);
    assert!(text.contains("(7 run, 1 already complete)"), "{text}");
    let text = run(&["-q"], &out);
    assert!(text.contains("(0 run, 8 already complete)"), "{text}");
    // A crashed point (incomplete manifest) is redone.
    let m = out.join("policy=none/lambda=20/sim_duration_min=90/seed=1/manifest.json");
    std::fs::remove_file(&m).unwrap();
    let text = run(&["-q"], &out);
    assert!(text.contains("(1 run, 7 already complete)"), "{text}");

    // The comparison table: one row per policy × λ, rhc against none in the same setting.
    let o = movi().arg("compare").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8(o.stdout).unwrap();
    assert_eq!(table.lines().count(), 1 + 4, "{table}");
    assert!(
        table.contains("reject vs none") && table.contains("±"),
        "{table}"
    );
    let rhc_row = table
        .lines()
        .find(|l| l.starts_with("policy=rhc/lambda=20"))
        .unwrap();
    assert!(
        // 04:00-05:30 rejects nothing, so no relative change exists; rhc is never compared
        // with itself.
        rhc_row.trim_end().ends_with('-'),
        "{rhc_row}"
    );

    let script = dir.join("array.sh");
    let text = run(&["--emit-slurm", script.to_str().unwrap()], &out);
    assert!(text.contains("8 array tasks"), "{text}");
    let s = std::fs::read_to_string(&script).unwrap();
    assert!(s.starts_with("#!/bin/bash\n"));
    assert!(s.contains("#SBATCH --array=0-7"), "{s}");
    assert!(
        s.contains("\"$MOVI\" sweep --set lambda=10,20")
            && s.contains("--point \"$SLURM_ARRAY_TASK_ID\""),
        "{s}"
    );
    assert!(
        s.contains(&format!("MOVI=${{MOVI:-{}}}", env!("CARGO_BIN_EXE_movi"))),
        "{s}"
    );
    assert!(
        s.contains("#SBATCH --requeue") && s.contains("#SBATCH --mem="),
        "{s}"
    );
    let exec = s
        .lines()
        .find(|l| l.starts_with("\"$MOVI\" sweep"))
        .unwrap();
    assert!(!exec.contains("--emit-slurm"), "{exec}");
    // The collection job, and the log directory Slurm will not create itself.
    let collect = std::fs::read_to_string(dir.join("array.sh.collect")).unwrap();
    assert!(collect.contains("compare"), "{collect}");
    assert!(out.join("slurm-logs").is_dir());
    // A file movi did not write is not overwritten.
    let mine = dir.join("notes.sh");
    std::fs::write(&mine, "#!/bin/bash\necho my own\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_movi"))
        .current_dir(&dir)
        .args(["sweep", "--out"])
        .arg(&out)
        .args(["--set", "lambda=10,20", "--emit-slurm"])
        .arg(&mine)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not overwriting"));
    assert_eq!(
        std::fs::read_to_string(&mine).unwrap(),
        "#!/bin/bash\necho my own\n"
    );
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .status()
        .unwrap();
    assert!(syntax.success(), "the script parses");
}

#[test]
fn bad_axes_and_points_are_clear_errors() {
    let dir = temp_dir("sweep_bad");
    let o = movi()
        .args(["sweep", "--set", "lambda", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("NAME=VALUE"));
    let o = movi()
        .args(["sweep", "--set", "lambda=-5", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("dispatch.lambda"));
    let o = movi()
        .args(["sweep", "--point", "3", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 points"));
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn days_are_separate_simulations_and_compare_averages_each_seed_over_them() {
    let dir = temp_dir("sweep_days");
    let out = dir.join("s");
    let o = movi()
        .args(["sweep", "-q", "--policy", "none", "--seeds", "2"])
        .args([
            "--set",
            "day=2016-06-06,2016-06-11",
            "--set",
            "sim.duration_min=60",
        ])
        .args(["--set", "sim.warmup_min=5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Each day starts at its own 4 a.m.
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            out.join(
            "policy=none/day=2016-06-11T04:00:00/sim_duration_min=60/sim_warmup_min=5/seed=2/manifest.json",
        ),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(m["config"]["sim"]["start"], "2016-06-11T04:00:00");
    let table = |extra: &[&str]| {
        let o = movi()
            .arg("compare")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let per_day = table(&[]);
    assert!(
        per_day.contains("day=2016-06-06") && per_day.contains("day=2016-06-11"),
        "{per_day}"
    );
    let averaged = table(&["--average-over", "day"]);
    assert!(averaged.contains("averaged over day"), "{averaged}");
    let rows: Vec<&str> = averaged
        .lines()
        .filter(|l| l.starts_with("policy="))
        .collect();
    assert_eq!(rows.len(), 1, "{averaged}");
    assert!(
        rows[0].starts_with("policy=none/")
            && !rows[0].contains("day=")
            && rows[0].contains("   2 "),
        "{averaged}"
    );
    // A seed missing one day's run entirely (its directory gone) would average another
    // set of days: refused, naming the group; printed, flagged, with --allow-mixed.
    std::fs::remove_dir_all(
        out.join("policy=none/day=2016-06-11T04:00:00/sim_duration_min=60/sim_warmup_min=5/seed=2"),
    )
    .unwrap();
    let o = movi()
        .args(["compare", "--average-over", "day"])
        .arg(&out)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("policy=none/sim_duration_min=60/sim_warmup_min=5")
            && e.contains("different numbers of runs")
            && e.contains("seed=1: 2 runs, seed=2: 1 run")
            && e.contains("--allow-mixed"),
        "{e}"
    );
    let flagged = table(&["--average-over", "day", "--allow-mixed"]);
    assert!(flagged.contains("WARNING"), "{flagged}");
    // A date that is not one is an error naming it.
    let o = movi()
        .args(["sweep", "--list", "--set", "day=2016-06-31", "--out"])
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("day=2016-06-31"));
}

/// The emitted array script under a signal, without Slurm: a stand-in movi that has written
/// "a snapshot" into the point's directory and exits 75 the instant it gets SIGTERM, and
/// a stand-in `scontrol` that records what it was asked. The signal goes to the batch shell
/// alone (`--signal=B:TERM`, which the script passes on) and to the whole process group
/// (a preemption signals every process of the job). Regression: the script decided whether
/// movi was still running with `kill -0` after its trap, so when movi had already exited
/// its 75 was lost (bash reported the trap's 143, or even -1) and the task was never
/// requeued: 9 of 20 group signals on this machine (`kill -TERM -- -PGID`).
#[test]
fn a_signalled_array_task_passes_sigterm_on_and_requeues_when_movi_stops_with_75() {
    use std::os::unix::fs::PermissionsExt;
    let dir = temp_dir("sweep_slurm_signal");
    let script = dir.join("array.sh");
    let out = dir.join("out");
    let o = movi()
        .args(["sweep", "--policy", "none", "--set", "sim.duration_min=60"])
        .arg("--out")
        .arg(&out)
        .arg("--emit-slurm")
        .arg(&script)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let snap_dir = out.join("policy=none/sim_duration_min=60/seed=1/.movi-snapshot");
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let stub = |name: &str, body: &str| {
        let p = bin.join(name);
        std::fs::write(&p, format!("#!/bin/bash\n{body}\n")).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        p
    };
    let log = dir.join("log");
    let fake_movi = stub(
        "movi",
        &format!(
            "trap 'echo snapshot >> {log}; exit 75' TERM\n\
             mkdir -p {snap}\ntouch {snap}/snapshot.bin\necho started >> {log}\n\
             sleep 30 & wait\nexit 0",
            snap = snap_dir.display(),
            log = log.display()
        ),
    );
    stub(
        "scontrol",
        &format!("echo \"scontrol $*\" >> {}", log.display()),
    );
    for round in 0..10 {
        let group = round % 5 != 0;
        std::fs::write(&log, "").unwrap();
        let _ = std::fs::remove_dir_all(&snap_dir);
        // setsid: the script leads its own process group, which a group signal reaches.
        let mut child = Command::new("setsid")
            .arg("bash")
            .arg(&script)
            .env("MOVI", &fake_movi)
            .env("SLURM_ARRAY_JOB_ID", "41")
            .env("SLURM_ARRAY_TASK_ID", "0")
            .env(
                "PATH",
                format!("{}:{}", bin.display(), std::env::var("PATH").unwrap()),
            )
            .spawn()
            .unwrap();
        let t0 = std::time::Instant::now();
        while !std::fs::read_to_string(&log).unwrap().contains("started") {
            assert!(
                t0.elapsed().as_secs() < 20,
                "the stand-in movi never started"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let target = if group {
            format!("-{}", child.id())
        } else {
            child.id().to_string()
        };
        let killed = Command::new("kill")
            .args(["-TERM", "--", &target])
            .status()
            .unwrap();
        assert!(killed.success());
        let status = child.wait().unwrap();
        let seen = std::fs::read_to_string(&log).unwrap();
        assert!(
            seen.contains("snapshot"),
            "round {round}: movi not signalled: {seen}"
        );
        assert!(
            seen.contains("scontrol requeue 41_0"),
            "round {round} (group signal: {group}): not requeued (exit {status}): {seen}"
        );
        assert!(status.success(), "round {round}: {status}");
    }
}
