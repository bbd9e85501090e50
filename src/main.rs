//! # movi: a fleet-dispatch simulation engine
//!
//! A taxi fleet replays trip requests over a road network while a dispatch policy decides
//! where idle vehicles should wait — the setting of Oda & Joe-Wong, "MOVI: A Model-Free
//! Approach to Dynamic Fleet Management". Runs are headless batch jobs; results are Parquet
//! files for pandas or Polars, with a manifest that makes every run reproducible.
//!
//! `movi run` simulates one day of the built-in synthetic city with no dispatch:
//!
//! ```text
//! movi run --out out/default
//! ```
//!
//! Every option has a default; `movi config` prints the documented default configuration.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use movi_engine::config::SimConfig;
use movi_engine::ingest::clean::CleaningRules;
use movi_engine::output::SummaryRow;
use movi_engine::prepared::{CellSpec, DateWindow, PrepareSpec};
use movi_engine::scenario::Scenario;
use movi_systems::policies::POLICY_NAMES;
use movi_systems::{BuildInfo, RunEnd, run_to_dir_snapshotted};
use std::io::IsTerminal;

mod compare;
mod network;
mod overrides;
mod resume;
mod slurm;
mod sweep;
mod train;
use std::path::PathBuf;

/// The documented default configuration (kept equal to `SimConfig::default()` by a test).
const DEFAULT_CONFIG: &str = include_str!("../assets/default.toml");

/// movi: fleet-dispatch simulation (no dispatch, RHC, DQN) on real or synthetic cities.
#[derive(Parser, Debug)]
#[command(name = "movi", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate one scenario and write its results (summary, timeseries, requests,
    /// vehicles as Parquet, and manifest.json) into --out.
    ///
    /// Without --config, runs the built-in synthetic city with the defaults that
    /// `movi config` prints: one Monday, 4 a.m. to 4 a.m., 800 vehicles, about 40 000
    /// requests, no dispatch.
    Run(RunArgs),
    /// Prepare a real-data scenario from TLC trip files, a road network and the taxi
    /// zones: clean the trips (every drop counted by reason), build the grid, zones,
    /// road component and travel-time tables, and write a scenario directory that
    /// `movi run --scenario DIR` simulates.
    ///
    /// Example (the paper's test week, trained on May):
    /// movi prepare --trips yellow_tripdata_2016-05.csv yellow_tripdata_2016-06.csv
    ///   --network manhattan.nodes.csv --zones taxi_zones.zip
    ///   --from 2016-06-06 --to 2016-06-12 --train-from 2016-05-01 --train-to 2016-05-31
    ///   --out scenarios/june
    Prepare(PrepareArgs),
    /// Run a parameter sweep: every policy × every combination of `--set` values × seeds,
    /// in parallel, into a hive-partitioned directory
    /// (`DIR/policy=rhc/lambda=20/horizon=3/seed=1/summary.parquet`, ...) that
    /// `pl.scan_parquet("DIR/**/summary.parquet", hive_partitioning=True)` reads whole.
    /// Finished points are skipped on a rerun. A seed fixes the requests, so policies are
    /// compared on the same demand.
    ///
    /// Example: movi sweep --set lambda=0,10,20,30,40 --set horizon=1,2,3 --policy none,rhc
    ///   --seeds 5 --out sweeps/lambda
    Sweep(SweepArgs),
    /// Print the paper-style comparison of a sweep directory: reject rate, wait, idle
    /// cruising, mean and minimum utilisation per group as mean ± 95 % CI over seeds, and
    /// the reject rate's change against `none` and `rhc` in the same setting.
    ///
    /// A sweep with incomplete points, or points run with another configuration than their
    /// siblings (apart from the seed), is refused, naming the points and the differing
    /// fields; `--allow-mixed` prints the table anyway with those groups marked `!`.
    Compare {
        /// The sweep directory (`movi sweep --out DIR`).
        dir: PathBuf,
        /// Average each seed's runs over this axis before the confidence interval over
        /// seeds (repeatable), e.g. `--average-over day`: the paper's per-day simulations
        /// of a week, averaged over the days.
        #[arg(long, value_name = "AXIS")]
        average_over: Vec<String>,
        /// Print the table even when some groups are incomplete (a point unfinished or its
        /// files changed, seeds covering different numbers of runs) or mix configurations
        /// (a point run with other settings than its siblings, apart from the seed): those
        /// groups are marked `!` and explained below the table. Without it such a sweep is
        /// an error naming the points and the differing fields.
        #[arg(long)]
        allow_mixed: bool,
    },
    /// Print the default configuration, every field documented, as TOML.
    Config {
        /// Print the defaults (the only mode today; kept for scripts that name it).
        #[arg(long)]
        print_default: bool,
    },
    /// List the dispatch policies.
    Policies,
    /// Train a learned model and write its checkpoint (safetensors + JSON sidecar), loss
    /// curve (Parquet) and a report against a baseline. Seeded and deterministic.
    ///
    /// The shipped weights in assets/models/ come from these commands (see the README).
    #[command(subcommand)]
    Train(TrainCommand),
}

