//! The snapshot file: a header that says what it belongs to, and the state it holds.
//!
//! A snapshot is the whole state of a simulation at a tick boundary (the systems crate
//! decides what goes into the body; this module only frames it). The file is
//!
//! ```text
//! b"MOVISNAP"  u32 LE format  u32 LE header length  header (JSON)  body (bincode)
//! ```
//!
//! The JSON header is readable with `head -c 4096`: movi's version, the SHA-256 of the
//! run's resolved configuration and of its scenario's inputs, the tick and the length and
//! SHA-256 of the body. A snapshot is only restored into the run it came from: another
//! version, configuration or scenario is refused, naming what differs
//! ([`SnapshotHeader::check_matches`]), and so is a file whose body is shorter than its
//! header says or whose checksum does not match (a truncated copy, a foreign file).
//! Files are written atomically ([`write_atomic`]): a temporary file beside the target,
//! fsync, rename, fsync of the directory, so a kill at any instant leaves either the old
//! snapshot or the new one.

use crate::error::{EngineError, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The directory in a run directory that holds its snapshot and spooled tables.
pub const SNAPSHOT_DIR: &str = ".movi-snapshot";
/// The snapshot's file name in [`SNAPSHOT_DIR`].
pub const SNAPSHOT_FILE: &str = "snapshot.bin";

/// The file's first eight bytes.
pub const MAGIC: &[u8; 8] = b"MOVISNAP";
/// The framing and body layout version; bumped whenever either changes.
pub const FORMAT: u32 = 2;

/// What a snapshot belongs to, and what its body should be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotHeader {
    /// movi's version that wrote it.
    pub movi_version: String,
    /// SHA-256 of the resolved configuration's TOML.
    pub config_sha256: String,
    /// The resolved configuration's TOML (to name a differing field on refusal).
    pub config_toml: String,
    /// Scenario name.
    pub scenario: String,
    /// SHA-256 over the scenario's name and input checksums.
    pub scenario_sha256: String,
    /// The policy's name.
    pub policy: String,
    /// Ticks completed.
    pub tick: u64,
    /// Simulation second of the next tick's start.
    pub now_s: i64,
    /// Length of the body, bytes.
    pub body_bytes: u64,
    /// SHA-256 of the body, hex.
    pub body_sha256: String,
}

/// A snapshot in memory: its header and its encoded body.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// The header.
    pub header: SnapshotHeader,
    /// The body (the systems crate's encoding of the state).
    pub body: Vec<u8>,
}

fn refuse(path: &Path, message: impl Into<String>) -> EngineError {
    EngineError::Snapshot {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

impl Snapshot {
    /// Frames `body` under `header`, filling in the body's length and checksum.
    pub fn new(mut header: SnapshotHeader, body: Vec<u8>) -> Self {
        header.body_bytes = body.len() as u64;
        header.body_sha256 = sha256_hex(&body);
        Snapshot { header, body }
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).expect("a header always serialises");
        let mut out = Vec::with_capacity(16 + header.len() + self.body.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&self.body);
        out
    }

    /// Parses a file's bytes (`path` names it in errors): a foreign, truncated or
    /// corrupted file is an error saying which.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(refuse(
                path,
                "not a movi snapshot (it does not start with MOVISNAP)",
            ));
        }
        let format = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if format != FORMAT {
            return Err(refuse(
                path,
                format!("snapshot format {format}, this movi reads format {FORMAT}"),
            ));
        }
        let len = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
        let Some(header_bytes) = bytes.get(16..16 + len) else {
            return Err(refuse(path, "truncated: the file ends inside its header"));
        };
        let header: SnapshotHeader = serde_json::from_slice(header_bytes)
            .map_err(|e| refuse(path, format!("unreadable header: {e}")))?;
        let body = &bytes[16 + len..];
        if (body.len() as u64) < header.body_bytes {
            return Err(refuse(
                path,
                format!(
                    "truncated: the body has {} of its {} bytes",
                    body.len(),
                    header.body_bytes
                ),
            ));
        }
        if body.len() as u64 != header.body_bytes || sha256_hex(body) != header.body_sha256 {
            return Err(refuse(
                path,
                "corrupted: the body does not match its checksum",
            ));
        }
        Ok(Snapshot {
            header,
            body: body.to_vec(),
        })
    }

    /// Reads and checks a snapshot file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| EngineError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Writes the snapshot to `path` atomically (see [`write_atomic`]).
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes())
    }
}

