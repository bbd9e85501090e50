//! Checkpoints: weights as safetensors, and a JSON sidecar saying what they are.
//!
//! `model.safetensors` holds the tensors by name; `model.json` beside it holds a
//! [`Sidecar`]: the format version, the model kind, the input features in order, the
//! model's configuration, the normalisation statistics, the grid shape (for maps), and a
//! record of the training (data checksum, rows, seed, losses). Loading checks all of it
//! against what the caller is about to run — a checkpoint of another kind, feature set,
//! grid or format is an error naming the field, never a silent mis-prediction.

use crate::{ModelError, Result};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The sidecar format this build reads and writes.
pub const FORMAT: &str = "movi-model/1";

/// Input and target normalisation: `x' = (x − mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisation {
    /// Mean of each input feature.
    pub input_mean: Vec<f32>,
    /// Standard deviation of each input feature.
    pub input_std: Vec<f32>,
    /// Mean of the target.
    pub target_mean: f32,
    /// Standard deviation of the target.
    pub target_std: f32,
}

impl Normalisation {
    /// No normalisation for `n` features.
    pub fn identity(n: usize) -> Self {
        Normalisation {
            input_mean: vec![0.0; n],
            input_std: vec![1.0; n],
            target_mean: 0.0,
            target_std: 1.0,
        }
    }
}

/// What a checkpoint is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// [`FORMAT`].
    pub format: String,
    /// `eta_mlp`, `demand_cnn` or `q_network`.
    pub kind: String,
    /// Input features, in order.
    pub features: Vec<String>,
    /// Rows × columns of the map the model reads, for map models.
    pub grid: Option<[usize; 2]>,
    /// The model's configuration (its `Config`, as JSON).
    pub config: serde_json::Value,
    /// Normalisation statistics.
    pub normalisation: Normalisation,
    /// How it was trained: data checksum, rows, seed, losses, baselines.
    pub training: serde_json::Value,
    /// The movi version that wrote it.
    pub movi_version: String,
}

impl Sidecar {
    /// Checks kind, format and features against what the caller runs.
    pub fn expect(&self, path: &Path, kind: &str, features: &[&str]) -> Result<()> {
        let fail = |problem: String| {
            Err(ModelError::Checkpoint {
                path: path.to_path_buf(),
                problem,
            })
        };
        if self.format != FORMAT {
            return fail(format!(
                "format is `{}`, this build reads `{FORMAT}`: retrain it",
                self.format
            ));
        }
        if self.kind != kind {
            return fail(format!("is a `{}` model, expected `{kind}`", self.kind));
        }
        if self.features != features {
            return fail(format!(
                "features are {:?}, this build feeds {:?}",
                self.features, features
            ));
        }
        let n = self.normalisation.input_mean.len();
        if self.normalisation.input_std.len() != n {
            return fail(format!(
                "normalisation has {n} means but {} standard deviations",
                self.normalisation.input_std.len()
            ));
        }
        Ok(())
    }

    /// Checks the grid shape against the run's.
    pub fn expect_grid(&self, path: &Path, rows: usize, cols: usize) -> Result<()> {
        match self.grid {
            Some([r, c]) if r == rows && c == cols => Ok(()),
            other => Err(ModelError::Checkpoint {
                path: path.to_path_buf(),
                problem: format!(
                    "trained on a grid of {}, this run's grid is {rows} × {cols}",
                    other.map_or("no shape".to_string(), |[r, c]| format!("{r} × {c}"))
                ),
            }),
        }
    }
}

/// The sidecar path of a weights file: the same name with `.json`.
pub fn sidecar_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ModelError + '_ {
    move |source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `varmap` to `path` (safetensors) and `sidecar` beside it, each under a temporary
/// name first, so an interrupted save leaves no half-written checkpoint.
pub fn save(varmap: &VarMap, sidecar: &Sidecar, path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let tensors: BTreeMap<String, Tensor> = varmap
        .data()
        .lock()
        .expect("varmap lock poisoned")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let tmp = path.with_extension("safetensors.tmp");
    candle_core::safetensors::save(&tensors.into_iter().collect::<HashMap<_, _>>(), &tmp)?;
    std::fs::rename(&tmp, path).map_err(io(path))?;
    let side = sidecar_path(path);
    let tmp = side.with_extension("json.tmp");
    let json = serde_json::to_string_pretty(sidecar).expect("sidecar serialises");
    std::fs::write(&tmp, json + "\n").map_err(io(&tmp))?;
    std::fs::rename(&tmp, &side).map_err(io(&side))?;
    Ok(())
}

/// Weights and sidecar as read.
#[derive(Debug)]
pub struct Loaded {
    /// Where they came from (a path, or a label for built-in weights).
    pub source: PathBuf,
    /// The sidecar.
    pub sidecar: Sidecar,
    /// The tensors by name.
    pub tensors: HashMap<String, Tensor>,
}

/// Reads a checkpoint from disk.
pub fn load_file(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let side = sidecar_path(path);
    let json = std::fs::read_to_string(&side).map_err(io(&side))?;
    load_bytes(&bytes, &json, path)
}

/// Reads a checkpoint from memory (built-in weights); `source` names it in errors.
pub fn load_bytes(weights: &[u8], sidecar_json: &str, source: &Path) -> Result<Loaded> {
    let sidecar: Sidecar =
        serde_json::from_str(sidecar_json).map_err(|e| ModelError::Checkpoint {
            path: sidecar_path(source),
            problem: format!("unreadable sidecar: {e}"),
        })?;
    let tensors = candle_core::safetensors::load_buffer(weights, &Device::Cpu).map_err(|e| {
        ModelError::Checkpoint {
            path: source.to_path_buf(),
            problem: format!("unreadable safetensors: {e}"),
        }
    })?;
    Ok(Loaded {
        source: source.to_path_buf(),
        sidecar,
        tensors,
    })
}

impl Loaded {
    /// The model configuration recorded in the sidecar, after checking kind and features.
    pub fn config<C: serde::de::DeserializeOwned>(
        &self,
        kind: &str,
        features: &[&str],
    ) -> Result<C> {
        self.sidecar.expect(&self.source, kind, features)?;
        serde_json::from_value(self.sidecar.config.clone()).map_err(|e| ModelError::Checkpoint {
            path: self.source.clone(),
            problem: format!("config: {e}"),
        })
    }

    /// Copies the tensors into a model's freshly built variables: every variable must be
    /// present with its shape, and no tensor may be left over.
    pub fn install(&self, varmap: &VarMap) -> Result<()> {
        let fail = |problem: String| ModelError::Checkpoint {
            path: self.source.clone(),
            problem,
        };
        let data = varmap.data().lock().expect("varmap lock poisoned");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for name in &names {
            let var = &data[*name];
            let t = self
                .tensors
                .get(*name)
                .ok_or_else(|| fail(format!("tensor `{name}` is missing")))?;
            if t.dims() != var.dims() {
                return Err(fail(format!(
                    "tensor `{name}` has shape {:?}, the model expects {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(&t.to_dtype(var.dtype())?)?;
        }
        if let Some(extra) = self.tensors.keys().filter(|k| !data.contains_key(*k)).min() {
            return Err(fail(format!(
                "tensor `{extra}` is not part of the model (another architecture?)"
            )));
        }
        Ok(())
    }
}

/// SHA-256 of a sequence of f32 values (the training-data checksum of a sidecar).
pub fn checksum_f32<'a>(chunks: impl IntoIterator<Item = &'a [f32]>) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for c in chunks {
        for v in c {
            h.update(v.to_le_bytes());
        }
    }
    format!("{:x}", h.finalize())
}