#[derive(Subcommand, Debug)]
enum TrainCommand {
    /// The ETA perceptron (trip time from calendar, both ends and distance) on a random
    /// 70/30 split, against a distance/speed regression.
    ///
    /// Example: movi train eta --trips yellow_tripdata_2016-05.csv
    ///   --evaluate yellow_tripdata_2016-06.csv --out models/eta-nyc.safetensors
    Eta(train::EtaArgs),
    /// The demand CNN (next half-hour per cell from the last two) on the first 70 % of
    /// half-hours, validated on the rest, against the historical average.
    ///
    /// Example: movi train demand --history-days 28 --out assets/models/demand-synthetic.safetensors
    Demand(train::DemandArgs),
    /// The DQN dispatch policy: Double DQN with a target network, replay of the last
    /// 10 000 transitions, RMSProp, ε-greedy exploration and the α schedule, one gradient
    /// step per simulated minute, on simulated days (synthetic, or a prepared scenario's
    /// training days).
    ///
    /// Example: movi train dqn --steps 20000 --lambda 10 --out assets/models/dqn-synthetic.safetensors
    Dqn(train::DqnArgs),
}

#[derive(clap::Args, Debug)]
struct PrepareArgs {
    /// TLC trip files: CSV or Parquet, yellow or green, with coordinates or zone ids.
    #[arg(long, required = true, num_args = 1..)]
    trips: Vec<PathBuf>,
    /// Road network: an OSM PBF (`*.osm.pbf`) or a CSV pair (`X.nodes.csv`, with
    /// `X.edges.csv` beside it). Without one the scenario is a straight-line one: the whole
    /// service area, every borough, vehicles moving on straight lines at a detour factor
    /// and speed (the authors' original simulator; `movement.*` in the run config).
    #[arg(long)]
    network: Option<PathBuf>,
    /// Service-grid cells: `paper` (squares of 0.3 / 218 degrees, the authors' original
    /// grid: 212 x 219 cells on the default area) or a side in metres (e.g. `150`).
    #[arg(long, default_value = "paper")]
    cells: String,
    /// TLC taxi zones: the GeoJSON (lon/lat), or as the TLC distributes them, the
    /// shapefile `taxi_zones.shp` (its `.shx`, `.dbf` and `.prj` beside it) or the
    /// `taxi_zones.zip` holding it. A shapefile's `.prj` must be EPSG:2263 (NY Long Island
    /// State Plane, US feet; the TLC's), that zone in metres, or lon/lat on WGS84/NAD83;
    /// it is reprojected to lon/lat.
    #[arg(long)]
    zones: PathBuf,
    /// Output scenario directory (missing, empty, or an earlier scenario, whose files are
    /// replaced; a directory holding other files is refused unless --force).
    #[arg(long, short)]
    out: PathBuf,
    /// Replace an earlier scenario even though its directory holds files movi did not
    /// write (they are kept).
    #[arg(long)]
    force: bool,
    /// First day of the test window (YYYY-MM-DD; days run 4 a.m. to 4 a.m.).
    #[arg(long, requires = "to")]
    from: Option<String>,
    /// Last day of the test window, inclusive.
    #[arg(long, requires = "from")]
    to: Option<String>,
    /// First training day (default: every trip before --from trains).
    #[arg(long, requires = "train_to")]
    train_from: Option<String>,
    /// Last training day, inclusive.
    #[arg(long, requires = "train_from")]
    train_to: Option<String>,
    /// Cleaning rules as TOML (service_area, durations, distances, speeds, max_snap_m);
    /// defaults: see the README.
    #[arg(long)]
    rules: Option<PathBuf>,
    /// Seed of the points drawn inside zones for zone-only trip records.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scenario name (default: the output directory's name).
    #[arg(long)]
    name: Option<String>,
    /// Side of a dispatch region in cells (5: the paper's 43 x 44 regions).
    #[arg(long, default_value_t = 5)]
    region_cells: u32,
    /// Directory caching travel-time tables by checksum (default: none).
    #[arg(long)]
    cache: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct SweepArgs {
    /// Base TOML configuration (default: the built-in defaults).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// A scenario directory made by `movi prepare` (default: the synthetic city).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// An axis: `NAME=V1,V2,...` (repeatable). NAME is a config key (`dispatch.lambda`) or
    /// a short name: lambda, horizon, cycle, fleet, demand_scale.
    #[arg(long = "set", value_name = "NAME=VALUES")]
    axes: Vec<String>,
    /// Policies, comma-separated.
    #[arg(long, default_value = "none", value_delimiter = ',')]
    policy: Vec<String>,
    /// Seeds 1..=N for every combination.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Points run at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Sweep directory.
    #[arg(long, short)]
    out: PathBuf,
    /// Print the points (index, directory) and exit.
    #[arg(long)]
    list: bool,
    /// Run only point K (as listed by --list), e.g. one task of a job array.
    #[arg(long, value_name = "K")]
    point: Option<usize>,
    /// Write a Slurm job-array script (one task per point) to FILE, and FILE.collect (a job
    /// running `movi compare` after it), and exit. README: "On a cluster".
    #[arg(long, value_name = "FILE")]
    emit_slurm: Option<PathBuf>,
    /// With --emit-slurm: the partition the jobs ask for (#SBATCH --partition).
    #[arg(long, value_name = "NAME", requires = "emit_slurm")]
    slurm_partition: Option<String>,
    /// With --emit-slurm: the account the jobs are charged to (#SBATCH --account).
    #[arg(long, value_name = "NAME", requires = "emit_slurm")]
    slurm_account: Option<String>,
    #[command(flatten)]
    snapshots: resume::SnapshotArgs,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// A scenario directory made by `movi prepare` (default: the built-in synthetic city).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Resample the requests at this multiple of their hour-of-week rate (500 turns a
    /// 0.2 % TLC sample into full density); sets `demand.scale`.
    #[arg(long, value_name = "K")]
    demand_scale: Option<f64>,
    /// TOML configuration file (unknown keys are an error). Defaults: `movi config`.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Root seed of every random stream; overrides the config's `seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Dispatch policy; overrides `dispatch.policy`. See `movi policies`.
    #[arg(long)]
    policy: Option<String>,
    /// Fleet size; overrides `fleet.size`.
    #[arg(long, visible_alias = "vehicles", value_name = "N")]
    fleet: Option<u32>,
    /// Reject penalty λ of the dispatch policy; overrides `dispatch.lambda`.
    #[arg(long)]
    lambda: Option<f32>,
    /// Planning horizon T in dispatch cycles; overrides `dispatch.horizon`.
    #[arg(long)]
    horizon: Option<u32>,
    /// Simulated days (each 1440 minutes from `sim.start`); overrides `sim.duration_min`.
    #[arg(long, value_name = "D")]
    days: Option<u32>,
    /// Override any config field: `--set section.key=value` (repeatable; TOML values;
    /// validated together, in any order). A field that a flag above also sets is an error.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Output directory (created if missing; existing result files are replaced).
    #[arg(long, short, default_value = "out/run")]
    out: PathBuf,
    /// Continue the run in DIR from its snapshot (given the arguments it was started
    /// with; another configuration is refused, naming the difference). DIR is the output.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    resume: Option<PathBuf>,
    #[command(flatten)]
    snapshots: resume::SnapshotArgs,
    /// No progress bar and no summary on stdout.
    #[arg(long, short)]
    quiet: bool,
}

/// mimalloc instead of glibc's allocator: a day allocates and frees millions of small
/// route and trajectory vectors across the pool's threads, where glibc's arena locks and
/// frees were about a tenth of the samples. Built without its transparent-huge-page advice
/// (`no_thp`, root Cargo.toml): with it, the kernel zeroed a whole 2 MiB page at the first
/// touch of any of it, 0.5-0.7 s of system time in a paper-scale day against 0.13-0.15 s
/// without (docs/speed-log.md, session 20).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let cli = Cli::parse();
    // This thread joins rayon's pool as one of its threads: the stages' parallel work (the
    // routes of a tick, the models' matrix products) then runs on it and the pool's other
    // threads, instead of on `RAYON_NUM_THREADS` threads beside a main thread that waits —
    // one thread per core, none spinning against the schedule's serial work.
    rayon::ThreadPoolBuilder::new()
        .use_current_thread()
        .build_global()
        .context("starting the thread pool")?;
    match cli.command {
        Command::Run(args) => run(args),
        Command::Prepare(args) => prepare(args),
        Command::Sweep(args) => sweep(args),
        Command::Compare {
            dir,
            average_over,
            allow_mixed,
        } => {
            let table = compare::compare(&dir, &average_over, allow_mixed)?;
            print!("{table}");
            if table.contains("WARNING:") {
                eprintln!(
                    "movi compare: WARNING: some groups are incomplete, uneven or mix \
                     configurations (marked ! or listed in the output)"
                );
            }
            Ok(())
        }
        Command::Config { print_default: _ } => {
            print!("{DEFAULT_CONFIG}");
            Ok(())
        }
        Command::Train(TrainCommand::Eta(a)) => train::eta(a),
        Command::Train(TrainCommand::Demand(a)) => train::demand(a),
        Command::Train(TrainCommand::Dqn(a)) => train::dqn(a),
        Command::Policies => {
            for p in POLICY_NAMES {
                println!("{p}");
            }
            Ok(())
        }
    }
}