impl SnapshotHeader {
    /// Refuses to restore a snapshot with this header into a run described by `here`
    /// (whose body fields are ignored), naming the first thing that differs.
    pub fn check_matches(&self, here: &SnapshotHeader, path: &Path) -> Result<()> {
        if self.movi_version != here.movi_version {
            return Err(refuse(
                path,
                format!(
                    "written by movi {}, this is movi {}: a snapshot resumes only in the \
                     version that wrote it",
                    self.movi_version, here.movi_version
                ),
            ));
        }
        if self.config_sha256 != here.config_sha256 {
            let diff = config_differences(&self.config_toml, &here.config_toml);
            let what = if diff.is_empty() {
                "the configuration differs".to_string()
            } else {
                format!("the configuration differs: {}", diff.join("; "))
            };
            return Err(refuse(
                path,
                format!("{what} (resume with the configuration the run started with)"),
            ));
        }
        if self.scenario_sha256 != here.scenario_sha256 {
            return Err(refuse(
                path,
                format!(
                    "taken on scenario `{}` ({}), this run's is `{}` ({}): the scenario's \
                     inputs differ",
                    self.scenario,
                    &self.scenario_sha256[..12.min(self.scenario_sha256.len())],
                    here.scenario,
                    &here.scenario_sha256[..12.min(here.scenario_sha256.len())],
                ),
            ));
        }
        if self.policy != here.policy {
            return Err(refuse(
                path,
                format!(
                    "taken with policy `{}`, this run's is `{}`",
                    self.policy, here.policy
                ),
            ));
        }
        Ok(())
    }
}

/// The fields two configurations (TOML) disagree on, as `key is A in the snapshot, B here`
/// (at most five, then a count).
pub fn config_differences(snapshot: &str, here: &str) -> Vec<String> {
    let show = |v: Option<String>| v.unwrap_or_else(|| "(unset)".to_string());
    let diffs: Vec<String> = crate::config::field_changes(snapshot, here)
        .into_iter()
        .map(|(k, a, b)| format!("{k} is {} in the snapshot, {} here", show(a), show(b)))
        .collect();
    if diffs.len() > 5 {
        let mut d = diffs[..5].to_vec();
        d.push(format!("and {} more", diffs.len() - 5));
        d
    } else {
        diffs
    }
}

/// Writes `bytes` to `path` so that a crash leaves the old file or the new one, never a
/// mix: a temporary file beside it, fsync, rename over, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |p: &Path, source| EngineError::Io {
        path: p.to_path_buf(),
        source,
    };
    let tmp: PathBuf = {
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".tmp");
        path.with_file_name(name)
    };
    let written = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(|e| io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| io(&tmp, e))?;
        f.sync_all().map_err(|e| io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| io(path, e))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// fsync of a directory, so a rename or a new file in it survives a power cut.
pub fn sync_dir(dir: &Path) -> Result<()> {
    let d = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    std::fs::File::open(d)
        .and_then(|f| f.sync_all())
        .map_err(|source| EngineError::Io {
            path: d.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> SnapshotHeader {
        SnapshotHeader {
            movi_version: "0.1.0".into(),
            config_sha256: "a".into(),
            config_toml: "seed = 1\n[fleet]\nsize = 40\n".into(),
            scenario: "synthetic".into(),
            scenario_sha256: "s".repeat(64),
            policy: "none".into(),
            tick: 3,
            now_s: 180,
            body_bytes: 0,
            body_sha256: String::new(),
        }
    }

    #[test]
    fn a_snapshot_round_trips_and_refuses_truncation_and_foreign_bytes() {
        let s = Snapshot::new(header(), vec![1, 2, 3, 4, 5]);
        let bytes = s.to_bytes();
        let p = Path::new("x.snap");
        assert_eq!(Snapshot::from_bytes(&bytes, p).unwrap(), s);
        let cut = Snapshot::from_bytes(&bytes[..bytes.len() - 2], p).unwrap_err();
        assert!(cut.to_string().contains("truncated"), "{cut}");
        let inside = Snapshot::from_bytes(&bytes[..20], p).unwrap_err();
        assert!(inside.to_string().contains("truncated"), "{inside}");
        let foreign = Snapshot::from_bytes(b"PAR1 not a snapshot at all", p).unwrap_err();
        assert!(
            foreign.to_string().contains("not a movi snapshot"),
            "{foreign}"
        );
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        let bad = Snapshot::from_bytes(&flipped, p).unwrap_err();
        assert!(bad.to_string().contains("corrupted"), "{bad}");
    }

    #[test]
    fn a_mismatch_names_the_differing_field() {
        let a = header();
        let mut b = header();
        b.config_sha256 = "b".into();
        b.config_toml = "seed = 1\n[fleet]\nsize = 50\n".into();
        let e = a.check_matches(&b, Path::new("x")).unwrap_err().to_string();
        assert!(
            e.contains("fleet.size is 40 in the snapshot, 50 here"),
            "{e}"
        );
        let mut v = header();
        v.movi_version = "0.2.0".into();
        let e = a.check_matches(&v, Path::new("x")).unwrap_err().to_string();
        assert!(e.contains("movi 0.1.0") && e.contains("movi 0.2.0"), "{e}");
        assert!(a.check_matches(&header(), Path::new("x")).is_ok());
    }
}
