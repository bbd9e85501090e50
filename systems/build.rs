//! Embeds the model weights shipped in `assets/models/` (when present) so that `movi run`
//! uses them from any directory. A missing file embeds nothing: `auto` then falls back to
//! the built-in non-learned model and says so in the manifest.

use std::path::Path;

fn main() {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models");
    println!("cargo:rerun-if-changed={}", assets.display());
    let mut code = String::new();
    for (name, stem) in [
        ("ETA", "eta-synthetic"),
        ("DEMAND", "demand-synthetic"),
        ("DQN", "dqn-synthetic"),
        ("DQN_NYC", "dqn-nyc"),
    ] {
        let weights = assets.join(format!("{stem}.safetensors"));
        let sidecar = assets.join(format!("{stem}.json"));
        println!("cargo:rerun-if-changed={}", weights.display());
        println!("cargo:rerun-if-changed={}", sidecar.display());
        if weights.exists() && sidecar.exists() {
            code += &format!(
                "/// Shipped `{stem}` weights and sidecar.\npub const {name}: Option<(&str, &[u8], &str)> = Some(({stem:?}, include_bytes!({w:?}), include_str!({s:?})));\n",
                w = weights.canonicalize().unwrap(),
                s = sidecar.canonicalize().unwrap()
            );
        } else {
            code += &format!(
                "/// Shipped `{stem}` weights: not present at build time.\npub const {name}: Option<(&str, &[u8], &str)> = None;\n"
            );
        }
    }
    let out = Path::new(&std::env::var("OUT_DIR").unwrap()).join("builtin_models.rs");
    std::fs::write(out, code).unwrap();
}
