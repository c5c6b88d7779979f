//! `wrenchpilot-sitl`: the simulator's command line.
//!
//! - `simulate`: fly an airframe open loop through a CSV of per-rotor thrusts.
//! - `bench`: print the benchmark table (DESIGN.md §9).
//! - `train-alloc`: train an allocation net from QP-expert labels.
//! - `alloc-table`: the paper's Table II for the shipped airframes.
//! - `fly`: the main job — vehicle and daemon over loopback MAVLink.
//! - `serve`: the plant as a MAVLink vehicle.

mod flight;
mod library;
mod shipped;

use std::fmt::Write as _;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use shipped::Shipped;
use tracing_subscriber::EnvFilter;
use wrenchpilot::Airframe;
use wrenchpilot_sitl::bench::{
    PlantBenchOptions, QpBenchOptions, format_table, plant_rows, qp_rows,
};
use wrenchpilot_sitl::plant::inputs::{Initial, parse_initial, read_thrusts_csv};
use wrenchpilot_sitl::plant::{Fidelity, Plant, PlantConfig};
use wrenchpilot_sitl::train::alloc::{
    LinearFit, PAPER_TABLE_II, TABLE_II_AIRFRAMES, TrainAllocOptions, TrainAllocOutcome,
    train_allocation,
};

