//! `movi sweep --emit-slurm`: a sweep as a Slurm job array, and the job that collects it.
//!
//! One array task runs one point (`movi sweep ... --point $SLURM_ARRAY_TASK_ID`), so the
//! cluster's directory has exactly the layout and bytes of the same sweep run locally (CI
//! checks this against a real single-node Slurm: `.ci/slurm.sh`). The script pins what a
//! task needs to find: the absolute path of the movi that wrote it (`MOVI` overrides), the
//! directory it was written from (`--chdir`), and per-task logs under `OUT/slurm-logs/`
//! (appended to across requeues, so a log shows every attempt). Resources are estimated per
//! point from what is known before running (see [`Resources`]); the array asks for the largest
//! point's. A point is atomic — its directory is cleared and rewritten by a rerun, and a
//! finished one is skipped — so a task that Slurm requeues (`--requeue`: preemption, node
//! failure) runs its point again. Within a point, a task resumes from the point's snapshot when
//! it has one (`movi sweep` resumes a point directory holding a snapshot by itself): Slurm
//! signals the batch shell 60 s before the time limit (`--signal=B:TERM@60`) and on preemption,
//! the script passes SIGTERM on to movi, which writes a snapshot and exits with 75, and the
//! script puts the task back in the queue (`scontrol requeue`) to go on from there.

use crate::sweep::Point;
use std::path::Path;

/// Cluster options forwarded into the script's `#SBATCH` header.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--account`.
    pub account: Option<String>,
}

/// What one point asks of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resources {
    /// Memory, MiB.
    pub mem_mb: u64,
    /// Time limit, minutes.
    pub time_min: u64,
}

/// Seconds per simulated vehicle-day on one core (README, Speed: a paper-scale day of
/// 8000 vehicles and about 400 000 requests takes about 10 s without dispatch, 60 s with
/// RHC, 20 s for the DQN with one whole-map pass per tick, 230 s for its exact update).
fn seconds_per_vehicle_day(config: &movi_engine::config::SimConfig) -> f64 {
    let per_day_at_8000 = match config.dispatch.policy.as_str() {
        "rhc" => 60.0,
        "dqn" | "dqn-star" if config.dqn.refresh_after_moves <= 1 => 240.0,
        "dqn" | "dqn-star" => 20.0,
        _ => 10.0,
    };
    per_day_at_8000 / 8000.0
}

impl Resources {
    /// The estimate for a point: memory 1 GiB plus 256 kB per vehicle (its state, output
    /// rows and a day's share of requests at the paper's 50 a vehicle-day), rounded up to
    /// 256 MiB; time ten times the measured speed for its policy, fleet and simulated
    /// minutes, at least 10 minutes (a loaded node, a slow disk, the scenario's loading).
    pub fn of(point: &Point) -> Self {
        let c = &point.config;
        let vehicles = c.fleet.size as f64;
        let mem_mb = 1024.0 + vehicles * 0.25;
        let days = c.sim.duration_min as f64 / 1440.0;
        let seconds = seconds_per_vehicle_day(c) * vehicles.max(1.0) * days;
        Resources {
            mem_mb: (mem_mb / 256.0).ceil() as u64 * 256,
            time_min: ((seconds * 10.0) / 60.0).ceil().max(10.0) as u64,
        }
    }

    /// The largest of each over `points` (a job array asks for one size).
    pub fn max_over(points: &[Point]) -> Self {
        points.iter().map(Self::of).fold(
            Resources {
                mem_mb: 256,
                time_min: 10,
            },
            |a, b| Resources {
                mem_mb: a.mem_mb.max(b.mem_mb),
                time_min: a.time_min.max(b.time_min),
            },
        )
    }
}

fn hhmm(minutes: u64) -> String {
    format!("{}:{:02}:00", minutes / 60, minutes % 60)
}