fn resolve_config(args: &RunArgs) -> Result<SimConfig> {
    overrides::flags_against_overrides(
        &[
            ("--seed", args.seed.is_some(), "seed"),
            ("--policy", args.policy.is_some(), "dispatch.policy"),
            ("--fleet/--vehicles", args.fleet.is_some(), "fleet.size"),
            ("--lambda", args.lambda.is_some(), "dispatch.lambda"),
            ("--horizon", args.horizon.is_some(), "dispatch.horizon"),
            ("--days", args.days.is_some(), "sim.duration_min"),
            (
                "--demand-scale",
                args.demand_scale.is_some(),
                "demand.scale",
            ),
        ],
        &args.overrides,
    )?;
    let mut config = match &args.config {
        Some(path) => SimConfig::from_file(path)?,
        None => SimConfig::default(),
    };
    if let Some(seed) = args.seed {
        if seed > i64::MAX as u64 {
            bail!(
                "--seed {seed}: expected at most {} (2^63 - 1: the manifest's TOML stores signed \
                 64-bit integers)",
                i64::MAX
            );
        }
        config.seed = seed;
    }
    if let Some(policy) = &args.policy {
        config.dispatch.policy = policy.clone();
    }
    if let Some(fleet) = args.fleet {
        config.fleet.size = fleet;
    }
    if let Some(lambda) = args.lambda {
        config.dispatch.lambda = lambda;
    }
    if let Some(horizon) = args.horizon {
        config.dispatch.horizon = horizon;
    }
    if let Some(days) = args.days {
        let max = movi_engine::config::MAX_DURATION_MIN / 1440;
        if days == 0 || days > max {
            bail!("--days {days}: expected a number of days in 1..={max}");
        }
        config.sim.duration_min = days * 1440;
    }
    // Validated once, below: fields checked against each other in any order.
    for o in &args.overrides {
        config.set_override(o)?;
    }
    if let Some(k) = args.demand_scale {
        config.demand.scale = Some(k);
    }
    config.validate()?;
    if !POLICY_NAMES.contains(&config.dispatch.policy.as_str()) {
        bail!(
            "unknown policy `{}`; known policies: {}",
            config.dispatch.policy,
            POLICY_NAMES.join(", ")
        );
    }
    Ok(config)
}

