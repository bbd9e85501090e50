//! `movi compare DIR`: the paper's comparison table from a sweep directory.
//!
//! Every `summary.parquet` under DIR is grouped by its hive path without the `seed=`
//! part (policy and swept values); each metric is shown as mean ± the 95 % confidence
//! half-width over seeds (Student's t), with the relative change of the means against
//! `none` and against `rhc` in the same setting (the group with the same path apart from
//! `policy=`).
//!
//! With `--average-over AXIS` (e.g. `day`, the paper's per-day simulations of a week) the
//! AXIS part leaves the group too: each seed's runs are first averaged over that axis, and
//! the interval is over those per-seed means. A group whose seeds cover different numbers
//! of AXIS values is flagged, never silently averaged.
//!
//! Only complete points count (manifest complete, every listed file there at its recorded
//! size and SHA-256). A sweep with incomplete points, groups whose seeds cover different
//! numbers of runs, or points that ran with configurations differing in more than the seed
//! from their siblings is refused, the error naming each point and the differing fields: a
//! table over such groups is not the comparison it claims to be. `--allow-mixed` prints it
//! anyway, those groups marked `!` and explained below the table.

use anyhow::{Context, Result, bail};
use arrow_array::Array;
use arrow_array::cast::AsArray;
use arrow_array::types::Float64Type;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Metrics compared, as (column, label, scale to display units).
const METRICS: [(&str, &str, f64); 5] = [
    ("reject_rate", "reject %", 100.0),
    ("mean_wait_s", "wait min", 1.0 / 60.0),
    ("idle_cruising_s_per_accepted", "cruise min", 1.0 / 60.0),
    ("utilisation_mean", "util %", 100.0),
    ("utilisation_min", "util min %", 100.0),
];

/// Point directories below `dir`: those holding a `summary.parquet` or a
/// `manifest.json`, or named `seed=*` (a point that never got as far as either).
fn point_dirs(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut is_point = dir
        .file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with("seed="));
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e?.path();
        if p.is_dir() {
            point_dirs(&p, out)?;
        } else if p
            .file_name()
            .is_some_and(|n| n == "summary.parquet" || n == "manifest.json")
        {
            is_point = true;
        }
    }
    if is_point {
        out.push(dir.to_path_buf());
    }
    Ok(())
}

/// Every dotted key at which two JSON values differ, with both values (at most `max`).
fn differences(
    a: &serde_json::Value,
    b: &serde_json::Value,
    at: &str,
    out: &mut Vec<String>,
    max: usize,
) {
    use serde_json::Value;
    if out.len() >= max {
        return;
    }
    let show = |v: Option<&Value>| {
        let t = v.map_or("(absent)".to_string(), Value::to_string);
        if t.chars().count() > 40 {
            format!("{}...", t.chars().take(37).collect::<String>())
        } else {
            t
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let sub = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => differences(p, q, &sub, out, max),
                    (p, q) if out.len() < max => {
                        out.push(format!("{sub} = {} vs {}", show(p), show(q)))
                    }
                    _ => {}
                }
            }
        }
        _ if a != b => out.push(format!("{at} = {} vs {}", show(Some(a)), show(Some(b)))),
        _ => {}
    }
}

/// Two-sided 95 % Student t quantile for `dof` degrees of freedom.
fn t95(dof: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    if dof == 0 {
        f64::NAN
    } else {
        T.get(dof - 1).copied().unwrap_or(1.96)
    }
}

/// Mean and 95 % half-width.
pub fn mean_ci(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, f64::NAN);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, t95(v.len() - 1) * (var / n).sqrt())
}

