//! `movi sweep`'s CLI side: the sweep itself (axes, points, resuming, running) is
//! [`movi_systems::sweep`], shared with the Python module; this adds the progress bar.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use movi_systems::BuildInfo;
pub use movi_systems::sweep::{Point, parse_axis, points, prepare_dqn};
use std::io::IsTerminal;
use std::path::Path;

/// Runs the given points with `jobs` threads behind a progress bar; returns (ran, skipped).
pub fn run_points(
    points: &[Point],
    out: &Path,
    scenario_dir: Option<&Path>,
    jobs: usize,
    build: &BuildInfo,
    quiet: bool,
) -> Result<(usize, usize)> {
    let bar = ProgressBar::new(points.len() as u64);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:40}] {pos}/{len} points (eta {eta})")
            .expect("valid template"),
    );
    let result =
        movi_systems::sweep::run_points(points, out, scenario_dir, jobs, build, &|| bar.inc(1));
    bar.finish_and_clear();
    Ok(result?)
}
