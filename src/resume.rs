//! Snapshots from the command line: the options of `movi run` and `movi sweep`, and
//! the signals that stop a run with a snapshot (README, "Snapshot and resume").
//!
//! SIGTERM or SIGINT sets a flag; the run writes a snapshot at the next tick boundary and
//! exits with [`EXIT_STOPPED`] (75, EX_TEMPFAIL: try again later), which is what a
//! Slurm script requeues on. A second signal while the first is handled ends the process
//! at once (code 1), for an impatient Ctrl-C.

use anyhow::{Context, Result, bail};
use movi_systems::SnapshotOptions;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Exit status of a run stopped by a signal after writing its snapshot.
pub const EXIT_STOPPED: i32 = 75;

/// Environment variable for crash tests: abort (as a kill -9 would) right after this tick.
const ABORT_AFTER_TICK: &str = "MOVI_TEST_ABORT_AFTER_TICK";

/// When a run writes snapshots.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SnapshotArgs {
    /// Write a snapshot of the whole simulation into the run directory every M minutes of
    /// wall-clock time (atomically; `--resume DIR` continues from it). A signal
    /// (SIGTERM, SIGINT) always writes one and exits with code 75.
    #[arg(long, value_name = "M")]
    pub snapshot_every_min: Option<f64>,
    /// Write a snapshot every N simulated ticks (deterministic, unlike wall-clock time).
    #[arg(long, value_name = "N")]
    pub snapshot_every_ticks: Option<u64>,
}

/// The run's snapshot options, with SIGTERM and SIGINT handlers installed.
pub fn options(args: &SnapshotArgs, resume: bool, report: bool) -> Result<SnapshotOptions> {
    let every = match args.snapshot_every_min {
        Some(m) if !(m.is_finite() && m > 0.0) => {
            bail!("--snapshot-every-min {m}: expected a positive number of minutes")
        }
        Some(m) => Some(Duration::from_secs_f64(m * 60.0)),
        None => None,
    };
    if args.snapshot_every_ticks == Some(0) {
        bail!("--snapshot-every-ticks 0: expected a positive number of ticks");
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // Registered first, so it sees the flag as the previous signal left it.
        signal_hook::flag::register_conditional_shutdown(sig, 1, stop.clone())
            .context("installing a signal handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing a signal handler")?;
    }
    let abort_after_tick = match std::env::var(ABORT_AFTER_TICK) {
        Ok(v) => Some(
            v.parse::<u64>()
                .with_context(|| format!("{ABORT_AFTER_TICK}={v}: expected a tick number"))?,
        ),
        Err(_) => None,
    };
    Ok(SnapshotOptions {
        every,
        every_ticks: args.snapshot_every_ticks,
        stop: Some(stop),
        resume,
        report,
        abort_after_tick,
    })
}