#[derive(Parser, Debug)]
#[command(
    name = "wrenchpilot-sitl",
    version,
    about = "wrenchpilot's simulator and training: plant, allocation nets, benchmarks"
)]
struct Cli {
    /// The wrenchpilot checkout whose params/ and models/ give the defaults
    /// (else WRENCHPILOT_ROOT, else the working directory or the nearest
    /// directory above it that holds params/airframes/quad_x.toml).
    #[arg(long, global = true)]
    root: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Fly a model bundle in the SITL plant through the real daemon over
    /// loopback MAVLink (the main job; with no arguments, the shipped quad
    /// hovers) and print steady-state and tracking error, guard fallbacks
    /// and latency percentiles.
    Fly(flight::FlyArgs),
    /// Play the vehicle over MAVLink (a PX4 stand-in) until Ctrl-C.
    Serve(flight::ServeArgs),
    /// Fly an airframe open loop: each CSV row is one control period of
    /// per-rotor thrust commands (N, rotor order of the airframe file).
    ///
    /// Prints the TRUE state after each row (time s, position m ENU, velocity
    /// m/s ENU, quaternion w x y z body→world, body rates rad/s FLU); sensor
    /// noise never enters the printed state. The CSV may start with a
    /// non-numeric header line; `#` starts a comment. The motors start at the
    /// first row's command (clamped) unless `--initial` gives
    /// `rotor_thrusts`.
    Simulate(SimulateArgs),
    /// Train an allocation net on QP-expert labels (paper §III-B-1) and
    /// write OUT/allocation[_constrained].{onnx,toml}, its accuracy report,
    /// checkpoint and learning curve (CSV + PNG).
    TrainAlloc(TrainAllocArgs),
    /// Table II of the paper: train both nets for each shipped airframe
    /// (quad_x, quad_x_tilt10, quad_random, hex_x, hex_x_tilt10,
    /// hex_random) into OUT/<airframe>/ and print measured errors next to
    /// the paper's.
    AllocTable(AllocTableArgs),
    /// Train a position controller with PPO through the airframe's frozen
    /// allocation net; writes the checkpoint, controller.onnx, the learning
    /// curve (CSV + PNG) and a model bundle to --out.
    Train(TrainArgs),
    /// Fly a model bundle in the plant (no MAVLink) from random initial
    /// states; print success rate, final error and settling time.
    Eval(EvalArgs),
    /// The policy library (paper §III-C): sample airframes.
    #[command(subcommand)]
    Library(library::LibraryCommand),
    /// Print the benchmark table: plant vehicle-steps/s (single vehicle,
    /// batch on 1 and 2 threads), quad_x, RK4, high fidelity with motor lag,
    /// dt 0.01; QP labels/s for quad_x and hex_x (active set on 1 and 2
    /// threads, clarabel reference); MLP forward+backward ns/sample (f32,
    /// batch 1024, 1 thread); medians over repeats. Build with
    /// --release.
    Bench {
        /// Short run (fewer steps, 5 repeats).
        #[arg(long)]
        quick: bool,
        /// Airframe file (default: the shipped quad_x).
        #[arg(long)]
        airframe: Option<PathBuf>,
        /// Also train the quadrotor from scratch to 95 % success, once per
        /// seed 0, 1, 2 (about 40 s each), and report the median wall time,
        /// interactions and throughput, and each seed's.
        #[arg(long)]
        train: bool,
        /// Also fly the daemon against the vehicle: control-step compute,
        /// loopback latency over a real-time 60 s hover (10 s with
        /// --quick), lockstep speed, hover and Lissajous error of the four
        /// shipped bundles at eight headings (each heading's hover the mean
        /// of 24 seeds, 6 with --quick) and the worst heading over the best.
        #[arg(long)]
        flight: bool,
        /// Only the reliability table (issue #12): link faults through a
        /// fault proxy in real time, vehicle faults, the pilot's switch,
        /// broken bundles, a record cut short; each input tried, what
        /// happened, what was lost. About a minute; writes reliability.csv
        /// and reliability.md to --out.
        #[arg(long)]
        reliability: bool,
        /// Only the soak run: a lockstep Lissajous flight of --minutes
        /// simulated minutes, a model swap every 7 s of wall time, every tick
        /// recorded to an MCAP file in --out, resident memory sampled each
        /// second; writes soak.toml to --out.
        #[arg(long)]
        soak: bool,
        /// Simulated minutes of the soak run.
        #[arg(long, default_value_t = 60.0, value_parser = wrenchpilot::arg_range::real(0.1, 1440.0))]
        minutes: f64,
        /// Directory for the reliability table's and the soak's files.
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
}

#[derive(clap::Args, Debug)]
struct TrainAllocArgs {
    /// Airframe file.
    #[arg(long)]
    airframe: PathBuf,
    /// Imitate the bounded expert with the 3×100 LeakyReLU net (default: the
    /// unbounded expert with the linear 6 → 32 → n net).
    #[arg(long)]
    constrained: bool,
    /// Labelled training samples (default 20 000 unconstrained, 1 000 000 constrained).
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 50_000_000))]
    samples: Option<usize>,
    /// Fresh samples for the final accuracy.
    #[arg(long, default_value_t = 100_000, value_parser = wrenchpilot::arg_range::size(1, 10_000_000))]
    eval_samples: usize,
    /// Epochs of Adam (default 40 constrained, 30 for `--fit adam`).
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    epochs: Option<usize>,
    /// Seed of sampling, initialisation and shuffling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Unconstrained net: `least-squares` (exact fit, default) or `adam`
    /// (gradient descent, as the paper).
    #[arg(long, default_value = "least-squares")]
    fit: String,
    /// Output directory (e.g. models/quad_x).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Bundle directory (controller.onnx, bundle.toml, allocation net).
    #[arg(long)]
    bundle: PathBuf,
    /// Airframe file (default params/airframes/<bundle's airframe>.toml).
    #[arg(long)]
    airframe: Option<PathBuf>,
    #[arg(long, default_value = "high")]
    fidelity: Fidelity,
    #[arg(long, default_value_t = 100, value_parser = wrenchpilot::arg_range::size(1, 1_000_000))]
    episodes: usize,
    /// Episode length, s (≥ 5).
    #[arg(long, default_value_t = 8.0, value_parser = wrenchpilot::arg_range::real(5.0, 3600.0))]
    duration: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON (keys success_rate, final_error_mean, final_error_p95,
    /// settling_time_mean, …).
    #[arg(long)]
    json: bool,
    /// Write one CSV row per episode here: its start (heading, distance,
    /// tilt, heading error, speed, body rate) and how it ended (success,
    /// which crash limit it broke and when, final error).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Fly the geometric baseline controller through the bundle's
    /// allocation net instead of the bundle's controller.
    #[arg(long)]
    baseline: bool,
    /// Fly the bundle without the daemon's integral action (its default
    /// settings otherwise): the net's own steady-state offset.
    #[arg(long)]
    no_integral: bool,
    /// Daemon settings file (params/daemon.toml format) whose control-step
    /// settings to fly with: integral action, height decoupling, forced QP
    /// (default: the daemon's defaults; never the feed-forward).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Exit 1 (after the report) when the success rate is below this
    /// fraction: the bundle does not fly.
    #[arg(long, default_value_t = 0.9, value_parser = wrenchpilot::arg_range::real(0.0, 1.0))]
    min_success: f64,
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Airframe file.
    #[arg(long)]
    airframe: PathBuf,
    /// Directory of the allocation nets (default: for an airframe in a
    /// checkout's params/airframes/, that checkout's models/<airframe name>;
    /// else ./models/<airframe name>).
    #[arg(long)]
    alloc: Option<PathBuf>,
    /// Fly through the constrained allocation net.
    #[arg(long)]
    constrained: bool,
    /// Plant fidelity; high turns on domain randomization too.
    #[arg(long, default_value = "low")]
    fidelity: Fidelity,
    /// With `--fidelity high`: the longest transport delay of the motor
    /// commands, ms; each episode draws its own uniformly in [0, this]
    /// (the latency of a companion link, the autopilot and the ESCs).
    #[arg(long, default_value_t = 0.0, value_parser = wrenchpilot::arg_range::real(0.0, 100.0))]
    command_delay_max: f64,
    /// Largest initial roll and pitch of the training episodes, degrees
    /// (default 60, the training distribution's; `eval` keeps 60): wider
    /// trains the recovery from steeper starts.
    #[arg(long, value_parser = wrenchpilot::arg_range::real(5.0, 85.0))]
    init_tilt_deg: Option<f64>,
    /// Reward setting: paper or position-only.
    #[arg(long, default_value = "paper")]
    reward: String,
    /// Frame of the controller's observation: heading (turns with the
    /// vehicle: the same controller at every heading) or world (the
    /// paper's).
    #[arg(long, default_value = "heading", value_parser = parse_frame)]
    observation: wrenchpilot::policy::ObservationFrame,
    /// Reward weights file (default params/reward.toml).
    #[arg(long)]
    reward_file: Option<PathBuf>,
    /// Initialize actor, critic and Adam states from a checkpoint directory.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Resume a checkpoint directory exactly.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Jump-start from a policy library (`library build`): initialize from
    /// the entry whose policy earns the highest return on this airframe
    /// (m_r, flown through its allocation net); the interactions that
    /// costs are counted in the run's. Entries of every rotor count are
    /// scored (see `--library-same-rotor-count`).
    #[arg(long)]
    library: Option<PathBuf>,
    /// With `--library`: score only the entries of the airframe's rotor
    /// count, as the paper keeps one library per rotor count (the default
    /// until 2026-12-24).
    #[arg(long, requires = "library", conflicts_with = "library_any_rotor_count")]
    library_same_rotor_count: bool,
    /// With `--library`: score the entries of every rotor count (the
    /// default since 2026-12-24; kept for the scripts that pass it).
    #[arg(long, requires = "library")]
    library_any_rotor_count: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many environment interactions.
    #[arg(long, default_value_t = 20_000_000, value_parser = wrenchpilot::arg_range::count(1, 100_000_000_000))]
    max_steps: u64,
    /// Stop once an iteration's mean episode return reaches this.
    #[arg(long, value_parser = wrenchpilot::arg_range::real(-1e12, 1e12))]
    target_reward: Option<f64>,
    /// Stop once the deterministic success measure (the mean action on 100
    /// fixed episodes over the full yaw circle, flown every 5 iterations)
    /// reaches this (0–1).
    #[arg(long, value_parser = wrenchpilot::arg_range::real(0.0, 1.0))]
    target_success: Option<f64>,
    /// With `--target-success`: interactions to train on past the goal,
    /// ending with the best iterate from the goal on (highest deterministic
    /// success, then lowest final error; 0: stop at the goal).
    #[arg(long, default_value_t = 0, value_parser = wrenchpilot::arg_range::count(0, 100_000_000_000))]
    past_goal_steps: u64,
    /// Parallel environments.
    #[arg(long, default_value_t = 4096, value_parser = wrenchpilot::arg_range::size(1, 65_536))]
    n_envs: usize,
    /// Steps per environment per iteration.
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    rollout_steps: Option<usize>,
    /// PPO epochs per iteration.
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    epochs: Option<usize>,
    /// Lower the learning rate's cap linearly to 10 % over --max-steps
    /// (off by default).
    #[arg(long)]
    anneal: bool,
    /// Which iterate becomes controller.onnx: `best` (the last four new
    /// best five-iteration windows by mean return and the last iterate fly
    /// 200 validation episodes; the highest success rate, then the lowest
    /// final error wins; its checkpoint goes to best_checkpoint/) or
    /// `last`.
    #[arg(long, default_value = "best")]
    export: wrenchpilot_sitl::train::ppo::ExportIterate,
    /// TOML file of PPO hyper-parameter overrides (any field of PpoConfig).
    #[arg(long)]
    ppo: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct AllocTableArgs {
    /// Output directory; each airframe's nets go to OUT/<airframe>/.
    #[arg(long, default_value = "models")]
    out: PathBuf,
    /// Directory of the airframe files.
    #[arg(long, default_value = "params/airframes")]
    airframes: PathBuf,
    /// Training samples of the constrained nets.
    #[arg(long, default_value_t = 1_000_000, value_parser = wrenchpilot::arg_range::size(1, 50_000_000))]
    constrained_samples: usize,
    /// Epochs of the constrained nets.
    #[arg(long, default_value_t = 40, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    epochs: usize,
    /// Fresh evaluation samples per net.
    #[arg(long, default_value_t = 100_000, value_parser = wrenchpilot::arg_range::size(1, 10_000_000))]
    eval_samples: usize,
    /// Only the unconstrained nets (seconds instead of minutes).
    #[arg(long)]
    unconstrained_only: bool,
}

#[derive(clap::Args, Debug)]
struct SimulateArgs {
    /// Airframe file (params/airframes/NAME.toml).
    #[arg(long)]
    airframe: PathBuf,
    /// CSV of thrust commands, N: one row per control period, one column per rotor.
    #[arg(long)]
    thrusts_csv: PathBuf,
    /// Control period = integration step, s.
    #[arg(long, default_value_t = 0.01, value_parser = wrenchpilot::arg_range::real(1e-5, 0.1))]
    dt: f64,
    /// `low` (point-mass inertia, no motor lag) or `high` (given inertia,
    /// motor lag; its sensor noise does not affect the printed true state).
    #[arg(long, default_value = "high")]
    fidelity: Fidelity,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial state as a JSON object, inline or a file path. Keys (any
    /// subset): `t` (start time, s), `position` [3] m, `velocity` [3] m/s,
    /// `quaternion` [w,x,y,z], `body_rates` [3] rad/s, `rotor_thrusts` [n] N.
    /// Default: at rest at the origin, level, t = 0.
    #[arg(long)]
    initial: Option<String>,
    /// Print JSON lines (keys t, position, velocity, quaternion, body_rates)
    /// instead of CSV.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    // A reader that stops early (`eval --json | head`) ends this tool
    // quietly, as it would a C tool, instead of a panic in `println!`. Not
    // in the daemon: its stdout is journald's socket.
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition at start-up, before
    // any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", wrenchpilot::error_line(&e));
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let shipped = Shipped::new(cli.root);
    match cli.command {
        Command::Fly(args) => flight::fly_cmd(&args, &shipped),
        Command::Serve(args) => flight::serve_cmd(&args),
        Command::Simulate(args) => simulate(&args),
        Command::Train(args) => train_controller(&args),
        Command::Eval(args) => eval_bundle(&args, &shipped),
        Command::Library(cmd) => library::library_cmd(&cmd, &shipped.root()?),
        Command::Bench {
            reliability: true,
            out,
            ..
        } => bench_reliability(&out, &shipped.root()?),
        Command::Bench {
            soak: true,
            minutes,
            out,
            ..
        } => bench_soak(minutes, &out, &shipped.root()?),
        Command::Bench {
            quick,
            airframe,
            train,
            flight,
            ..
        } => bench(quick, airframe, train, flight, &shipped.root()?),
        Command::TrainAlloc(args) => train_alloc(&args),
        Command::AllocTable(args) => alloc_table(&args),
    }
}

fn simulate(args: &SimulateArgs) -> Result<()> {
    let airframe = Airframe::load(&args.airframe)?;
    let n = airframe.rotor_count();
    let rows = read_thrusts_csv(&args.thrusts_csv, n, &airframe.name)?;
    let initial = match &args.initial {
        Some(spec) => parse_initial(spec, n)?,
        None => Initial::default(),
    };
    let config = PlantConfig::new(args.fidelity, args.dt).with_seed(args.seed);
    let mut plant = Plant::new(&airframe, config)?;
    let thrusts = initial
        .rotor_thrusts
        .clone()
        .unwrap_or_else(|| rows[0].clone());
    plant.reset_with_thrusts(initial.state, &thrusts)?;
    tracing::info!(airframe = %airframe.name, rows = rows.len(), fidelity = %args.fidelity, "simulating");

    let stdout = std::io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    if !args.json {
        writeln!(out, "t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz")?;
    }
    for row in &rows {
        plant.step(row)?;
        let s = plant.state();
        let t = initial.t + plant.time();
        let q = s.quaternion_wxyz();
        if args.json {
            let line = serde_json::json!({
                "t": t,
                "position": s.position.as_slice(),
                "velocity": s.velocity.as_slice(),
                "quaternion": q,
                "body_rates": s.body_rates.as_slice(),
            });
            writeln!(out, "{line}")?;
        } else {
            let mut line = format!("{t}");
            for v in s
                .position
                .iter()
                .chain(s.velocity.iter())
                .chain(q.iter())
                .chain(s.body_rates.iter())
            {
                let _ = write!(line, ",{v}");
            }
            writeln!(out, "{line}")?;
        }
    }
    out.flush()?;
    Ok(())
}

fn bench(
    quick: bool,
    airframe: Option<PathBuf>,
    train: bool,
    flight: bool,
    repo: &Path,
) -> Result<()> {
    let path = airframe.unwrap_or_else(|| repo.join("params/airframes/quad_x.toml"));
    let airframe = Airframe::load(&path)?;
    let opts = if quick {
        PlantBenchOptions::quick()
    } else {
        PlantBenchOptions::full()
    };
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: debug build; measure with `cargo run --release -p wrenchpilot-sitl -- bench`"
        );
    }
    let mut rows = plant_rows(&airframe, &opts)?;
    let qp_opts = if quick {
        QpBenchOptions::quick()
    } else {
        QpBenchOptions::full()
    };
    let shipped = repo.join("params/airframes");
    for (name, target) in [("quad_x", None), ("hex_x", Some(100.0))] {
        let af = Airframe::load(&shipped.join(format!("{name}.toml")))?;
        rows.extend(qp_rows(&af, &qp_opts, target)?);
    }
    rows.extend(wrenchpilot_sitl::nn::bench_rows());
    let quad = Airframe::load(&shipped.join("quad_x.toml"))?;
    let models = repo.join("models/quad_x");
    rows.extend(
        wrenchpilot_sitl::bench::runtime_rows(&quad, &models).map_err(|e| anyhow::anyhow!(e))?,
    );
    if flight {
        let realtime_s = if quick { 10.0 } else { 60.0 };
        let hover_seeds = if quick { 6 } else { 24 };
        eprintln!(
            "flying the daemon against the vehicle ({realtime_s:.0} s real time + lockstep flights, {hover_seeds} hovers per heading) …"
        );
        rows.extend(wrenchpilot_sitl::fly::bench::flight_rows(
            repo,
            realtime_s,
            hover_seeds,
        )?);
    }
    if train {
        let seeds = wrenchpilot_sitl::train::ppo::BENCH_SEEDS;
        eprintln!(
            "training quad_x from scratch to 95 % deterministic success, seeds {seeds:?} (about 20–60 s each) …"
        );
        let bar = ProgressBar::new_spinner();
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} {spinner} {msg}").expect("template"),
        );
        let mut det = f64::NAN;
        rows.extend(wrenchpilot_sitl::train::ppo::train_rows(
            repo,
            1024,
            30_000_000,
            &seeds,
            |seed, p| {
                if p.det_success.is_finite() {
                    det = p.det_success;
                }
                bar.set_message(format!(
                    "seed {seed}: {:.1} M interactions, success {:.0} % (deterministic {:.0} %)",
                    p.env_steps as f64 / 1e6,
                    100.0 * p.success_rate,
                    100.0 * det
                ));
                bar.tick();
            },
        )?);
        bar.finish_and_clear();
    }
    wrenchpilot::outln!(
        "# medians over {} repeats; plant: high fidelity (given inertia, motor lag), sensor noise not drawn in step",
        opts.repeats
    );
    {
        use std::io::Write as _;
        write!(std::io::stdout().lock(), "{}", format_table(&rows)).context("writing to stdout")?;
    }
    Ok(())
}

