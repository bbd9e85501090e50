//! `movi train`: fit the ETA perceptron, the demand CNN or the DQN, write the checkpoint
//! (safetensors + JSON sidecar), its loss curve as Parquet, and a report of the model's
//! RMSE next to an honest baseline.

use anyhow::{Context, Result, bail};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use movi_engine::config::SimConfig;
use movi_engine::ingest::clean::CleaningReport;
use movi_engine::ingest::tlc::{TripFilter, read_trips};
use movi_engine::scenario::Scenario;
use movi_models::eta::{EtaSample, EtaTraining};
use movi_models::fit::EpochLoss;
use movi_systems::learned::{self, ScenarioStamp};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Days of synthetic history `movi train eta|demand` draws unless told otherwise.
const TRAINING_HISTORY_DAYS: u32 = 28;

/// Where training data comes from, shared by `train eta` and `train demand`.
#[derive(clap::Args, Debug)]
pub struct DataArgs {
    /// TLC trip files (CSV or Parquet) to train on, cleaned with --rules (ETA only).
    #[arg(long, num_args = 1.., conflicts_with = "scenario")]
    trips: Vec<PathBuf>,
    /// A prepared scenario directory: train on its training trips (default: the synthetic
    /// city, with --history-days of generated history).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Days of synthetic history to train on (synthetic city only; default 28).
    #[arg(long, value_name = "DAYS")]
    history_days: Option<u32>,
    /// TOML configuration (the synthetic city's parameters, seed).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Override any config field: `--set section.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Cleaning rules for --trips as TOML (default: the README's).
    #[arg(long)]
    rules: Option<PathBuf>,
}

/// Options common to every trainer.
#[derive(clap::Args, Debug)]
pub struct FitArgs {
    /// Passes over the training data.
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the initial weights, the split and the batches.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Checkpoint to write (`FILE.safetensors`; `FILE.json` and `FILE.curve.parquet`
    /// are written beside it).
    #[arg(long, short)]
    out: PathBuf,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// `movi train eta`.
#[derive(clap::Args, Debug)]
pub struct EtaArgs {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    fit: FitArgs,
    /// TLC trip files to evaluate the trained model and its baseline on (e.g. another
    /// month), reported beside the validation split.
    #[arg(long, num_args = 1..)]
    evaluate: Vec<PathBuf>,
}

/// `movi train demand`.
#[derive(clap::Args, Debug)]
pub struct DemandArgs {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    fit: FitArgs,
}

fn config_of(data: &DataArgs) -> Result<SimConfig> {
    let mut config = match &data.config {
        Some(p) => SimConfig::from_file(p)?,
        None => SimConfig::default(),
    };
    crate::overrides::flags_against_overrides(
        &[(
            "--history-days",
            data.history_days.is_some(),
            "demand.history_days",
        )],
        &data.overrides,
    )?;
    config.demand.history_days = data.history_days.unwrap_or(TRAINING_HISTORY_DAYS);
    for o in &data.overrides {
        config.set_override(o)?;
    }
    config.validate()?;
    Ok(config)
}

fn scenario_of(data: &DataArgs, config: &SimConfig) -> Result<Scenario> {
    match &data.scenario {
        Some(dir) => movi_engine::prepared::load(dir, config)
            .with_context(|| format!("loading scenario {}", dir.display())),
        None => Scenario::synthetic(config).context("building the synthetic city"),
    }
}

fn read_tlc(
    files: &[PathBuf],
    rules: &Option<PathBuf>,
) -> Result<(Vec<EtaSample>, CleaningReport)> {
    let rules = crate::read_rules(rules)?;
    let filter = TripFilter::rules_only(&rules);
    let mut report = CleaningReport::default();
    let mut all = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let trips = read_trips(f, i as u64, &filter, &mut report)
            .with_context(|| format!("reading {}", f.display()))?;
        all.extend(learned::eta::samples_from_clean(&trips));
    }
    Ok((all, report))
}

fn print_cleaning(label: &str, r: &CleaningReport) {
    eprintln!(
        "{label}: {} rows read, {} kept, {} dropped",
        r.rows_read,
        r.rows_kept,
        r.dropped_total()
    );
    for (reason, n) in &r.dropped {
        eprintln!("  dropped {reason}: {n}");
    }
    for b in &r.bad_rows {
        eprintln!("  malformed {}:{}: {}", b.file, b.line, b.problem);
    }
}

fn bar(total: u64, quiet: bool, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} {{msg}} (eta {{eta}})"
        ))
        .expect("the progress template is valid")
        .progress_chars("=> "),
    );
    bar
}

