//! # movi-engine: the world of a fleet-dispatch simulation
//!
//! movi replays taxi requests against a fleet driving a road network, and asks a dispatch
//! policy where idle vehicles should go — the setting of Oda & Joe-Wong, "MOVI: A
//! Model-Free Approach to Dynamic Fleet Management". This crate is the world and its data;
//! the `movi-systems` crate holds the stages that change it and the policies that steer it.
//!
//! ## What lives here
//! - **Time** ([`clock`]): a fixed-step [`clock::SimClock`] in whole seconds since the
//!   run's start, with calendar features for the models.
//! - **Randomness** ([`rng`]): one root seed, forked into named streams, so that a run is
//!   a pure function of its configuration and seed.
//! - **Space** ([`geo`], [`grid`], [`spatial`]): a local metric projection; the paper's
//!   150 m service grid and its dispatch regions; a bucket index for nearest-vehicle
//!   queries.
//! - **Movement** ([`movement`], [`road`], [`travel_time`]): road or straight-line legs; a
//!   petgraph network with bucket-grid snapping and A*
//!   routes, and the [`travel_time::TravelTimeProvider`] trait that a learned ETA model
//!   implements.
//! - **Demand** ([`trips`], [`synthetic`], [`scenario`], [`demand`]): trip records, the
//!   built-in synthetic city, a scenario bundle, and the [`demand::DemandModel`] trait with
//!   its historical-average implementation.
//! - **Entities and messages** ([`components`], [`events`]): vehicles and grid cells as
//!   bevy_ecs components (a request is a trip, then a vehicle's job); what happened, as
//!   messages from which the Record stage computes every metric (mechanics never do; Match
//!   and InferDemand follow the state changes only to keep their index and map current).
//! - **The policy seam** ([`policy`]): [`policy::DispatchPolicy`], the one trait every
//!   policy implements. The engine never names a policy.
//! - **Configuration and results** ([`config`], [`output`], [`manifest`]): the TOML
//!   configuration, the Parquet schemas, and the manifest every run writes.
//! - **The stage order** ([`stage`]): the [`stage::Stage`] set chained once per tick.
//! - **Safety of files and sizes** ([`outdir`], [`budget`]): run and scenario directories
//!   that never overwrite each other nor keep stale results; memory estimates that refuse
//!   absurd sizes before anything is allocated.
//!
//! ## Determinism
//! Everything here is deterministic given the configuration: no unseeded randomness, no
//! iteration over hash maps where order matters, ties broken by id.

pub mod budget;
pub mod clock;
pub mod components;
pub mod config;
pub mod demand;
pub mod error;
pub mod events;
pub mod geo;
pub mod grid;
pub mod ingest;
pub mod manifest;
pub mod movement;
pub mod outdir;
pub mod output;
pub mod policy;
pub mod prepared;
pub mod resample;
pub mod rng;
pub mod road;
pub mod scenario;
pub mod snapshot;
pub mod spatial;
pub mod stage;
pub mod synthetic;
pub mod tables;
pub mod travel_time;
pub mod trips;

pub use error::{EngineError, Result};