/// Builds the comparison table as text, averaging each seed over the `average_over` axes.
/// Only complete points count. A point whose manifest is missing, not complete, or whose
/// listed files are missing or changed; a group whose seeds cover different numbers of
/// runs; points (at the same values of the averaged axes) run with configurations that
/// differ in more than the seed: each is an error naming the points (and the fields that
/// differ), unless `allow_mixed`, which leaves incomplete points out, marks those groups
/// `!` and explains them in a warning below the table.
pub fn compare(dir: &Path, average_over: &[String], allow_mixed: bool) -> Result<String> {
    let mut dirs = Vec::new();
    point_dirs(dir, &mut dirs)?;
    if dirs.is_empty() {
        bail!(
            "{}: no summary.parquet below it (run `movi sweep --out {}` first)",
            dir.display(),
            dir.display()
        );
    }
    dirs.sort();
    // group -> problems; (path without seed) -> (config without seed, first point having it)
    let mut problems: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut configs: BTreeMap<String, (String, Vec<(serde_json::Value, String)>)> = BTreeMap::new();
    // group (path without seed and averaged axes) -> seed -> metric -> values
    let mut per_seed: BTreeMap<String, BTreeMap<String, BTreeMap<&str, Vec<f64>>>> =
        BTreeMap::new();
    let averaged = |c: &str| {
        average_over
            .iter()
            .any(|a| c.starts_with(&format!("{}=", a.replace('.', "_"))))
    };
    for d in &dirs {
        let f = d.join("summary.parquet");
        let rel = d.strip_prefix(dir).unwrap_or(Path::new(""));
        let parts: Vec<String> = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy().to_string())
            .collect();
        let seed = parts
            .iter()
            .find(|c| c.starts_with("seed="))
            .cloned()
            .unwrap_or_default();
        let point = if rel.as_os_str().is_empty() {
            "(run)".to_string()
        } else {
            rel.display().to_string()
        };
        let setting: Vec<String> = parts
            .iter()
            .filter(|c| !c.starts_with("seed="))
            .cloned()
            .collect();
        let key: Vec<String> = parts
            .into_iter()
            .filter(|c| !c.starts_with("seed=") && !averaged(c))
            .collect();
        let key = if key.is_empty() {
            "(run)".to_string()
        } else {
            key.join("/")
        };
        per_seed.entry(key.clone()).or_default();
        if let Some(why) = movi_engine::manifest::verify_run_dir(d, false) {
            problems
                .entry(key)
                .or_default()
                .push(format!("{point} incomplete ({why}): left out"));
            continue;
        }
        if let Ok(text) = std::fs::read_to_string(d.join("manifest.json"))
            && let Ok(mut m) = serde_json::from_str::<serde_json::Value>(&text)
        {
            let mut config = m
                .get_mut("config")
                .map(serde_json::Value::take)
                .unwrap_or_default();
            if let Some(o) = config.as_object_mut() {
                o.remove("seed");
            }
            let seen = &mut configs
                .entry(setting.join("/"))
                .or_insert_with(|| (key.clone(), Vec::new()))
                .1;
            if !seen.iter().any(|(c, _)| *c == config) {
                seen.push((config, point.clone()));
            }
        }
        for b in movi_engine::output::read_batches(&f)? {
            for (col, _, _) in METRICS {
                let a = b
                    .column_by_name(col)
                    .with_context(|| format!("{}: no column {col}", f.display()))?;
                let a = a.as_primitive::<Float64Type>();
                for i in 0..a.len() {
                    if !a.is_null(i) {
                        per_seed
                            .entry(key.clone())
                            .or_default()
                            .entry(seed.clone())
                            .or_default()
                            .entry(col)
                            .or_default()
                            .push(a.value(i));
                    }
                }
            }
        }
    }
    for (key, seen) in configs.values() {
        if let Some(((first, p0), rest)) = seen.split_first() {
            for (other, p) in rest {
                let mut diff = Vec::new();
                differences(first, other, "config", &mut diff, 8);
                problems.entry(key.clone()).or_default().push(format!(
                    "{p0} and {p} were run with different configurations ({})",
                    diff.join(", ")
                ));
            }
        }
    }
    // Per seed, the mean over the averaged axes (one value per seed without them).
    let mut groups: BTreeMap<String, BTreeMap<&str, Vec<f64>>> = BTreeMap::new();
    let mut uneven = Vec::new();
    for (key, seeds) in &per_seed {
        groups.entry(key.clone()).or_default();
        let counts: std::collections::BTreeSet<usize> = seeds
            .values()
            .map(|m| m.get("reject_rate").map_or(0, Vec::len))
            .collect();
        if counts.len() > 1 {
            let per: Vec<String> = seeds
                .iter()
                .map(|(seed, m)| {
                    let n = m.get("reject_rate").map_or(0, Vec::len);
                    format!("{seed}: {n} run{}", if n == 1 { "" } else { "s" })
                })
                .collect();
            uneven.push((key.clone(), per.join(", ")));
        }
        for m in seeds.values() {
            for (col, v) in m {
                if average_over.is_empty() {
                    groups
                        .entry(key.clone())
                        .or_default()
                        .entry(col)
                        .or_default()
                        .extend(v);
                } else if !v.is_empty() {
                    let mean = v.iter().sum::<f64>() / v.len() as f64;
                    groups
                        .entry(key.clone())
                        .or_default()
                        .entry(col)
                        .or_default()
                        .push(mean);
                }
            }
        }
    }
    if !allow_mixed && (!problems.is_empty() || !uneven.is_empty()) {
        let mut msg = format!(
            "{}: {} group(s) cannot be compared as they stand:\n",
            dir.display(),
            problems.len()
                + uneven
                    .iter()
                    .filter(|u| !problems.contains_key(u.0.as_str()))
                    .count()
        );
        for (key, list) in &problems {
            for p in list {
                msg.push_str(&format!("  {key}: {p}\n"));
            }
        }
        for (key, counts) in &uneven {
            msg.push_str(&format!(
                "  {key}: seeds cover different numbers of runs ({counts})\n"
            ));
        }
        bail!(
            "{msg}Re-run `movi sweep` with the same --out to redo incomplete points (or run \
             the odd points again with their siblings' configuration); or pass --allow-mixed \
             to print the table anyway, these groups marked !"
        );
    }
    let baseline = |key: &str, policy: &str| -> Option<String> {
        let parts: Vec<String> = key
            .split('/')
            .map(|p| {
                if p.starts_with("policy=") {
                    format!("policy={policy}")
                } else {
                    p.to_string()
                }
            })
            .collect();
        let k = parts.join("/");
        (k != key && groups.contains_key(&k)).then_some(k)
    };
    let mut out = String::new();
    if !average_over.is_empty() {
        out.push_str(&format!(
            "each seed averaged over {}; n = seeds, ± = 95 % confidence half-width over seeds\n",
            average_over.join(", ")
        ));
    }
    for (key, counts) in &uneven {
        out.push_str(&format!(
            "WARNING: group {key} ({counts}): seeds cover different numbers of runs \
             (incomplete sweep?)\n"
        ));
    }
    let width = groups.keys().map(|k| k.len() + 1).max().unwrap_or(5).max(5);
    out.push_str(&format!("{:<width$} {:>3}", "group", "n"));
    for (_, label, _) in METRICS {
        out.push_str(&format!(" {label:>17}"));
    }
    out.push_str(&format!(
        " {:>14} {:>14}\n",
        "reject vs none", "reject vs rhc"
    ));
    for (key, m) in &groups {
        let n = m.get("reject_rate").map_or(0, |v| v.len());
        let shown = if problems.contains_key(key) {
            format!("!{key}")
        } else {
            key.clone()
        };
        out.push_str(&format!("{shown:<width$} {n:>3}"));
        for (col, _, scale) in METRICS {
            match m.get(col) {
                Some(v) if !v.is_empty() => {
                    let (mean, ci) = mean_ci(v);
                    if ci.is_nan() {
                        out.push_str(&format!(" {:>17.2}", mean * scale));
                    } else {
                        out.push_str(&format!(" {:>9.2} ± {:<5.2}", mean * scale, ci * scale));
                    }
                }
                _ => out.push_str(&format!(" {:>17}", "-")),
            }
        }
        for base in ["none", "rhc"] {
            let rel = baseline(key, base)
                .and_then(|b| {
                    let a = mean_ci(m.get("reject_rate")?).0;
                    let z = mean_ci(groups[&b].get("reject_rate")?).0;
                    (z > 0.0).then(|| (a / z - 1.0) * 100.0)
                })
                .map_or("-".to_string(), |r| format!("{r:+.1} %"));
            out.push_str(&format!(" {rel:>14}"));
        }
        out.push('\n');
    }
    if !problems.is_empty() {
        out.push_str(&format!(
            "\nWARNING: {} group(s) marked ! are incomplete or mix configurations; their \
             numbers are not comparable as they stand:\n",
            problems.len()
        ));
        for (key, list) in &problems {
            for p in list {
                out.push_str(&format!("  {key}: {p}\n"));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confidence_interval_of_a_known_sample() {
        let (m, ci) = mean_ci(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!((m - 3.0).abs() < 1e-12);
        // s = 1.5811, t(4) = 2.776: 2.776 * 1.5811 / sqrt(5) = 1.963
        assert!((ci - 1.963).abs() < 1e-3, "{ci}");
    }
}
