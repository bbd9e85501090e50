//! `movi sweep`'s CLI side: the sweep itself (axes, points, resuming from snapshots,
//! running) is [`movi_systems::sweep`], shared with the Python module; this adds the
//! progress bar.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
pub use movi_systems::sweep::{Point, Ran, parse_axis, points, prepare_dqn};
use movi_systems::{BuildInfo, SnapshotOptions};
use std::io::IsTerminal;
use std::path::Path;

/// Runs the given points with `jobs` threads behind a progress bar, with snapshots as
/// `snap` says (see [`movi_systems::sweep::run_points`]).
pub fn run_points(
    points: &[Point],
    out: &Path,
    scenario_dir: Option<&Path>,
    jobs: usize,
    build: &BuildInfo,
    quiet: bool,
    snap: &SnapshotOptions,
) -> Result<Ran> {
    let bar = ProgressBar::new(points.len() as u64);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:40}] {pos}/{len} points (eta {eta})")
            .expect("valid template"),
    );
    let result =
        movi_systems::sweep::run_points(points, out, scenario_dir, jobs, build, snap, &|| {
            bar.inc(1)
        });
    bar.finish_and_clear();
    Ok(result?)
}