/// The job-array script running `points` with the sweep's arguments `args` (without
/// `--emit-slurm`, `--point`, `--list`) by the movi at `movi`, from `workdir`, logging to
/// `out/slurm-logs/`.
pub fn array_script(
    args: &[String],
    points: &[Point],
    out: &Path,
    movi: &Path,
    workdir: &Path,
    options: &SlurmOptions,
) -> String {
    let quoted: Vec<String> = args.iter().map(|a| shell_quote(a)).collect();
    let r = Resources::max_over(points);
    let logs = out.join("slurm-logs");
    let mut header = format!(
        "#SBATCH --job-name=movi-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --mem={mem}M\n\
         #SBATCH --time={time}\n\
         #SBATCH --requeue\n\
         #SBATCH --signal=B:TERM@60\n\
         #SBATCH --chdir={dir}\n\
         #SBATCH --output={logs}/%A_%a.log\n\
         #SBATCH --open-mode=append\n",
        last = points.len().saturating_sub(1),
        mem = r.mem_mb,
        time = hhmm(r.time_min),
        dir = workdir.display(),
        logs = logs.display(),
    );
    header += &extra_header(options);
    format!(
        "#!/bin/bash\n\
         # movi sweep as a Slurm job array: one task per point ({n} points), written by\n\
         # `movi sweep --emit-slurm`. Submit, then collect (README, \"On a cluster\"):\n\
         #   jid=$(sbatch --parsable THIS_FILE)\n\
         #   sbatch --dependency=afterok:$jid THIS_FILE.collect\n\
         # Resources are the largest point's estimate (memory 1 GiB + 256 kB a vehicle; time\n\
         # 10x the measured speed of its policy, fleet and simulated minutes, at least 10 min).\n\
         # SIGTERM (60 s before the time limit, or preemption) makes movi snapshot its point\n\
         # and exit 75; the task is then requeued and resumes from the snapshot.\n\
         {header}\
         set -uo pipefail\n\
         MOVI=${{MOVI:-{movi}}}\n\
         \"$MOVI\" sweep {args} --point \"$SLURM_ARRAY_TASK_ID\" &\n\
         pid=$!\n\
         trap 'kill -TERM \"$pid\" 2>/dev/null' TERM INT\n\
         rc=0; wait \"$pid\" || rc=$?\n\
         # A trapped signal interrupts wait (status > 128): wait again for movi's own status.\n\
         # Bash can lose it when movi exits meanwhile (wait then says 127, or even -1), so\n\
         # whether the point stopped with a snapshot is also read from its directory.\n\
         while [ \"$rc\" -gt 128 ]; do\n\
         \x20 last=$rc; rc=0; wait \"$pid\" || rc=$?\n\
         \x20 if [ \"$rc\" -eq 127 ] || [ \"$rc\" -lt 0 ]; then rc=$last; break; fi\n\
         done\n\
         points=(\n{dirs}\n)\n\
         snapshot=\"${{points[$SLURM_ARRAY_TASK_ID]}}/.movi-snapshot/snapshot.bin\"\n\
         if [ \"$rc\" -eq 75 ] || {{ [ \"$rc\" -gt 128 ] && [ -f \"$snapshot\" ]; }}; then\n\
         \x20 scontrol requeue \"${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}\" && exit 0\n\
         fi\n\
         exit \"$rc\"\n",
        n = points.len(),
        movi = shell_quote(&movi.display().to_string()),
        args = quoted.join(" "),
        dirs = points
            .iter()
            .map(|p| format!(
                "  {}",
                shell_quote(&out.join(&p.rel_dir).display().to_string())
            ))
            .collect::<Vec<_>>()
            .join("\n"),
    )
}

/// The collection job: `movi compare` over the sweep's directory, into
/// `out/compare.txt`, run after the array (`--dependency=afterok:JOB`).
pub fn collect_script(out: &Path, movi: &Path, workdir: &Path, options: &SlurmOptions) -> String {
    let logs = out.join("slurm-logs");
    format!(
        "#!/bin/bash\n\
         # Collects the movi sweep in {out}: the paper-style table into compare.txt.\n\
         # Submit after the array: sbatch --dependency=afterok:ARRAY_JOB_ID THIS_FILE\n\
         #SBATCH --job-name=movi-compare\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --mem=1024M\n\
         #SBATCH --time=0:10:00\n\
         #SBATCH --chdir={dir}\n\
         #SBATCH --output={logs}/compare-%j.log\n\
         {extra}\
         set -euo pipefail\n\
         MOVI=${{MOVI:-{movi}}}\n\
         \"$MOVI\" compare {out_q} > {table}\n",
        out = out.display(),
        dir = workdir.display(),
        logs = logs.display(),
        extra = extra_header(options),
        movi = shell_quote(&movi.display().to_string()),
        out_q = shell_quote(&out.display().to_string()),
        table = shell_quote(&out.join("compare.txt").display().to_string()),
    )
}

fn extra_header(options: &SlurmOptions) -> String {
    let mut s = String::new();
    if let Some(p) = &options.partition {
        s += &format!("#SBATCH --partition={}\n", shell_quote(p));
    }
    if let Some(a) = &options.account {
        s += &format!("#SBATCH --account={}\n", shell_quote(a));
    }
    s
}

