//! Output directories that never destroy inputs nor vouch for stale results.
//!
//! Two kinds of directory are written by movi: a *scenario* (`movi prepare --out`, marked
//! by `scenario.json`) and a *run* (`movi run --out`, marked by `manifest.json`). This
//! module keeps them apart whatever the paths look like (paths are resolved through
//! symlinks and `.`/`..` before they are compared):
//! - a run never writes into a scenario directory, nor below one ([`guard_run_out`]);
//! - a scenario is never written over a run directory, and replacing an earlier scenario
//!   replaces only the files movi wrote: a directory holding anything else is refused
//!   unless forced, and then the other files are kept ([`install_scenario`]);
//! - the temporary `.NAME.partial-PID` directory of a prepare that was killed is removed
//!   by the next prepare of the same name once its process is gone
//!   ([`sweep_stale_partials`]);
//! - before a run starts, the previous run's manifest and every file it listed are
//!   removed, manifest first ([`clear_previous_run`]), so that afterwards the directory
//!   holds exactly what the new manifest lists (plus files movi never wrote).

use crate::error::{EngineError, Result};
use std::path::{Component, Path, PathBuf};

/// The file that marks a prepared scenario directory.
pub const SCENARIO_MARKER: &str = "scenario.json";
/// The file that marks a run directory.
pub const RUN_MARKER: &str = "manifest.json";

/// Every file `movi prepare` writes into a scenario directory (`scenario.json` last).
pub const SCENARIO_FILES: &[&str] = &[
    "requests.parquet",
    "history.parquet",
    "other_trips.parquet",
    "network_nodes.parquet",
    "network_edges.parquet",
    "network_hierarchy.json",
    "cell_zones.parquet",
    "zones.json",
    "region_times.parquet",
    "zone_times.parquet",
    "prepare_report.json",
    SCENARIO_MARKER,
];

/// The tables every run may write, whether or not a manifest lists them (a run killed
/// after its old manifest was removed leaves no list behind).
pub const RUN_FILES: &[&str] = &[
    "summary.parquet",
    "timeseries.parquet",
    "requests.parquet",
    "vehicles.parquet",
    "positions.parquet",
    "dispatches.parquet",
    "forecast.parquet",
    "rhc_solves.parquet",
];

fn io(path: &Path, source: std::io::Error) -> EngineError {
    EngineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn refuse(path: &Path, message: impl Into<String>) -> EngineError {
    EngineError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// `path` made absolute and resolved as the kernel would: component by component,
/// existing prefixes canonicalised (symlinks followed, so `link/..` is the target's
/// parent), `.` dropped, and the part that does not exist yet appended as written.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().map_err(|e| io(path, e))?.join(path)
    };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => {
                out.push(other.as_os_str());
                if let Ok(canon) = out.canonicalize() {
                    out = canon;
                }
            }
        }
    }
    Ok(out)
}

/// The nearest directory at or above `dir` (resolved) holding `marker`, if any.
fn marked_ancestor(dir: &Path, marker: &str) -> Option<PathBuf> {
    dir.ancestors()
        .find(|a| a.join(marker).is_file())
        .map(Path::to_path_buf)
}

/// Refuses a run output directory that is, or lies inside, a prepared scenario (the
/// run's own `scenario_dir` or any other), whatever the spelling of the paths.
pub fn guard_run_out(out: &Path, scenario_dir: Option<&Path>) -> Result<()> {
    let out_r = resolve(out)?;
    if let Some(s) = scenario_dir {
        let s_r = resolve(s)?;
        if out_r.starts_with(&s_r) {
            return Err(refuse(
                out,
                format!(
                    "is the scenario directory {} (or inside it): a run never writes into a \
                     scenario; choose another --out",
                    s.display()
                ),
            ));
        }
    }
    if let Some(s) = marked_ancestor(&out_r, SCENARIO_MARKER) {
        return Err(refuse(
            out,
            format!(
                "lies in the prepared scenario {} (it has {SCENARIO_MARKER}): a run never writes \
                 into a scenario; choose another --out",
                s.display()
            ),
        ));
    }
    Ok(())
}

/// The resolved output path of a prepare and its temporary sibling `.NAME.partial-PID`.
pub fn partial_dir(out: &Path) -> Result<(PathBuf, PathBuf)> {
    let out_r = resolve(out)?;
    let (Some(parent), Some(name)) = (out_r.parent(), out_r.file_name()) else {
        return Err(refuse(
            out,
            "is not a directory a scenario can be written to",
        ));
    };
    let tmp = parent.join(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    Ok((out_r, tmp))
}

/// Whether process `pid` is alive; `None` where this cannot be told (no `/proc`).
fn process_alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    proc.join("self")
        .exists()
        .then(|| proc.join(pid.to_string()).exists())
}