fn bench_soak(minutes: f64, out: &Path, repo: &Path) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: debug build; run with `cargo run --release -p wrenchpilot-sitl -- bench --soak`"
        );
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} {spinner} {msg}").expect("template"),
    );
    bar.set_message(format!(
        "soak: {minutes} simulated minutes of Lissajous, swapping models, recording …"
    ));
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let r =
        wrenchpilot_sitl::fly::soak::soak(repo, minutes, std::time::Duration::from_secs(7), out)?;
    bar.finish_and_clear();
    std::fs::create_dir_all(out)?;
    let toml = toml::to_string(&r)?;
    std::fs::write(out.join("soak.toml"), &toml)?;
    {
        use std::io::Write as _;
        write!(std::io::stdout().lock(), "{toml}").context("writing to stdout")?;
    }
    wrenchpilot::outln!("wrote {}", out.join("soak.toml").display());
    Ok(())
}

fn bench_reliability(out: &Path, repo: &Path) -> Result<()> {
    use wrenchpilot_sitl::fly::reliability::{csv_rows, format_rows, reliability_rows};
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: debug build; run with `cargo run --release -p wrenchpilot-sitl -- bench --reliability`"
        );
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} {spinner} {msg}").expect("template"),
    );
    bar.set_message(
        "link faults in real time, vehicle faults, the pilot, broken bundles, a cut record …",
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let rows = reliability_rows(repo)?;
    bar.finish_and_clear();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let md = format_rows(&rows);
    std::fs::write(out.join("reliability.csv"), csv_rows(&rows))?;
    std::fs::write(out.join("reliability.md"), &md)?;
    {
        use std::io::Write as _;
        write!(std::io::stdout().lock(), "{md}").context("writing to stdout")?;
    }
    let failed = rows.iter().filter(|r| !r.ok).count();
    wrenchpilot::outln!(
        "{} cases, {} not as required; wrote {} and {}",
        rows.len(),
        failed,
        out.join("reliability.csv").display(),
        out.join("reliability.md").display()
    );
    if failed > 0 {
        anyhow::bail!("{failed} reliability case(s) not as required");
    }
    Ok(())
}