/// Refuses to replace `path` unless it is absent or a script movi wrote (its second line
/// says so): `--emit-slurm` must not overwrite a file the user keeps there.
pub fn refuse_foreign(path: &Path) -> anyhow::Result<()> {
    let Ok(text) = std::fs::read(path) else {
        return Ok(());
    };
    let text = String::from_utf8_lossy(&text);
    let second = text.lines().nth(1).unwrap_or("");
    if second.starts_with("# movi sweep as a Slurm job array")
        || second.starts_with("# Collects the movi sweep")
    {
        return Ok(());
    }
    anyhow::bail!(
        "{} exists and is not a script `movi sweep --emit-slurm` wrote: not overwriting it \
         (remove it or name another file)",
        path.display()
    )
}

/// `s` as one shell word.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=,:".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::config::SimConfig;

    fn point(policy: &str, fleet: u32, minutes: u32) -> Point {
        let mut config = SimConfig::default();
        config.dispatch.policy = policy.into();
        config.fleet.size = fleet;
        config.sim.duration_min = minutes;
        Point {
            index: 0,
            config,
            rel_dir: "p".into(),
        }
    }

    #[test]
    fn resources_grow_with_the_fleet_the_policy_and_the_days() {
        let small = Resources::of(&point("none", 80, 360));
        assert_eq!(
            small,
            Resources {
                mem_mb: 1280,
                time_min: 10
            }
        );
        let rhc_week = Resources::of(&point("rhc", 8000, 7 * 1440));
        // 60 s a day × 7 days × 10 = 70 minutes; 1 GiB + 2000 MiB.
        assert_eq!(
            rhc_week,
            Resources {
                mem_mb: 3072,
                time_min: 70
            }
        );
        let all = Resources::max_over(&[point("none", 80, 360), point("rhc", 8000, 1440)]);
        assert_eq!(
            all,
            Resources {
                mem_mb: 3072,
                time_min: 10
            }
        );
        assert_eq!(hhmm(70), "1:10:00");
    }

    #[test]
    fn scripts_name_the_binary_the_directory_and_the_cluster_options() {
        let points = vec![point("none", 80, 360), point("rhc", 80, 360)];
        let opts = SlurmOptions {
            partition: Some("short".into()),
            account: Some("lab's".into()),
        };
        let s = array_script(
            &[
                "--policy".into(),
                "none,rhc".into(),
                "--out".into(),
                "my sweep".into(),
            ],
            &points,
            Path::new("/data/my sweep"),
            Path::new("/opt/movi/bin/movi"),
            Path::new("/home/u"),
            &opts,
        );
        assert!(s.contains("#SBATCH --array=0-1\n"), "{s}");
        assert!(s.contains("#SBATCH --chdir=/home/u\n"), "{s}");
        assert!(
            s.contains("#SBATCH --output=/data/my sweep/slurm-logs/%A_%a.log"),
            "{s}"
        );
        assert!(
            s.contains("#SBATCH --partition=short\n#SBATCH --account='lab'\\''s'\n"),
            "{s}"
        );
        assert!(s.contains("MOVI=${MOVI:-/opt/movi/bin/movi}"), "{s}");
        assert!(
            s.contains("\"$MOVI\" sweep --policy none,rhc --out 'my sweep' --point"),
            "{s}"
        );
        // Stopped with a snapshot (exit 75) on SIGTERM, then requeued to resume.
        assert!(s.contains("#SBATCH --signal=B:TERM@60\n"), "{s}");
        assert!(
            s.contains("trap 'kill -TERM \"$pid\" 2>/dev/null' TERM"),
            "{s}"
        );
        assert!(
            s.contains("if [ \"$rc\" -eq 75 ] || { [ \"$rc\" -gt 128 ] && [ -f \"$snapshot\" ]; }; then\n  scontrol requeue"),
            "{s}"
        );
        // Each task finds its point's snapshot (the behaviour is tests/sweep.rs's).
        assert!(s.contains("points=(\n  "), "{s}");
        let c = collect_script(
            Path::new("/data/sw"),
            Path::new("/opt/movi"),
            Path::new("/home/u"),
            &SlurmOptions::default(),
        );
        assert!(
            c.contains("\"$MOVI\" compare /data/sw > /data/sw/compare.txt"),
            "{c}"
        );
        assert_eq!(shell_quote(""), "''");
    }
}