/// Removes `.NAME.partial-PID` siblings of `out` whose process has ended (a killed
/// prepare); returns the directories removed. Partials of live processes are left alone.
pub fn sweep_stale_partials(out: &Path) -> Result<Vec<PathBuf>> {
    let out_r = resolve(out)?;
    let (Some(parent), Some(name)) = (out_r.parent(), out_r.file_name()) else {
        return Ok(Vec::new());
    };
    let prefix = format!(".{}.partial-", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(parent) else {
        return Ok(Vec::new());
    };
    let mut removed = Vec::new();
    for e in entries.flatten() {
        let file_name = e.file_name().to_string_lossy().to_string();
        let Some(pid) = file_name
            .strip_prefix(&prefix)
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && process_alive(pid) == Some(false) {
            let p = e.path();
            std::fs::remove_dir_all(&p).map_err(|e| io(&p, e))?;
            removed.push(p);
        }
    }
    removed.sort();
    Ok(removed)
}

/// Refuses a scenario output that is, or lies inside, a run directory.
pub fn guard_prepare_out(out: &Path) -> Result<()> {
    let out_r = resolve(out)?;
    if let Some(r) = marked_ancestor(&out_r, RUN_MARKER) {
        return Err(refuse(
            out,
            format!(
                "lies in the run directory {} (it has {RUN_MARKER}): a scenario never replaces \
                 run results; choose another --out",
                r.display()
            ),
        ));
    }
    Ok(())
}

/// Names in `dir` that movi's scenario writer did not produce (its files and their
/// `.tmp` leftovers excepted), sorted.
fn foreign_entries(dir: &Path) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| io(dir, e))? {
        let e = e.map_err(|e| io(dir, e))?;
        let name = e.file_name().to_string_lossy().to_string();
        let base = name.strip_suffix(".tmp").unwrap_or(&name);
        if !SCENARIO_FILES.contains(&base) {
            out.push(name);
        }
    }
    out.sort();
    Ok(out)
}

/// Moves the complete scenario in `tmp` to `out`. A missing `out` is renamed into place.
/// An existing one must be empty or an earlier scenario: then only movi's own files are
/// replaced (`scenario.json` removed first and installed last, so an interrupted
/// replacement is never mistaken for a scenario). Other files in it are refused unless
/// `force`, and kept either way. `tmp` is removed in every case.
pub fn install_scenario(tmp: &Path, out: &Path, force: bool) -> Result<()> {
    let result = install_inner(tmp, out, force);
    let _ = std::fs::remove_dir_all(tmp);
    result
}

/// Whether a scenario may be written to `out` (resolved): missing, empty, or an earlier
/// scenario with no other files (or `force`). Checked before a prepare starts and again
/// before its result is installed.
pub fn check_scenario_out(out: &Path, force: bool) -> Result<()> {
    if !out.exists() {
        return Ok(());
    }
    if !out.is_dir() {
        return Err(refuse(out, "exists and is not a directory"));
    }
    let foreign = foreign_entries(out)?;
    let is_scenario = out.join(SCENARIO_MARKER).is_file();
    if !is_scenario && !foreign.is_empty() {
        return Err(refuse(
            out,
            format!(
                "exists and is not a prepared scenario (it holds {}); refusing to write into it",
                show_names(&foreign)
            ),
        ));
    }
    if !foreign.is_empty() && !force {
        return Err(refuse(
            out,
            format!(
                "holds files movi did not write ({}); refusing to replace the scenario. \
                 Move them away, or pass --force to replace only movi's files and keep them",
                show_names(&foreign)
            ),
        ));
    }
    Ok(())
}

fn install_inner(tmp: &Path, out: &Path, force: bool) -> Result<()> {
    if !out.exists() {
        return std::fs::rename(tmp, out).map_err(|e| io(out, e));
    }
    check_scenario_out(out, force)?;
    let marker = out.join(SCENARIO_MARKER);
    if marker.exists() {
        std::fs::remove_file(&marker).map_err(|e| io(&marker, e))?;
    }
    for name in SCENARIO_FILES {
        let (from, to) = (tmp.join(name), out.join(name));
        if from.exists() {
            std::fs::rename(&from, &to).map_err(|e| io(&to, e))?;
        } else if to.is_file() {
            std::fs::remove_file(&to).map_err(|e| io(&to, e))?;
        }
        let stale = out.join(format!("{name}.tmp"));
        if stale.is_file() {
            std::fs::remove_file(&stale).map_err(|e| io(&stale, e))?;
        }
    }
    Ok(())
}