fn train_alloc_options(args: &TrainAllocArgs) -> Result<TrainAllocOptions> {
    let mut opts =
        TrainAllocOptions::defaults(args.airframe.clone(), args.constrained, args.out.clone());
    if let Some(s) = args.samples {
        opts.samples = s;
    }
    if let Some(e) = args.epochs {
        opts.supervised.epochs = e;
    }
    opts.eval_samples = args.eval_samples;
    opts.seed = args.seed;
    opts.linear_fit = match args.fit.as_str() {
        "least-squares" => LinearFit::LeastSquares,
        "adam" => LinearFit::Adam,
        other => bail!("--fit must be least-squares or adam, got `{other}`"),
    };
    if opts.samples < 7 {
        bail!("--samples must be at least 7, got {}", opts.samples);
    }
    if opts.eval_samples == 0 {
        bail!("--eval-samples must be at least 1");
    }
    Ok(opts)
}

/// Runs one training with an epoch progress bar; returns the outcome.
fn run_training(opts: &TrainAllocOptions) -> Result<TrainAllocOutcome> {
    let epochs = opts.supervised.epochs as u64;
    let bar = ProgressBar::new(epochs);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} epochs {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(format!(
        "{} {}",
        opts.airframe
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        if opts.constrained {
            "constrained"
        } else {
            "unconstrained"
        }
    ));
    let outcome = train_allocation(
        opts,
        |line| bar.println(line),
        |r| {
            bar.set_position(r.epoch as u64);
            bar.set_message(format!(
                "mse {:.2e} val mean {:.2e} max {:.2e}",
                r.train_mse, r.validation.mean_abs, r.validation.max_abs
            ));
        },
    )
    .map_err(|e| anyhow!("{}: {e}", opts.airframe.display()))?;
    bar.finish_and_clear();
    Ok(outcome)
}