fn run(args: RunArgs) -> Result<()> {
    let mut config = resolve_config(&args)?;
    let explicit = network::lambda_explicit(
        args.config.as_deref(),
        &args.overrides,
        args.lambda.is_some(),
    )?;
    let scenario =
        Scenario::for_run(&config, args.scenario.as_deref()).with_context(|| {
            match &args.scenario {
                Some(dir) => format!("loading scenario {}", dir.display()),
                None => "building the synthetic city".into(),
            }
        })?;
    let here = movi_systems::learned::ScenarioStamp::of(&scenario);
    for note in network::prepare(&mut config, explicit, Some(&here))? {
        eprintln!("{note}");
    }
    warn_before_run(&config, &scenario);
    let ticks = (config.sim.duration_min as u64 * 60).div_ceil(config.sim.step_s as u64);
    let bar = ProgressBar::new(ticks);
    if args.quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} simulating [{bar:40}] {pos}/{len} ticks, {msg} (eta {eta})",
        )
        .expect("the progress template is valid")
        .progress_chars("=> "),
    );
    let build = BuildInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit: Some(env!("MOVI_GIT_COMMIT").to_string()).filter(|s| !s.is_empty()),
    };
    let out = args.resume.as_ref().unwrap_or(&args.out);
    let opts = resume::options(&args.snapshots, args.resume.is_some(), !args.quiet)?;
    let end = run_to_dir_snapshotted(&config, &scenario, out, &build, None, &opts, |clock| {
        bar.set_position(clock.tick);
        if clock.tick % 60 == 0 {
            bar.set_message(clock.datetime(clock.now).format("%a %H:%M").to_string());
        }
    })
    .with_context(|| format!("running into {}", out.display()))?;
    bar.finish_and_clear();
    let report = match end {
        RunEnd::Finished(report) => report,
        RunEnd::Stopped { snapshot, tick, .. } => {
            eprintln!(
                "movi run: stopped by a signal after tick {tick}; snapshot {}. Continue with \
                 the same arguments and --resume {} (exit code {})",
                snapshot.display(),
                out.display(),
                resume::EXIT_STOPPED
            );
            std::process::exit(resume::EXIT_STOPPED);
        }
    };
    if !args.quiet {
        print_summary(&report.outcome.summary, report.manifest.wall_seconds, out);
        let s = report.snapshots;
        if s.taken > 0 {
            println!(
                "  snapshots         {} (last {:.1} MB in {:.3} s, slowest {:.3} s)",
                s.taken,
                s.last_bytes as f64 / 1e6,
                s.last_seconds,
                s.max_seconds
            );
        }
    }
    Ok(())
}