fn show_names(names: &[String]) -> String {
    let shown: Vec<&str> = names.iter().take(5).map(String::as_str).collect();
    if names.len() > shown.len() {
        format!("{}, ... ({} entries)", shown.join(", "), names.len())
    } else {
        shown.join(", ")
    }
}

/// A file name a manifest may list: one plain component, no separators.
fn plain_name(name: &str) -> bool {
    let mut c = Path::new(name).components();
    matches!(c.next(), Some(Component::Normal(_))) && c.next().is_none()
}

/// Removes the previous run from `dir` before a new one starts: its `manifest.json`
/// first (so a killed re-run never leaves a manifest vouching for old files), then every
/// output that manifest listed, the tables in [`RUN_FILES`] and their `.tmp` leftovers,
/// and the `.movi-snapshot/` directory of its snapshot and spooled tables.
/// Files movi never wrote are kept. Returns the names removed.
pub fn clear_previous_run(dir: &Path) -> Result<Vec<String>> {
    let manifest = dir.join(RUN_MARKER);
    let mut names: Vec<String> = RUN_FILES.iter().map(|s| s.to_string()).collect();
    if let Ok(text) = std::fs::read_to_string(&manifest)
        && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
        && let Some(outputs) = v["outputs"].as_array()
    {
        for o in outputs {
            if let Some(f) = o["file"].as_str()
                && plain_name(f)
                && f != RUN_MARKER
            {
                names.push(f.to_string());
            }
        }
    }
    let mut removed = Vec::new();
    for m in [RUN_MARKER.to_string(), format!("{RUN_MARKER}.tmp")] {
        let p = dir.join(&m);
        if p.is_file() {
            std::fs::remove_file(&p).map_err(|e| io(&p, e))?;
            removed.push(m);
        }
    }
    // An earlier run's snapshot and spooled tables (movi's own directory): a fresh run
    // must not be resumable into the old one.
    let snapshots = dir.join(crate::snapshot::SNAPSHOT_DIR);
    if snapshots.is_dir() {
        std::fs::remove_dir_all(&snapshots).map_err(|e| io(&snapshots, e))?;
        removed.push(crate::snapshot::SNAPSHOT_DIR.to_string());
    }
    names.sort();
    names.dedup();
    for n in names {
        for f in [n.clone(), format!("{n}.tmp")] {
            let p = dir.join(&f);
            if p.is_file() {
                std::fs::remove_file(&p).map_err(|e| io(&p, e))?;
                removed.push(f);
            }
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("movi-outdir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn resolve_drops_dots_and_follows_existing_prefix() {
        let d = tmp("resolve");
        std::fs::create_dir_all(d.join("s")).unwrap();
        let canon = d.join("s").canonicalize().unwrap();
        assert_eq!(resolve(&d.join("s/.")).unwrap(), canon);
        assert_eq!(resolve(&d.join("s/../s/./")).unwrap(), canon);
        assert_eq!(resolve(&d.join("s/new/./x")).unwrap(), canon.join("new/x"));
    }

    #[test]
    fn runs_never_go_into_scenarios() {
        let d = tmp("guard");
        let s = d.join("s");
        std::fs::create_dir_all(&s).unwrap();
        std::fs::write(s.join(SCENARIO_MARKER), "{}").unwrap();
        assert!(guard_run_out(&s, None).is_err());
        assert!(guard_run_out(&s.join("."), None).is_err());
        assert!(guard_run_out(&s.join("sub/run"), None).is_err());
        assert!(guard_run_out(&d.join("run"), Some(&s)).is_ok());
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&s, d.join("link")).unwrap();
            assert!(guard_run_out(&d.join("link"), None).is_err());
        }
    }

    #[test]
    fn clearing_a_run_removes_listed_files_and_keeps_others() {
        let d = tmp("clear");
        for f in [
            "summary.parquet",
            "extra.parquet",
            "notes.txt",
            "vehicles.parquet.tmp",
        ] {
            std::fs::write(d.join(f), "x").unwrap();
        }
        std::fs::write(
            d.join(RUN_MARKER),
            r#"{"outputs":[{"file":"extra.parquet"},{"file":"../escape"}]}"#,
        )
        .unwrap();
        let removed = clear_previous_run(&d).unwrap();
        assert_eq!(removed[0], RUN_MARKER);
        assert!(!d.join("extra.parquet").exists());
        assert!(!d.join("summary.parquet").exists());
        assert!(!d.join("vehicles.parquet.tmp").exists());
        assert!(d.join("notes.txt").exists());
    }
}