/// `FILE.curve.parquet` beside a checkpoint.
pub fn curve_path(out: &Path) -> PathBuf {
    out.with_extension("curve.parquet")
}

fn write_curve(out: &Path, curve: &[EpochLoss]) -> Result<PathBuf> {
    let path = curve_path(out);
    let cols: Vec<(&str, ArrayRef)> = vec![
        (
            "epoch",
            Arc::new(Int64Array::from_iter_values(
                curve.iter().map(|e| e.epoch as i64),
            )),
        ),
        (
            "train_loss",
            Arc::new(Float64Array::from_iter_values(
                curve.iter().map(|e| e.train_loss),
            )),
        ),
        (
            "validation_loss",
            Arc::new(Float64Array::from_iter_values(
                curve.iter().map(|e| e.validation_loss),
            )),
        ),
    ];
    let batch = RecordBatch::try_from_iter(cols).expect("columns of equal length");
    movi_engine::output::write_batch(&path, &batch)?;
    Ok(path)
}

fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// Trains the ETA perceptron.
pub fn eta(args: EtaArgs) -> Result<()> {
    let mut training = EtaTraining::default();
    training.fit.seed = args.fit.seed;
    if let Some(e) = args.fit.epochs {
        training.fit.epochs = e;
    }
    let (samples, stamp) = if !args.data.trips.is_empty() {
        let (samples, report) = read_tlc(&args.data.trips, &args.data.rules)?;
        print_cleaning("training trips", &report);
        (samples, None)
    } else {
        let config = config_of(&args.data)?;
        let scenario = scenario_of(&args.data, &config)?;
        let start = config.start_time()?;
        let samples = learned::eta::samples(&scenario.history, start, &scenario.projection);
        (samples, Some(ScenarioStamp::of(&scenario)))
    };
    if samples.is_empty() {
        bail!("no training trips left after cleaning");
    }
    eprintln!("training the ETA perceptron on {} trips", samples.len());
    let pb = bar(training.fit.epochs as u64, args.fit.quiet, "epochs");
    let (mut model, report) = movi_models::eta::train(&samples, &training, version(), &mut |e| {
        pb.inc(1);
        pb.set_message(format!("val loss {:.4}", e.validation_loss));
    })?;
    pb.finish_and_clear();
    let mut extra = serde_json::Map::new();
    if let Some(stamp) = &stamp {
        extra.insert("scenario".into(), serde_json::to_value(stamp)?);
    }
    if !args.evaluate.is_empty() {
        let (eval, rep) = read_tlc(&args.evaluate, &args.data.rules)?;
        print_cleaning("evaluation trips", &rep);
        let refs: Vec<&EtaSample> = eval.iter().collect();
        let rows: Vec<[f32; 9]> = eval.iter().map(|s| s.features).collect();
        let pred = model.predict_minutes(&rows)?;
        let base: Vec<f32> = eval
            .iter()
            .map(|s| (report.baseline[0] + report.baseline[1] * s.features[8] as f64) as f32)
            .collect();
        let (m, b) = (
            movi_models::eta::rmse(&refs, &pred),
            movi_models::eta::rmse(&refs, &base),
        );
        println!(
            "evaluation ({} trips): model RMSE {m:.3} min, baseline {b:.3} min",
            eval.len()
        );
        extra.insert(
            "evaluation".into(),
            serde_json::json!({
                "files": args.evaluate, "trips": eval.len(),
                "rmse_min": m, "baseline_rmse_min": b,
            }),
        );
    }
    if let serde_json::Value::Object(map) = &mut model.sidecar.training {
        map.extend(extra);
    }
    model.save(&args.fit.out)?;
    let curve = write_curve(&args.fit.out, &report.curve)?;
    println!(
        "ETA RMSE, minutes: train {:.3}, validation {:.3} ({} / {} trips); distance/speed \
         baseline ({:.2} min + {:.2} min/km): train {:.3}, validation {:.3}. Paper: 4.740 / 4.739.",
        report.train_rmse_min,
        report.validation_rmse_min,
        report.train_rows,
        report.validation_rows,
        report.baseline[0],
        report.baseline[1],
        report.baseline_train_rmse_min,
        report.baseline_validation_rmse_min,
    );
    println!(
        "wrote {} (+ .json) and {}",
        args.fit.out.display(),
        curve.display()
    );
    Ok(())
}