fn train_alloc(args: &TrainAllocArgs) -> Result<()> {
    let opts = train_alloc_options(args)?;
    let o = run_training(&opts)?;
    wrenchpilot::outln!(
        "{} allocation net: max |e| {:.3e}, mean |e| {:.3e} over {} fresh samples (labelling {:.1} s, training {:.1} s) -> {}",
        o.kind,
        o.accuracy.max_abs,
        o.accuracy.mean_abs,
        o.accuracy.samples,
        o.label_s,
        o.train_s,
        o.onnx.display()
    );
    Ok(())
}

fn alloc_table(args: &AllocTableArgs) -> Result<()> {
    let mut lines = vec![
        "| airframe | paper constrained (max, mean) | ours constrained | paper unconstrained (max, mean) | ours unconstrained | train s (c / u) |".to_string(),
        "|---|---|---|---|---|---|".to_string(),
    ];
    for (row, name) in TABLE_II_AIRFRAMES.iter().enumerate() {
        let (label, paper_c, paper_u) = PAPER_TABLE_II[row];
        let airframe = args.airframes.join(format!("{name}.toml"));
        let out = args.out.join(name);
        let mut unc = TrainAllocOptions::defaults(airframe.clone(), false, out.clone());
        unc.eval_samples = args.eval_samples;
        let u = run_training(&unc)?;
        let (c_text, c_time) = if args.unconstrained_only {
            ("—".to_string(), "—".to_string())
        } else {
            let mut con = TrainAllocOptions::defaults(airframe, true, out);
            con.samples = args.constrained_samples;
            con.supervised.epochs = args.epochs;
            con.eval_samples = args.eval_samples;
            let c = run_training(&con)?;
            (
                format!("{:.1e}, {:.1e}", c.accuracy.max_abs, c.accuracy.mean_abs),
                format!("{:.0}", c.label_s + c.train_s),
            )
        };
        lines.push(format!(
            "| {label} ({name}) | {:.1e}, {:.1e} | {c_text} | {:.1e}, {:.1e} | {:.1e}, {:.1e} | {c_time} / {:.1} |",
            paper_c.0,
            paper_c.1,
            paper_u.0,
            paper_u.1,
            u.accuracy.max_abs,
            u.accuracy.mean_abs,
            u.label_s + u.train_s
        ));
        wrenchpilot::outln!("{}", lines.last().expect("just pushed"));
    }
    let table = lines.join("\n") + "\n";
    let path = args.out.join("alloc_table.md");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    std::fs::write(&path, &table).with_context(|| format!("writing {}", path.display()))?;
    wrenchpilot::outln!("\n{table}\nwritten to {}", path.display());
    Ok(())
}

