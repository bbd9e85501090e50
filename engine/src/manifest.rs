//! The run manifest: what a result directory was made from.
//!
//! `manifest.json` records the resolved configuration, the seed, checksums of every input
//! and output, the program version and commit, and what was dropped on the way in. A
//! sweep treats a point as finished only when its manifest says `complete: true`.

use crate::config::SimConfig;
use crate::error::{EngineError, Result};
use crate::road::NetworkReport;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

/// A named input and its checksum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputChecksum {
    /// What it is (`synthetic.trips`, a file path, ...).
    pub name: String,
    /// SHA-256, hex.
    pub sha256: String,
}

/// An output file and its checksum.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutputFile {
    /// File name in the output directory.
    pub file: String,
    /// Rows written.
    pub rows: u64,
    /// Size of the file, bytes.
    pub bytes: u64,
    /// SHA-256 of the file, hex.
    pub sha256: String,
}

/// The manifest.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    /// Always `movi-run/1`.
    pub format: &'static str,
    /// movi's version.
    pub movi_version: String,
    /// Git commit of the build, if known.
    pub git_commit: Option<String>,
    /// Root seed.
    pub seed: u64,
    /// Policy name.
    pub policy: String,
    /// Scenario name.
    pub scenario: String,
    /// The resolved configuration.
    pub config: SimConfig,
    /// The same, as TOML (feed it back with `--config`).
    pub config_toml: String,
    /// Inputs and their checksums.
    pub inputs: Vec<InputChecksum>,
    /// The road network as built.
    pub network: NetworkReport,
    /// Requests replayed.
    pub requests: u64,
    /// Training trips behind the demand forecast.
    pub history_trips: u64,
    /// Trips dropped while building the scenario, by reason.
    pub dropped_trips: BTreeMap<String, u64>,
    /// Movement model: `road` or `straight`.
    pub movement: String,
    /// What the `pooled` demand resampler drew from, if it ran (distinct trips per bin).
    pub resampler_pool: Option<crate::resample::PoolReport>,
    /// Travel-time provider.
    pub travel_times: String,
    /// Demand model.
    pub demand_model: String,
    /// Output files.
    pub outputs: Vec<OutputFile>,
    /// Wall-clock seconds of the simulation (not part of any result).
    pub wall_seconds: f64,
    /// Whether the run finished and every output was written.
    pub complete: bool,
}

impl Manifest {
    /// Writes `dir/manifest.json` (through a temporary file and a rename).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join("manifest.json");
        let tmp = dir.join("manifest.json.tmp");
        let text = serde_json::to_string_pretty(self).expect("a manifest serialises");
        let written = std::fs::write(&tmp, text)
            .map_err(|source| EngineError::Io {
                path: tmp.clone(),
                source,
            })
            .and_then(|()| {
                std::fs::rename(&tmp, &path).map_err(|source| EngineError::Io { path, source })
            });
        if written.is_err() {
            // A half-written manifest.json.tmp would only keep a full disk full.
            let _ = std::fs::remove_file(&tmp);
        }
        written
    }
}

/// Why a run directory's outputs do not match its manifest, if they do not: the manifest
/// is missing, unreadable, not `complete`, lists no outputs, or a listed file is missing
/// or differs in size or (when `hash`) SHA-256 from what the manifest recorded.
pub fn verify_run_dir(dir: &Path, hash: bool) -> Option<String> {
    let path = dir.join("manifest.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Some("no readable manifest.json".into());
    };
    let Ok(m) = serde_json::from_str::<serde_json::Value>(&text) else {
        return Some("manifest.json is not valid JSON".into());
    };
    if m["complete"] != true {
        return Some("manifest.json does not say complete".into());
    }
    let Some(outputs) = m["outputs"].as_array().filter(|o| !o.is_empty()) else {
        return Some("manifest.json lists no outputs".into());
    };
    for o in outputs {
        let (Some(file), Some(sha)) = (o["file"].as_str(), o["sha256"].as_str()) else {
            return Some("manifest.json lists an output without file and sha256".into());
        };
        let p = dir.join(file);
        let Ok(meta) = std::fs::metadata(&p) else {
            return Some(format!("{file} is missing"));
        };
        // Manifests of movi before sizes were recorded carry only the SHA-256: a missing
        // size is no evidence against the file, its hash is then always checked.
        let bytes = o["bytes"].as_u64();
        if let Some(bytes) = bytes
            && meta.len() != bytes
        {
            return Some(format!(
                "{file} has {} bytes, the manifest says {bytes}",
                meta.len()
            ));
        }
        if (hash || bytes.is_none()) && file_sha256(&p).ok().as_deref() != Some(sha) {
            return Some(format!("{file} differs from its SHA-256 in the manifest"));
        }
    }
    None
}

/// SHA-256 of a file, hex.
pub fn file_sha256(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|source| EngineError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(|source| EngineError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: sweeps written before output sizes were recorded stay complete (their
    /// files are checked by SHA-256 instead); a damaged file still is not.
    #[test]
    fn a_manifest_without_sizes_is_verified_by_its_hashes() {
        let dir = std::env::temp_dir().join(format!("movi-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("summary.parquet"), b"rows").unwrap();
        let sha = file_sha256(&dir.join("summary.parquet")).unwrap();
        let manifest = serde_json::json!({
            "complete": true,
            "outputs": [{"file": "summary.parquet", "rows": 1, "sha256": sha}],
        });
        std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
        assert_eq!(verify_run_dir(&dir, false), None);
        std::fs::write(dir.join("summary.parquet"), b"rowz").unwrap();
        assert!(verify_run_dir(&dir, false).unwrap().contains("SHA-256"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