/// Trains the demand CNN.
pub fn demand(args: DemandArgs) -> Result<()> {
    if !args.data.trips.is_empty() {
        bail!(
            "train demand reads a scenario's grid: prepare the trips with `movi prepare` and \
             pass --scenario DIR (or nothing, for the synthetic city)"
        );
    }
    let config = config_of(&args.data)?;
    let scenario = scenario_of(&args.data, &config)?;
    let start = config.start_time()?;
    let series = learned::demand::series(
        &scenario.history,
        start,
        &scenario.grid,
        scenario.history_span,
    );
    let mut training = movi_models::demand_cnn::DemandTraining::default();
    training.fit.seed = args.fit.seed;
    if let Some(e) = args.fit.epochs {
        training.fit.epochs = e;
    }
    eprintln!(
        "training the demand CNN on {} half-hours of a {} × {} grid",
        series.maps.len(),
        series.rows,
        series.cols
    );
    let pb = bar(training.fit.epochs as u64, args.fit.quiet, "epochs");
    let (mut model, report) =
        movi_models::demand_cnn::train(&series, &training, version(), &mut |e| {
            pb.inc(1);
            pb.set_message(format!("val loss {:.4}", e.validation_loss));
        })?;
    pb.finish_and_clear();
    if let serde_json::Value::Object(map) = &mut model.sidecar.training {
        map.insert(
            "scenario".into(),
            serde_json::to_value(ScenarioStamp::of(&scenario))?,
        );
    }
    model.save(&args.fit.out)?;
    let curve = write_curve(&args.fit.out, &report.curve)?;
    println!(
        "demand RMSE, requests per cell and half-hour: train {:.3}, validation {:.3} \
         ({} / {} half-hours); historical average of the half-hour of the week: train {:.3}, \
         validation {:.3}. Paper: 1.047 / 0.980.",
        report.train_rmse,
        report.validation_rmse,
        report.train_slots,
        report.validation_slots,
        report.baseline_train_rmse,
        report.baseline_validation_rmse,
    );
    println!(
        "wrote {} (+ .json) and {}",
        args.fit.out.display(),
        curve.display()
    );
    Ok(())
}