fn train_controller(args: &TrainArgs) -> Result<()> {
    use wrenchpilot_sitl::env::DomainRandomization;
    use wrenchpilot_sitl::train::ppo::{self, TrainOptions};
    let mut opts = TrainOptions::new(args.airframe.clone(), args.out.clone());
    opts.alloc_dir = args.alloc.clone();
    opts.constrained = args.constrained;
    opts.fidelity = args.fidelity;
    opts.observation = args.observation;
    opts.reward = args.reward.parse().map_err(|e: String| anyhow!(e))?;
    opts.reward_file = args.reward_file.clone();
    if args.fidelity == Fidelity::High {
        opts.randomization = Some(DomainRandomization {
            command_delay_max_s: args.command_delay_max * 1e-3,
            ..DomainRandomization::default()
        });
    } else if args.command_delay_max > 0.0 {
        anyhow::bail!("--command-delay-max is domain randomization: it needs --fidelity high");
    }
    opts.init_tilt = args.init_tilt_deg.map(f64::to_radians);
    opts.init_from = args.init_from.clone();
    opts.resume = args.resume.clone();
    opts.library = args.library.clone();
    opts.library_same_rotor_count = args.library_same_rotor_count;
    opts.seed = args.seed;
    opts.max_steps = args.max_steps;
    opts.target_reward = args.target_reward;
    opts.target_success = args.target_success;
    opts.past_goal_steps = args.past_goal_steps;
    opts.anneal = args.anneal;
    opts.export = args.export;
    opts.n_envs = args.n_envs;
    if let Some(path) = &args.ppo {
        opts.ppo = ppo::PpoConfig::load(path).map_err(|e| anyhow!(e))?;
    }
    if let Some(t) = args.rollout_steps {
        opts.ppo.rollout_steps = t;
    }
    if let Some(e) = args.epochs {
        opts.ppo.epochs = e;
    }
    let mut setup = ppo::setup(&opts)?;
    if let Some(sel) = &setup.selection {
        wrenchpilot::outln!(
            "jump-start from {} (m_r {:.1}; scoring the library took {} interactions, {:.1} s)",
            sel.entry,
            sel.score,
            sel.interactions,
            sel.wall_s
        );
    }
    let bar = ProgressBar::new(opts.max_steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} steps ({per_sec}) {msg}",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    let mut det = f64::NAN;
    let outcome = ppo::train(&mut setup, &opts, |p| {
        if p.det_success.is_finite() {
            det = p.det_success;
        }
        bar.set_position(p.env_steps);
        bar.set_message(format!(
            "return {:.1}  success {:.0}% (deterministic {:.0}%)  lr {:.1e}  kl {:.4}",
            p.mean_return,
            100.0 * p.success_rate,
            100.0 * det,
            p.lr_actor,
            p.kl
        ));
    })?;
    bar.finish();
    let written = ppo::write_outputs(&mut setup, &opts, &outcome)?;
    wrenchpilot::outln!(
        "stopped ({}) after {} interactions in {:.1} s: {:.0} interactions/s",
        outcome.stopped,
        outcome.env_steps,
        outcome.wall_s,
        outcome.env_steps as f64 / outcome.wall_s
    );
    if let Some(p) = outcome.last {
        wrenchpilot::outln!(
            "last iteration: mean return {:.2}, success rate {:.1}%",
            p.mean_return,
            100.0 * p.success_rate
        );
    }
    if opts.export == ppo::ExportIterate::Best {
        wrenchpilot::outln!(
            "exported the validated best of {} candidate iterate(s) and the last: see validation.csv and bundle.toml",
            outcome.candidates.len()
        );
    }
    for f in written {
        wrenchpilot::outln!("wrote {}", f.display());
    }
    Ok(())
}

