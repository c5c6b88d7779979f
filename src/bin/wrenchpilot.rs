//! `wrenchpilot`: the companion-computer command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, Allocator, Method, allocator};
use wrenchpilot::check::AirframeReport;
use wrenchpilot::policy::{AllocationKind, NetAllocator};
use wrenchpilot::wrench::Wrench;

#[derive(Parser)]
#[command(
    name = "wrenchpilot",
    version,
    about = "Physics-aware neural flight control for multirotors of any rotor layout"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate an airframe and print its mass, inertia, effectiveness matrix,
    /// hover thrust, thrust-to-weight, rank and PCA box. Exit 1 if it is bad or
    /// cannot fly.
    Check {
        /// Airframe file (params/airframes/NAME.toml).
        #[arg(long)]
        airframe: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Allocate a body wrench to per-rotor thrusts.
    Allocate {
        /// Airframe file.
        #[arg(long)]
        airframe: PathBuf,
        /// Body-frame wrench FX,FY,FZ,TX,TY,TZ in N and N·m (FLU).
        #[arg(long, allow_hyphen_values = true)]
        wrench: String,
        /// qp (clarabel, bounded), qp-unbounded, qp-active-set (fast path),
        /// pinv, net (a trained allocation net; needs --models).
        #[arg(long, default_value = "qp")]
        method: Method,
        /// Model directory with allocation.{onnx,toml} (and the
        /// `_constrained` pair), for `--method net`.
        #[arg(long)]
        models: Option<PathBuf>,
        /// With `--method net`: the constrained net.
        #[arg(long)]
        constrained: bool,
        /// Print JSON: {"method", "thrusts", "achieved", "residual"}.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line.
fn one_line(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(": ")
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Check { airframe, json } => {
            let af = Airframe::load(&airframe)?;
            let report = AirframeReport::of(&af)
                .with_context(|| format!("{}: analysing the airframe", airframe.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.to_text());
            }
            if report.flyable {
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!(
                    "error: {}: airframe cannot fly: {}",
                    airframe.display(),
                    report.problems.join("; ")
                );
                Ok(ExitCode::FAILURE)
            }
        }
        Command::Allocate {
            airframe,
            wrench,
            method,
            models,
            constrained,
            json,
        } => {
            let af = Airframe::load(&airframe)?;
            let w = parse_wrench(&wrench)?;
            let mut alloc: Box<dyn Allocator> = match (method, models) {
                (Method::Net, Some(dir)) => {
                    let kind = if constrained {
                        AllocationKind::Constrained
                    } else {
                        AllocationKind::Unconstrained
                    };
                    Box::new(NetAllocator::load(&dir, kind, &af)?)
                }
                (Method::Net, None) => bail!("--method net needs --models DIR"),
                (other, Some(_)) => bail!("--models is only used with --method net, not {other}"),
                (other, None) => allocator(other, AllocationProblem::from_airframe(&af))?,
            };
            let a = alloc.allocate(&w)?;
            if json {
                let out = serde_json::json!({
                    "method": method.name(),
                    "thrusts": a.thrusts,
                    "achieved": a.achieved.to_array(),
                    "residual": a.unallocated.to_array(),
                });
                println!("{out}");
            } else {
                println!("method    {method}");
                println!("thrusts   {:?} N", a.thrusts);
                println!("achieved  {:?}", a.achieved.to_array());
                println!("residual  {:?}", a.unallocated.to_array());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn parse_wrench(text: &str) -> Result<Wrench> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        bail!(
            "--wrench needs 6 comma-separated values FX,FY,FZ,TX,TY,TZ, got {} in `{text}`",
            parts.len()
        );
    }
    let mut values = [0.0; 6];
    for (k, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .with_context(|| format!("--wrench component {} (`{p}`) is not a number", k + 1))?;
        if !v.is_finite() {
            bail!("--wrench component {} is not finite ({v})", k + 1);
        }
        values[k] = v;
    }
    Ok(Wrench::from_array(values))
}
