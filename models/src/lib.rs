//! The learned models of movi, in Candle.
//!
//! The MOVI paper (Oda & Joe-Wong) leans on three networks, each in its own file with a
//! `Config`, a `new(config, vb)` and a `forward`, in the style of candle's examples:
//!
//! - [`eta::EtaMlp`] — a multi-layer perceptron predicting a trip's duration from the
//!   calendar (sin/cos of day of week and hour), both ends (lat/lon) and the distance. The
//!   paper reports an RMSE of 4.74 minutes on NYC May 2016.
//! - [`demand_cnn::DemandCnn`] — a fully convolutional network mapping the demand maps of
//!   the last two half-hours (plus constant calendar planes) to the expected requests per
//!   cell over the next half-hour (the paper: 16@5×5 → 32@3×3 → 1@1×1; RMSE 1.047 train,
//!   0.980 validation).
//! - [`qnet::QNetwork`] — the DQN's convolutional Q-network with a 15 × 15 map of action
//!   values (three hidden layers and one output layer).
//!
//! Around them: [`checkpoint`] saves weights as safetensors with a JSON sidecar (kind,
//! feature names, normalisation, grid shape, training-data checksum, version) and refuses
//! to load a checkpoint that does not match what the caller runs; [`init`] initialises
//! weights from a seed (candle's own initialisers draw from an unseeded generator);
//! [`rmsprop::RmsProp`] is the optimiser the paper's DQN trains with (candle-nn ships only
//! SGD and AdamW); [`fit`] holds the shared supervised training loop (seeded shuffles,
//! AdamW, per-epoch losses).
//!
//! This crate knows nothing of the simulator: it takes and returns plain numbers. The
//! systems crate turns trips, grids and vehicles into those numbers and plugs the models
//! in behind the engine's traits.

pub mod checkpoint;
pub mod demand_cnn;
pub mod dqn;
pub mod error;
pub mod eta;
pub mod fit;
pub mod init;
pub mod qnet;
pub mod qwindow;
pub mod rmsprop;

pub use error::{ModelError, Result};

/// The CPU device every model runs on (movi is a CPU tool; the code is device-generic).
pub fn device() -> candle_core::Device {
    candle_core::Device::Cpu
}