/// Warnings about a run that will succeed but likely not as meant (stderr).
fn warn_before_run(config: &SimConfig, scenario: &Scenario) {
    if scenario.trips.is_empty() {
        eprintln!(
            "warning: no requests in the run's window ({} + {} min): every metric will be empty",
            config.sim.start, config.sim.duration_min
        );
    }
    let d = &config.dispatch;
    if d.policy == "rhc" && d.horizon > 6 {
        let regions = match &scenario.zones {
            Some(z) => z.zones_in_area.len(),
            None => {
                let g = config.rhc.grid_region_cells.max(1);
                (scenario.grid.cols.div_ceil(g) * scenario.grid.rows.div_ceil(g)) as usize
            }
        };
        let vars = (d.horizon as usize + 1) * regions * (config.rhc.max_neighbours as usize + 2);
        eprintln!(
            "warning: rhc with horizon T = {}: each LP has about {vars} variables ({} slots × \
             {regions} regions × {} neighbours); solves may take long",
            d.horizon,
            d.horizon + 1,
            config.rhc.max_neighbours
        );
    }
}

fn sweep(args: SweepArgs) -> Result<()> {
    let base = match &args.config {
        Some(p) => SimConfig::from_file(p)?,
        None => SimConfig::default(),
    };
    movi_systems::sweep::check_policies(&args.policy)?;
    let axes = args
        .axes
        .iter()
        .map(|a| sweep::parse_axis(a))
        .collect::<Result<Vec<_>, _>>()?;
    let mut points = sweep::points(&base, &args.policy, &axes, args.seeds)?;
    let explicit = axes.iter().any(|a| a.key == "dispatch.lambda")
        || network::lambda_explicit(args.config.as_deref(), &[], false)?;
    for note in sweep::prepare_dqn(&mut points, explicit, args.scenario.as_deref())? {
        eprintln!("{note}");
    }
    if args.list {
        for p in &points {
            println!("{}\t{}", p.index, p.rel_dir.display());
        }
        return Ok(());
    }
    if let Some(file) = &args.emit_slurm {
        let forwarded: Vec<String> = {
            let raw: Vec<String> = std::env::args().skip(2).collect();
            let mut out = Vec::new();
            let mut skip_next = false;
            for a in raw {
                if skip_next {
                    skip_next = false;
                    continue;
                }
                let own = [
                    "--emit-slurm",
                    "--point",
                    "--slurm-partition",
                    "--slurm-account",
                ];
                if own.contains(&a.as_str()) {
                    skip_next = true;
                    continue;
                }
                if own.iter().any(|o| a.starts_with(&format!("{o}="))) || a == "--list" {
                    continue;
                }
                out.push(a);
            }
            out
        };
        let workdir = std::env::current_dir().context("reading the current directory")?;
        let out = workdir.join(&args.out);
        let movi = std::env::current_exe().context("locating the movi executable")?;
        let options = slurm::SlurmOptions {
            partition: args.slurm_partition.clone(),
            account: args.slurm_account.clone(),
        };
        // Slurm does not create the log directory: a task whose --output cannot be opened
        // fails without a word.
        let logs = out.join("slurm-logs");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        let array = slurm::array_script(&forwarded, &points, &out, &movi, &workdir, &options);
        let collect_file = std::path::PathBuf::from(format!("{}.collect", file.display()));
        let collect = slurm::collect_script(&out, &movi, &workdir, &options);
        for (path, text) in [(file, &array), (&collect_file, &collect)] {
            slurm::refuse_foreign(path)?;
            std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        }
        let r = slurm::Resources::max_over(&points);
        println!(
            "wrote {} ({} array tasks, {} MiB and {} min each) and {} (movi compare); submit with\n  \
             jid=$(sbatch --parsable {}) && sbatch --dependency=afterok:$jid {}",
            file.display(),
            points.len(),
            r.mem_mb,
            r.time_min,
            collect_file.display(),
            file.display(),
            collect_file.display()
        );
        return Ok(());
    }
    let selected: Vec<sweep::Point> = match args.point {
        Some(k) => vec![points.get(k).cloned().with_context(|| {
            format!(
                "--point {k}: the sweep has {} points (0..{})",
                points.len(),
                points.len()
            )
        })?],
        None => points,
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let build = BuildInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit: Some(env!("MOVI_GIT_COMMIT").to_string()).filter(|s| !s.is_empty()),
    };
    let started = std::time::Instant::now();
    let snap = resume::options(&args.snapshots, false, false)?;
    let r = sweep::run_points(
        &selected,
        &args.out,
        args.scenario.as_deref(),
        jobs,
        &build,
        args.quiet,
        &snap,
    )?;
    println!(
        "movi sweep: {} points into {} ({} run, {} already complete) in {:.1} s",
        selected.len(),
        args.out.display(),
        r.ran,
        r.skipped,
        started.elapsed().as_secs_f64()
    );
    if r.stopped > 0 {
        eprintln!(
            "movi sweep: stopped by a signal: {} points left with snapshots or not started; \
             the same command resumes them (exit code {})",
            r.stopped,
            resume::EXIT_STOPPED
        );
        std::process::exit(resume::EXIT_STOPPED);
    }
    Ok(())
}