/// `movi train dqn`.
#[derive(clap::Args, Debug)]
pub struct DqnArgs {
    /// A prepared scenario directory: train on its training days (default: synthetic days
    /// of the built-in city).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// TOML configuration (fleet, λ in `dispatch.lambda`, the `[dqn]` schedule).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Override any config field: `--set dqn.train_steps=5000` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Gradient steps (one per simulated minute); overrides `dqn.train_steps`.
    #[arg(long)]
    steps: Option<u32>,
    /// Reject penalty λ of the reward; overrides `dispatch.lambda`.
    #[arg(long)]
    lambda: Option<f32>,
    /// Seed of the initial weights, exploration, replay sampling and training days.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Checkpoint to write (`FILE.safetensors`; `FILE.json` and `FILE.training.parquet`
    /// with loss, mean max Q, ε and α per step are written beside it).
    #[arg(long, short)]
    out: PathBuf,
    /// Write a resumable training state `FILE.state` beside --out every N steps and at the
    /// end (weights, target, optimiser, replay memory, RNGs, step, episode position).
    #[arg(long, value_name = "N")]
    checkpoint_every: Option<u64>,
    /// Continue from `FILE.state` beside --out, bit-identically to an uninterrupted run;
    /// the configuration must be the one the state was made with (`dqn.train_steps` may
    /// grow).
    #[arg(long)]
    resume: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// `FILE.training.parquet` beside a DQN checkpoint.
pub fn training_log_path(out: &Path) -> PathBuf {
    out.with_extension("training.parquet")
}

/// Trains the DQN.
pub fn dqn(args: DqnArgs) -> Result<()> {
    use movi_systems::policies::dqn::train;
    let mut config = match &args.config {
        Some(p) => SimConfig::from_file(p)?,
        None => SimConfig::default(),
    };
    crate::overrides::flags_against_overrides(
        &[
            ("--steps", args.steps.is_some(), "dqn.train_steps"),
            ("--lambda", args.lambda.is_some(), "dispatch.lambda"),
        ],
        &args.overrides,
    )?;
    // Validated once, below (with the steps and λ).
    for o in &args.overrides {
        config.set_override(o)?;
    }
    if let Some(s) = args.steps {
        config.dqn.train_steps = s;
    }
    if let Some(l) = args.lambda {
        config.dispatch.lambda = l;
    }
    config.validate()?;
    let scenario = match &args.scenario {
        Some(dir) => movi_engine::prepared::load(dir, &config)
            .with_context(|| format!("loading scenario {}", dir.display()))?,
        None => Scenario::synthetic(&config).context("building the synthetic city")?,
    };
    let net = movi_models::qnet::Config::default();
    let pb = bar(config.dqn.train_steps as u64, args.quiet, "steps");
    let started = std::time::Instant::now();
    let state = movi_systems::policies::dqn::resume::state_path(&args.out);
    if args.resume && !state.exists() {
        bail!(
            "--resume: no training state at {} (write one with --checkpoint-every N)",
            state.display()
        );
    }
    let checkpoints = train::Checkpointing {
        every: args.checkpoint_every.unwrap_or(0),
        path: Some(state.clone()),
        resume: args.resume,
    };
    if args.resume {
        eprintln!("resuming from {}", state.display());
    }
    let trained = train::train_with(&config, &scenario, &net, args.seed, &checkpoints, |step| {
        pb.set_position(step);
    })?;
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let log = &trained.log;
    let learned: Vec<_> = log.iter().filter(|l| l.loss.is_some()).collect();
    let tail = &learned[learned.len().saturating_sub(500)..];
    let mean = |f: fn(&train::StepLog) -> Option<f32>| {
        tail.iter()
            .filter_map(|l| f(l))
            .map(|v| v as f64)
            .sum::<f64>()
            / tail.len().max(1) as f64
    };
    let mut model = trained.model;
    model.sidecar.training = serde_json::json!({
        "scenario": ScenarioStamp::of(&scenario),
        "seed": args.seed,
        "steps": log.len(),
        "episodes": trained.episodes,
        "lambda": config.dispatch.lambda,
        "dqn": config.dqn,
        "fleet": config.fleet.size,
        "final_loss_mean_500": mean(|l| l.loss),
        "final_mean_max_q_500": mean(|l| l.mean_max_q),
        "wall_seconds": wall,
    });
    // λ and the input scaling the network must run with.
    if let serde_json::Value::Object(m) = &mut model.sidecar.training {
        m.extend(movi_systems::policies::dqn::network::record(&config));
    }
    model.save(&args.out)?;
    let path = training_log_path(&args.out);
    let cols: Vec<(&str, ArrayRef)> = vec![
        (
            "step",
            Arc::new(Int64Array::from_iter_values(
                learned.iter().map(|l| l.step as i64),
            )),
        ),
        (
            "loss",
            Arc::new(Float64Array::from_iter_values(
                learned.iter().map(|l| l.loss.unwrap_or(f32::NAN) as f64),
            )),
        ),
        (
            "mean_max_q",
            Arc::new(Float64Array::from_iter_values(
                learned
                    .iter()
                    .map(|l| l.mean_max_q.unwrap_or(f32::NAN) as f64),
            )),
        ),
        (
            "epsilon",
            Arc::new(Float64Array::from_iter_values(
                learned.iter().map(|l| l.epsilon),
            )),
        ),
        (
            "alpha",
            Arc::new(Float64Array::from_iter_values(
                learned.iter().map(|l| l.alpha),
            )),
        ),
        (
            "replay",
            Arc::new(Int64Array::from_iter_values(
                learned.iter().map(|l| l.replay as i64),
            )),
        ),
        (
            "decisions",
            Arc::new(Int64Array::from_iter_values(
                learned.iter().map(|l| l.decisions as i64),
            )),
        ),
        (
            "sat_out",
            Arc::new(Int64Array::from_iter_values(
                learned.iter().map(|l| l.sat_out as i64),
            )),
        ),
    ];
    let batch = RecordBatch::try_from_iter(cols).expect("columns of equal length");
    movi_engine::output::write_batch(&path, &batch)?;
    println!(
        "DQN: {} steps over {} simulated days in {wall:.0} s; last 500 steps: loss {:.4}, mean max Q {:.3}",
        log.len(),
        trained.episodes,
        mean(|l| l.loss),
        mean(|l| l.mean_max_q),
    );
    println!(
        "wrote {} (+ .json) and {}",
        args.out.display(),
        path.display()
    );
    Ok(())
}