fn eval_bundle(args: &EvalArgs, shipped: &Shipped) -> Result<()> {
    use wrenchpilot::policy::{BUNDLE_FILE, Bundle, BundleMeta};
    if args.duration < wrenchpilot_sitl::eval::SUCCESS_AFTER_S {
        bail!("--duration {} s: must be at least 5 s", args.duration);
    }
    let meta = BundleMeta::load(&args.bundle.join(BUNDLE_FILE))?;
    let airframe_path = shipped.or(
        &args.airframe,
        &format!("params/airframes/{}.toml", meta.airframe),
    )?;
    let airframe = Airframe::load(&airframe_path)?;
    let mut bundle = Bundle::load(&args.bundle, &airframe)?;
    let report = if args.baseline {
        wrenchpilot_sitl::eval::evaluate_baseline(
            &airframe,
            &mut bundle,
            args.fidelity,
            args.episodes,
            args.duration,
            args.seed,
        )
    } else {
        let mut config = match &args.config {
            Some(p) => wrenchpilot::daemon::DaemonConfig::load(p)?,
            None => wrenchpilot::daemon::DaemonConfig::default(),
        };
        if args.no_integral {
            config.integral_gain = 0.0;
        }
        wrenchpilot_sitl::eval::evaluate(
            &airframe,
            bundle,
            &config,
            args.fidelity,
            args.episodes,
            args.duration,
            args.seed,
        )
    }
    .map_err(|e| anyhow!(e))?;
    if let Some(path) = &args.csv {
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        wrenchpilot_sitl::eval::write_outcomes_csv(&mut out, &report.outcomes)
            .and_then(|()| std::io::Write::flush(&mut out))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        wrenchpilot::outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        wrenchpilot::outln!(
            "{} episodes of {} s, {} fidelity: success {:.1}% ({} crashes, {} guard failsafes; the guard replaced the net on {:.1}% of ticks), final error mean {:.3} m, p95 {:.3} m, settling time {:.2} s, mean final offset [{:.3}, {:.3}, {:.3}] m",
            report.episodes,
            report.duration_s,
            report.fidelity,
            100.0 * report.success_rate,
            report.crashes,
            report.failsafes,
            100.0 * report.guard_fallback_fraction,
            report.final_error_mean,
            report.final_error_p95,
            report.settling_time_mean,
            report.final_offset_mean[0],
            report.final_offset_mean[1],
            report.final_offset_mean[2]
        );
    }
    if report.success_rate < args.min_success {
        bail!(
            "{}: success {:.1}% is below --min-success {:.1}%: the bundle does not fly",
            args.bundle.display(),
            100.0 * report.success_rate,
            100.0 * args.min_success
        );
    }
    Ok(())
}

fn parse_frame(s: &str) -> Result<wrenchpilot::policy::ObservationFrame, String> {
    use wrenchpilot::policy::ObservationFrame;
    ObservationFrame::ALL
        .into_iter()
        .find(|f| f.name() == s)
        .ok_or_else(|| format!("unknown observation frame `{s}` (expected heading or world)"))
}