fn window(flag: &str, from: &Option<String>, to: &Option<String>) -> Result<Option<DateWindow>> {
    match (from, to) {
        (Some(f), Some(t)) => Ok(Some(DateWindow::parse(flag, f, t)?)),
        _ => Ok(None),
    }
}

/// Cleaning rules from a TOML file, or the defaults.
pub(crate) fn read_rules(path: &Option<PathBuf>) -> Result<CleaningRules> {
    match path {
        Some(p) => Ok(CleaningRules::from_file(p)?),
        None => Ok(CleaningRules::default()),
    }
}

fn prepare(args: PrepareArgs) -> Result<()> {
    let rules = read_rules(&args.rules)?;
    let name = args
        .name
        .clone()
        .unwrap_or_else(|| movi_engine::prepared::spec::default_name(&args.out));
    let spec = PrepareSpec {
        name,
        trips: args.trips.clone(),
        network: args.network.clone(),
        cells: CellSpec::parse("--cells", &args.cells)?,
        zones: args.zones.clone(),
        out: args.out.clone(),
        test: window("--from/--to", &args.from, &args.to)?,
        train: window("--train-from/--train-to", &args.train_from, &args.train_to)?,
        rules,
        seed: args.seed,
        region_cells: args.region_cells,
        cache: args.cache.clone(),
        force: args.force,
    };
    let started = std::time::Instant::now();
    let report = movi_engine::prepared::prepare(&spec)
        .with_context(|| format!("preparing {}", args.out.display()))?;
    let t = &report.total;
    println!(
        "movi prepare: {} in {:.1} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    println!("  rows read         {:>10}", t.rows_read);
    println!("  test requests     {:>10}", report.requests);
    println!("  training trips    {:>10}", report.history);
    for (reason, n) in &t.dropped {
        println!("  dropped {reason:<24} {n:>8}");
    }
    for b in &t.bad_rows {
        println!("  malformed: {}:{}: {}", b.file, b.line, b.problem);
    }
    if t.rows_with_offset > 0 {
        println!(
            "  times with a UTC offset, converted to New York local: {} rows",
            t.rows_with_offset
        );
    }
    for (i, f) in report.files.iter().enumerate() {
        if let Some(first) = report.files[..i].iter().find(|g| g.sha256 == f.sha256) {
            let msg = format!(
                "warning: {} is the same file as {} (same SHA-256): its trips are counted twice",
                f.file, first.file
            );
            println!("  {msg}");
            eprintln!("{msg}");
        }
    }
    match &report.network {
        Some(n) => println!(
            "  road network      {} nodes, {} edges, {:.0} km (of {} nodes given)",
            n.nodes_kept, n.edges_kept, n.length_km, n.nodes_in
        ),
        None => println!("  movement          straight lines (no road network given)"),
    }
    let p = &report.pool;
    println!(
        "  resampler pool    {} trips; distinct per day type x half-hour: min {}, median {}",
        p.trips, p.min_per_bin, p.median_per_bin
    );
    if !p.thin_bins.is_empty() {
        println!(
            "  warning: {} pool bins hold fewer than {} trips (e.g. {}); --demand-scale draws their origins and destinations from few trips",
            p.thin_bins.len(),
            movi_engine::resample::THIN_BIN,
            p.thin_bins[..p.thin_bins.len().min(3)].join(", ")
        );
    }
    if !p.borrowed.is_empty() {
        println!(
            "  note: {} empty pool bins borrow from neighbouring half-hours ({})",
            p.borrowed.len(),
            p.borrowed[..p.borrowed.len().min(3)].join("; ")
        );
    }
    if let Some(osm) = &report.osm {
        for (what, reason, n) in osm.problems() {
            println!("  network {what} dropped {reason:<16} {n:>6}");
        }
    }
    println!("  zones in area     {:>10}", report.zones_in_area);
    println!(
        "  grid              {} x {} cells, {} x {} regions",
        report.grid.0, report.grid.1, report.regions.0, report.regions.1
    );
    println!(
        "  report            {}",
        args.out.join("prepare_report.json").display()
    );
    Ok(())
}

fn print_summary(s: &SummaryRow, wall: f64, out: &std::path::Path) {
    let pct = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.2} %", v * 100.0));
    let min = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.2} min", v / 60.0));
    println!(
        "movi run: scenario {}, policy {}, seed {}, {} vehicles",
        s.scenario, s.policy, s.seed, s.fleet_size
    );
    println!("  requests          {:>10}", s.requests);
    println!("  accepted          {:>10}", s.accepted);
    println!("  rejected          {:>10}", s.rejected);
    println!("  reject rate       {:>10}", pct(s.reject_rate));
    println!("  mean wait         {:>10}", min(s.mean_wait_s));
    println!(
        "  idle cruising     {:>10}  per accepted request",
        min(s.idle_cruising_s_per_accepted)
    );
    println!("  utilisation mean  {:>10}", pct(Some(s.utilisation_mean)));
    println!("  utilisation min   {:>10}", pct(Some(s.utilisation_min)));
    println!("  dispatches        {:>10}", s.dispatches);
    if let Some(l) = s.lambda {
        println!("  lambda            {l:>10}");
    }
    println!("  wall time         {:>8.2} s", wall);
    println!("  results in        {}", out.display());
}
