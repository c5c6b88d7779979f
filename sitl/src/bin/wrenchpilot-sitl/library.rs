//! `wrenchpilot-sitl library …`: the policy library's verbs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::Flyability;
use wrenchpilot_sitl::library::{
    BuildProgress, BuildSettings, EntryProgress, EntrySettings, Sampler, SamplingConfig,
    SlurmOptions, SlurmProgress, airframe_toml, build_library, build_library_slurm, train_entry,
};

#[derive(clap::Subcommand, Debug)]
pub enum LibraryCommand {
    /// Sample airframes of a family (paper §IV-A): COUNT base airframes in
    /// the cone stumps around the nominal arms, each with NEIGHBOURS close
    /// neighbours; writes one airframe TOML per sample, samples.csv and
    /// sampling-report.toml (rejections by reason) to --out.
    Sample(SampleArgs),
    /// Train one library entry from scratch (low fidelity, position-only
    /// reward, unconstrained allocation net fitted exactly) once per seed
    /// into --out: the airframe, its allocation net, per seed the
    /// checkpoint (actor, critic, Adam states) and learning curve, and
    /// entry.toml (interactions to the goal per seed, learned or
    /// discarded). Idempotent: finished seeds and entries are kept.
    TrainEntry(TrainEntryArgs),
    /// Build (or resume) a library: sample COUNT base airframes with
    /// NEIGHBOURS neighbours per family and train each as an entry;
    /// writes DIR/library.toml (the index), DIR/airframes/, DIR/entries/.
    Build(BuildArgs),
    /// Rank a library's learned entries for a new airframe by a similarity
    /// measure (paper §III-C): r (the entry's policy flown on the new
    /// airframe through its own allocation net: mean return, higher is
    /// better), wd (Wasserstein distance of the admissible acceleration
    /// sets) or c (distance of the parameter vectors, same rotor count);
    /// prints the ranking and what scoring cost (interactions, wall time).
    Select(SelectArgs),
    /// The paper's Fig. 7 experiment: train each held-out airframe from
    /// scratch and jump-started four ways (full: best m_r over the library;
    /// sparse: over base airframes only; cross: over the other rotor count;
    /// random: a random learned entry), once per seed, to the same goal;
    /// writes runs.csv and savings.csv (median and quartiles of the
    /// interactions saved, scoring counted against them) to --out.
    Savings(SavingsArgs),
    /// The paper's Table I: retrain library entries, each from --pairs
    /// other entries of its rotor count (drawn with --seed), and report the
    /// Spearman |ρ| of m_c, m_wd and m_r with the interactions saved at
    /// several goal levels, with permutation p-values; writes pairs.csv and
    /// correlation.csv to --out.
    Correlate(CorrelateArgs),
    /// The paper's evaluation in one command: build a library into
    /// DIR/library, then the savings experiment (Fig. 7) and the
    /// correlation (Table I) on it, their CSVs and plots into DIR. The
    /// default sizes are the shipped library's (about 50 minutes on 2
    /// cores); --quick runs the same structure small. Resumable: finished
    /// entries are kept.
    Paper(PaperArgs),
}

/// Sizes of `library paper`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PaperSizes {
    count: usize,
    neighbours: usize,
    entry_seeds: usize,
    entry_steps: u64,
    savings_seeds: usize,
    savings_steps: u64,
    pairs: usize,
    pair_steps: u64,
}

impl PaperSizes {
    /// The shipped library and its committed results (`results/library`).
    const DEFAULT: PaperSizes = PaperSizes {
        count: 3,
        neighbours: 1,
        entry_seeds: 1,
        entry_steps: 20_000_000,
        savings_seeds: 3,
        savings_steps: 20_000_000,
        pairs: 3,
        pair_steps: 10_000_000,
    };
    /// One base airframe and two neighbours per family (three entries, so
    /// that each rotor count has the three pairs a rank correlation
    /// needs), one seed, budgets of 6 M interactions (the shipped entries
    /// took 3.4–10.5 M).
    const QUICK: PaperSizes = PaperSizes {
        count: 1,
        neighbours: 2,
        entry_seeds: 1,
        entry_steps: 6_000_000,
        savings_seeds: 1,
        savings_steps: 6_000_000,
        pairs: 1,
        pair_steps: 6_000_000,
    };
}

#[derive(clap::Args, Debug)]
pub struct PaperArgs {
    /// The small sizes (1 base airframe + 2 neighbours per family, 1 seed,
    /// 1 pair per entry, 6 M interactions per run) instead of the shipped
    /// library's (3 + 1 per family, 3 savings seeds, 3 pairs per entry,
    /// 20 M per entry, 10 M per pair).
    #[arg(long)]
    quick: bool,
    /// Interactions at most per training run, overriding the sizes'.
    #[arg(long, value_parser = wrenchpilot::arg_range::count(1_000, 10_000_000_000))]
    max_steps: Option<u64>,
    /// Sampling settings.
    #[arg(long, default_value = "params/sampling.toml")]
    sampling: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "results/paper")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct CorrelateArgs {
    /// Library directory.
    #[arg(long, default_value = "models/library")]
    library: PathBuf,
    /// Source entries per retrained entry.
    #[arg(long, default_value_t = 3, value_parser = wrenchpilot::arg_range::size(1, 1000))]
    pairs: usize,
    /// Seed of the pairing and the retraining seeds.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Interactions at most per retraining (default: the library's own
    /// budget); a retraining that does not reach a goal within it is
    /// counted as having spent all of it.
    #[arg(long, value_parser = wrenchpilot::arg_range::count(1_000, 10_000_000_000))]
    max_steps: Option<u64>,
    /// Output directory.
    #[arg(long, default_value = "results/library")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct SavingsArgs {
    /// Library directory.
    #[arg(long, default_value = "models/library")]
    library: PathBuf,
    /// Held-out airframe files, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "params/airframes/quad_random.toml,params/airframes/hex_random.toml"
    )]
    airframes: Vec<PathBuf>,
    /// Variants, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "full,sparse,cross,random,all"
    )]
    variants: Vec<wrenchpilot_sitl::library::Variant>,
    #[command(flatten)]
    training: EntryArgs,
    /// Output directory (each airframe's allocation net under it, the CSVs
    /// and savings.png in it).
    #[arg(long, default_value = "results/library")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct SelectArgs {
    /// Library directory (from `library build`).
    #[arg(long)]
    library: PathBuf,
    /// The new airframe.
    #[arg(long)]
    airframe: PathBuf,
    /// Its allocation nets' directory (default: models/NAME); m_r flies
    /// through the unconstrained one.
    #[arg(long)]
    alloc: Option<PathBuf>,
    /// The measure.
    #[arg(long, value_enum, default_value = "r")]
    measure: wrenchpilot_sitl::library::Measure,
    /// Environments m_r flies each finalist's policy in (fixed seeded
    /// initial states; what `train --library` and `library savings` use is
    /// the default).
    #[arg(long, default_value_t = wrenchpilot_sitl::library::M_R_ENVS,
          value_parser = wrenchpilot::arg_range::size(1, 65_536))]
    envs: usize,
    /// Environments of m_r's screening flight of every entry, before the
    /// best `--finalists` are flown in `--envs` (0: no screening, every
    /// entry in `--envs`). Screening happens only where it flies fewer
    /// episodes than no screening (not for `wd` or `c`).
    #[arg(long, default_value_t = wrenchpilot_sitl::library::M_R_SCREEN_ENVS,
          value_parser = wrenchpilot::arg_range::size(0, 65_536))]
    screen_envs: usize,
    /// Entries flown in `--envs` after screening.
    #[arg(long, default_value_t = wrenchpilot_sitl::library::M_R_FINALISTS,
          value_parser = wrenchpilot::arg_range::size(1, 1_000_000))]
    finalists: usize,
    /// Score only the entries with this many rotors.
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 64))]
    rotors: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
pub struct BuildArgs {
    /// Sampling settings.
    #[arg(long, default_value = "params/sampling.toml")]
    sampling: PathBuf,
    /// Families, comma-separated.
    #[arg(long, default_value = "quad,hex")]
    families: String,
    /// Base airframes per family.
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    count: usize,
    /// Close neighbours per base airframe.
    #[arg(long, default_value_t = 3, value_parser = wrenchpilot::arg_range::size(0, 1000))]
    neighbours: usize,
    /// Sampling seed.
    #[arg(long, default_value_t = 1)]
    sampling_seed: u64,
    #[command(flatten)]
    training: EntryArgs,
    /// Library directory.
    #[arg(long)]
    out: PathBuf,
    /// Train the entries as one Slurm job array (sbatch --wait) instead of
    /// here, one after the other; --out must be on a file system every
    /// node sees.
    #[arg(long)]
    slurm: bool,
    /// The job-array script (with --slurm).
    #[arg(long, default_value = "scripts/slurm/library-entry.sbatch")]
    slurm_script: PathBuf,
    /// The sbatch program (with --slurm).
    #[arg(long, default_value = "sbatch")]
    sbatch: PathBuf,
    /// More sbatch arguments, space-separated (with --slurm), e.g.
    /// "--partition=gpu --time=04:00:00 --cpus-per-task=8".
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    sbatch_args: String,
}

#[derive(clap::Args, Debug)]
pub struct TrainEntryArgs {
    /// Airframe file.
    #[arg(long)]
    airframe: PathBuf,
    /// Entry directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    training: EntryArgs,
}

/// How each entry is trained (`train-entry` and `build`).
#[derive(clap::Args, Debug)]
pub struct EntryArgs {
    /// Training seeds per entry (0..N).
    #[arg(long, default_value_t = 3, value_parser = wrenchpilot::arg_range::size(1, 100))]
    seeds: usize,
    /// Interactions at most per training run.
    #[arg(long, default_value_t = 20_000_000, value_parser = wrenchpilot::arg_range::count(1_000, 10_000_000_000))]
    max_steps: u64,
    /// The goal: deterministic success a run stops at.
    #[arg(long, default_value_t = 0.95, value_parser = wrenchpilot::arg_range::real(0.01, 1.0))]
    target_success: f64,
    /// Interactions each entry's run trains on past the goal, ending with
    /// its best iterate from the goal on (0: stop at the goal; the runs of
    /// `savings` and `correlate` measure and always stop at it).
    #[arg(long, default_value_t = EntrySettings::library().past_goal_steps, value_parser = wrenchpilot::arg_range::count(0, 10_000_000_000))]
    past_goal_steps: u64,
    /// Environments.
    #[arg(long, default_value_t = 1024, value_parser = wrenchpilot::arg_range::size(1, 4096))]
    n_envs: usize,
    /// Labelled wrenches the allocation net is fitted on.
    #[arg(long, default_value_t = EntrySettings::library().alloc_samples, value_parser = wrenchpilot::arg_range::size(100, 10_000_000))]
    alloc_samples: usize,
}

impl EntryArgs {
    fn settings(&self) -> EntrySettings {
        EntrySettings {
            seeds: (0..self.seeds as u64).collect(),
            max_steps: self.max_steps,
            target_success: self.target_success,
            past_goal_steps: self.past_goal_steps,
            n_envs: self.n_envs,
            alloc_samples: self.alloc_samples,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct SampleArgs {
    /// Sampling settings.
    #[arg(long, default_value = "params/sampling.toml")]
    sampling: PathBuf,
    /// Family (a [family.NAME] of the settings: quad, hex).
    #[arg(long)]
    family: String,
    /// Base airframes.
    #[arg(long, value_parser = wrenchpilot::arg_range::size(1, 100_000))]
    count: usize,
    /// Close neighbours per base airframe.
    #[arg(long, default_value_t = 3, value_parser = wrenchpilot::arg_range::size(0, 1000))]
    neighbours: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created; existing sample files are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Name the one airframe written NAME (with `--count 1 --neighbours
    /// 0`) instead of FAMILY_sSEED_000: how Table II's `quad_random` was
    /// made. The draws do not depend on the name. Only the airframe file is written (no samples.csv or
    /// sampling-report.toml beside it; the rejections are printed), so OUT
    /// can be params/airframes.
    #[arg(long)]
    name: Option<String>,
}

/// Iterations between progress lines when the bar is hidden.
const PLAIN_EVERY: u64 = 10;

/// A line above the progress bar, or on stderr when the bar is hidden (no
/// terminal: a Slurm log, a pipe), so a log keeps what a terminal shows.
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

pub fn library_cmd(cmd: &LibraryCommand, repo: &Path) -> Result<()> {
    match cmd {
        LibraryCommand::Sample(args) => sample_cmd(args, repo),
        LibraryCommand::TrainEntry(args) => train_entry_cmd(args),
        LibraryCommand::Build(args) => build_cmd(args, repo),
        LibraryCommand::Select(args) => select_cmd(args, repo),
        LibraryCommand::Savings(args) => savings_cmd(args),
        LibraryCommand::Correlate(args) => correlate_cmd(args),
        LibraryCommand::Paper(args) => paper_cmd(args, repo),
    }
}

fn paper_cmd(args: &PaperArgs, repo: &Path) -> Result<()> {
    let sizes = if args.quick {
        PaperSizes::QUICK
    } else {
        PaperSizes::DEFAULT
    };
    let budget = |steps: u64| args.max_steps.unwrap_or(steps);
    let training = |seeds: usize, steps: u64| EntryArgs {
        seeds,
        max_steps: budget(steps),
        target_success: 0.95,
        // The quick run keeps to its few minutes.
        past_goal_steps: if args.quick {
            1_000_000
        } else {
            EntrySettings::library().past_goal_steps
        },
        n_envs: 1024,
        alloc_samples: EntrySettings::library().alloc_samples,
    };
    let library = args.out.join("library");
    let start = std::time::Instant::now();
    eprintln!("library paper: 1/3 building {}", library.display());
    build_cmd(
        &BuildArgs {
            sampling: args.sampling.clone(),
            families: "quad,hex".into(),
            count: sizes.count,
            neighbours: sizes.neighbours,
            sampling_seed: 1,
            training: training(sizes.entry_seeds, sizes.entry_steps),
            out: library.clone(),
            slurm: false,
            slurm_script: PathBuf::new(),
            sbatch: PathBuf::new(),
            sbatch_args: String::new(),
        },
        repo,
    )?;
    eprintln!(
        "library paper: 2/3 savings on the held-out airframes ({:.0} s so far)",
        start.elapsed().as_secs_f64()
    );
    savings_cmd(&SavingsArgs {
        library: library.clone(),
        airframes: ["quad_random", "hex_random"]
            .iter()
            .map(|n| repo.join(format!("params/airframes/{n}.toml")))
            .collect(),
        variants: <wrenchpilot_sitl::library::Variant as clap::ValueEnum>::value_variants()
            .to_vec(),
        training: training(sizes.savings_seeds, sizes.savings_steps),
        out: args.out.clone(),
    })?;
    eprintln!(
        "library paper: 3/3 correlation of the measures ({:.0} s so far)",
        start.elapsed().as_secs_f64()
    );
    correlate_cmd(&CorrelateArgs {
        library,
        pairs: sizes.pairs,
        seed: 1,
        max_steps: Some(budget(sizes.pair_steps)),
        out: args.out.clone(),
    })?;
    println!(
        "library paper: done in {:.0} s; results in {}",
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

fn correlate_cmd(args: &CorrelateArgs) -> Result<()> {
    use wrenchpilot_sitl::library::{
        CorrelateProgress, GOALS, correlate_runs, correlation_rows, write_correlation,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} pairs {msg}")
            .expect("template"),
    );
    let runs = correlate_runs(
        &args.library,
        args.pairs,
        args.seed,
        args.max_steps,
        &args.out.join("pairs"),
        |p| match p {
            CorrelateProgress::Run(k, n, target, source) => {
                bar.set_length(n as u64);
                bar.set_position(k as u64);
                bar.set_message(format!("{target} from {source}"));
            }
            CorrelateProgress::Done(r) => say(
                &bar,
                format!(
                    "{} from {}: m_c {:.3}, m_wd {:.3}, m_r {:.1}; saved {}",
                    r.target,
                    r.source,
                    r.m_c,
                    r.m_wd,
                    r.m_r,
                    GOALS
                        .iter()
                        .zip(&r.saved)
                        .map(|(g, s)| format!("{:.2} M at {g}", s / 1e6))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ),
        },
    )?;
    bar.finish_and_clear();
    let rows = correlation_rows(&runs);
    let written = write_correlation(&args.out, &runs, &rows)
        .with_context(|| format!("writing to {}", args.out.display()))?;
    println!("measure rotors goal  rho     p      pairs");
    for r in &rows {
        println!(
            "{:<7} {:>6} {:>4.2} {:>+6.3} {:>6.4} {}",
            r.measure, r.rotors, r.goal, r.rho, r.p_value, r.pairs
        );
    }
    for f in written {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn savings_cmd(args: &SavingsArgs) -> Result<()> {
    use wrenchpilot_sitl::library::{
        SavingsProgress, SavingsSettings, plot_savings, savings, summarize, write_savings,
    };
    let settings = SavingsSettings {
        airframes: args.airframes.clone(),
        variants: args.variants.clone(),
        training: args.training.settings(),
    };
    let total =
        settings.airframes.len() * settings.training.seeds.len() * (1 + settings.variants.len());
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
            .expect("template"),
    );
    let runs = savings(&args.library, &settings, &args.out, |p| match p {
        SavingsProgress::Run(k, _, name, variant, seed) => {
            bar.set_position(k as u64);
            bar.set_message(format!("{name} {variant} seed {seed}"));
        }
        SavingsProgress::Skipped(name, variant, seed, why) => say(
            &bar,
            format!("{name} {variant} seed {seed}: skipped, {why}"),
        ),
        SavingsProgress::Done(r) => say(
            &bar,
            format!(
                "{} {} seed {}: {} interactions to the goal{}",
                r.airframe,
                r.variant,
                r.seed,
                r.interactions_to_goal
                    .map_or("not reached".into(), |n| n.to_string()),
                if r.entry.is_empty() {
                    String::new()
                } else {
                    format!(" (from {}, scoring {})", r.entry, r.scoring_interactions)
                }
            ),
        ),
    })?;
    bar.finish_and_clear();
    let rows = summarize(&runs, settings.training.max_steps);
    let mut written = write_savings(&args.out, &runs, &rows)
        .with_context(|| format!("writing to {}", args.out.display()))?;
    let png = args.out.join("savings.png");
    plot_savings(&png, &runs)?;
    written.push(png);
    println!("rotors variant  saved median (p25–p75) over runs");
    for r in &rows {
        println!(
            "{:>6} {:<8} {:>5.1} % ({:.1}–{:.1} %) over {}",
            r.rotors,
            r.variant,
            100.0 * r.savings_median,
            100.0 * r.savings_p25,
            100.0 * r.savings_p75,
            r.runs
        );
    }
    for f in written {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn select_cmd(args: &SelectArgs, repo: &Path) -> Result<()> {
    let airframe = Airframe::load(&args.airframe)?;
    let alloc = args
        .alloc
        .clone()
        .unwrap_or_else(|| repo.join("models").join(&airframe.name));
    let spinner = ProgressBar::new_spinner();
    spinner.set_message(format!(
        "scoring {} by m_{}",
        args.library.display(),
        args.measure.name()
    ));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let ranking = wrenchpilot_sitl::library::RankingSettings {
        m_r: wrenchpilot_sitl::library::RewardMeasureSettings {
            n_envs: args.envs,
            ..Default::default()
        },
        screen_envs: args.screen_envs,
        finalists: args.finalists,
    };
    let selection = wrenchpilot_sitl::library::select_among(
        &args.library,
        &airframe,
        &alloc,
        args.measure,
        &ranking,
        &|row| args.rotors.is_none_or(|n| row.rotors == n),
    )
    .with_context(|| match args.rotors {
        Some(n) => format!(
            "selecting for {} among the entries with {n} rotors (--rotors)",
            args.airframe.display()
        ),
        None => format!("selecting for {}", args.airframe.display()),
    })?;
    spinner.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&selection)?);
        return Ok(());
    }
    let mut out = String::new();
    writeln!(
        out,
        "m_{} for {} ({}; {}): {} interactions, {:.2} s",
        selection.measure,
        airframe.name,
        args.library.display(),
        if args.measure.higher_is_better() {
            "higher is more similar"
        } else {
            "lower is more similar"
        },
        selection.interactions,
        selection.wall_s
    )?;
    for (k, r) in selection.ranking.iter().enumerate() {
        let envs = r
            .envs
            .map_or(String::new(), |n| format!("  ({n} environments)"));
        writeln!(
            out,
            "{:>3}. {:<24} {} rotors  {:>12.4}  seed {}{envs}",
            k + 1,
            r.entry,
            r.rotors,
            r.score,
            r.seed
        )?;
    }
    for (name, why) in &selection.skipped {
        writeln!(out, "     {name}: skipped, {why}")?;
    }
    print!("{out}");
    Ok(())
}

fn sample_cmd(args: &SampleArgs, repo: &Path) -> Result<()> {
    let config = SamplingConfig::load(&args.sampling, repo)?;
    let sampler = Sampler::new(&config, &args.family)?;
    if args.name.is_some() && (args.count != 1 || args.neighbours != 0) {
        anyhow::bail!(
            "--name names one airframe: give it with --count 1 --neighbours 0 (have --count {} --neighbours {})",
            args.count,
            args.neighbours
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let command = format!(
        "wrenchpilot-sitl library sample --sampling {} --family {} --count {} --neighbours {} --seed {} --out {}{}",
        args.sampling.display(),
        args.family,
        args.count,
        args.neighbours,
        args.seed,
        args.out.display(),
        args.name
            .as_ref()
            .map_or(String::new(), |n| format!(" --name {n}"))
    );
    let purpose = if args.name.is_some() {
        "from the policy library's distribution"
    } else {
        "for the policy library"
    };
    let bar = ProgressBar::new(args.count as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} base airframes {msg}",
        )
        .expect("template"),
    );
    let mut csv = String::from(
        "name,base,neighbour,attempts,mean_arm_m,max_tilt_deg,hover_margin,thrust_to_weight\n",
    );
    let mut rejected = std::collections::BTreeMap::<String, u64>::new();
    let mut written = 0usize;
    // One base (and its neighbours) at a time: the bar moves, and each
    // base's draws do not depend on the others'.
    for k in 0..args.count {
        let mut set = sampler.sample_one(k, args.neighbours, args.seed)?;
        if let Some(name) = &args.name {
            for s in &mut set.samples {
                s.params.name.clone_from(name);
            }
        }
        for (r, n) in &set.rejected {
            *rejected.entry(r.clone()).or_default() += n;
        }
        for s in &set.samples {
            let which = match s.neighbour {
                None => format!("base {}", s.base),
                Some(j) => format!("neighbour {j} of base {}", s.base),
            };
            let header = format!(
                "# Sampled {purpose} (sitl/src/library/sampling.rs):\n# {command}\n# {which}, accepted at draw {}. Inertia omitted: the point-mass model.\n",
                s.attempts
            );
            let text = airframe_toml(&s.params, &header);
            let path = args.out.join(format!("{}.toml", s.params.name));
            std::fs::write(&path, &text)
                .with_context(|| format!("cannot write {}", path.display()))?;
            let af = Airframe::from_toml_str(&text, &path)?;
            let fly = Flyability::of(&af)?;
            let mean_arm =
                af.rotors.iter().map(|r| r.position.norm()).sum::<f64>() / af.rotor_count() as f64;
            let max_tilt = af
                .rotors
                .iter()
                .map(|r| r.axis.z.clamp(-1.0, 1.0).acos().to_degrees())
                .fold(0.0, f64::max);
            let _ = writeln!(
                csv,
                "{},{},{},{},{mean_arm:.4},{max_tilt:.2},{:.4},{:.3}",
                af.name,
                s.base,
                s.neighbour.map_or(String::new(), |j| j.to_string()),
                s.attempts,
                fly.hover_margin,
                fly.thrust_to_weight
            );
            written += 1;
        }
        bar.set_message(format!("({written} files)"));
        bar.inc(1);
    }
    bar.finish();
    if args.name.is_none() {
        std::fs::write(args.out.join("samples.csv"), &csv)?;
        let mut report = format!(
            "# {command}\nfamily = \"{}\"\nbases = {}\nneighbours = {}\nseed = {}\nsamples = {written}\n\n[rejected]\n",
            args.family, args.count, args.neighbours, args.seed
        );
        for (r, n) in &rejected {
            let _ = writeln!(report, "{r} = {n}");
        }
        std::fs::write(args.out.join("sampling-report.toml"), &report)?;
    }
    wrenchpilot::outln!(
        "{written} airframes of family {} in {} (rejected draws: {})",
        args.family,
        args.out.display(),
        if rejected.is_empty() {
            "none".to_string()
        } else {
            rejected
                .iter()
                .map(|(r, n)| format!("{r} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    Ok(())
}

fn train_entry_cmd(args: &TrainEntryArgs) -> Result<()> {
    let settings = args.training.settings();
    let bar = ProgressBar::new(args.training.max_steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} interactions {msg}",
        )
        .expect("template"),
    );
    let record = train_entry(&args.airframe, &args.out, &settings, |p| match p {
        EntryProgress::SeedDone(s) => say(&bar, format!("seed {}: done before", s.seed)),
        EntryProgress::Iteration(seed, p) => {
            let det = if p.det_success.is_finite() {
                format!("deterministic {:.0}%", 100.0 * p.det_success)
            } else {
                "deterministic not flown yet".into()
            };
            let msg = format!(
                "seed {seed}: success {:.0}% ({det})",
                100.0 * p.success_rate
            );
            // Without a terminal (a Slurm log, a pipe) the bar is hidden:
            // a line every PLAIN_EVERY iterations instead.
            if bar.is_hidden() && p.iteration % PLAIN_EVERY == 0 {
                eprintln!("{} interactions, {msg}", p.env_steps);
            }
            bar.set_position(p.env_steps);
            bar.set_message(msg);
        }
    })?;
    bar.finish_and_clear();
    for s in &record.seeds {
        wrenchpilot::outln!(
            "seed {}: {} after {} interactions ({})",
            s.seed,
            match s.interactions_to_goal {
                Some(n) => format!("goal met at {n} interactions"),
                None => "goal not met".to_string(),
            },
            s.interactions,
            s.stopped
        );
    }
    wrenchpilot::outln!(
        "{}: {} ({}), {}",
        record.airframe,
        record.status,
        args.out
            .join(wrenchpilot_sitl::library::ENTRY_FILE)
            .display(),
        match record.median_interactions() {
            Some(n) => format!("median {n} interactions to the goal"),
            None => "most seeds did not meet the goal".into(),
        }
    );
    Ok(())
}

fn build_cmd(args: &BuildArgs, repo: &Path) -> Result<()> {
    let config = SamplingConfig::load(&args.sampling, repo)?;
    let settings = BuildSettings {
        families: args
            .families
            .split(',')
            .map(|f| f.trim().to_string())
            .collect(),
        count: args.count,
        neighbours: args.neighbours,
        sampling_seed: args.sampling_seed,
        entry: args.training.settings(),
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} entries {msg}")
            .expect("template"),
    );
    let index = if args.slurm {
        let options = SlurmOptions {
            sbatch: args.sbatch.clone(),
            // A relative script path that is not under the working directory
            // is the repository's.
            script: if args.slurm_script.is_relative() && !args.slurm_script.exists() {
                repo.join(&args.slurm_script)
            } else {
                args.slurm_script.clone()
            },
            binary: std::env::current_exe().context("finding this program's binary")?,
            sbatch_args: args
                .sbatch_args
                .split_whitespace()
                .map(String::from)
                .collect(),
            poll: std::time::Duration::from_secs(5),
        };
        build_library_slurm(&config, &settings, &args.out, &options, |p| match p {
            SlurmProgress::Submitted(job, tasks) => {
                say(&bar, format!("submitted job array {job} ({tasks} tasks)"));
            }
            SlurmProgress::Finished(done, total) => {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
                bar.set_message("on slurm");
            }
        })?
    } else {
        build_library(&config, &settings, &args.out, |p| match p {
            BuildProgress::Entry(k, total, name) => {
                if bar.is_hidden() {
                    eprintln!("entry {} of {total}: {name}", k + 1);
                }
                bar.set_length(total as u64);
                bar.set_position(k as u64);
                bar.set_message(name.to_string());
            }
            BuildProgress::Training(EntryProgress::Iteration(seed, p)) => {
                let msg = format!(
                    "seed {seed}: {} interactions, deterministic success {:.0}%",
                    p.env_steps,
                    100.0 * p.det_success
                );
                if bar.is_hidden() && p.iteration % PLAIN_EVERY == 0 {
                    eprintln!("{msg}");
                }
                bar.set_message(msg);
            }
            BuildProgress::Training(EntryProgress::SeedDone(_)) => {}
        })?
    };
    bar.finish_and_clear();
    let learned = index
        .entries
        .iter()
        .filter(|e| e.status == "learned")
        .count();
    wrenchpilot::outln!(
        "{} entries ({learned} learned, {} discarded) in {}",
        index.entries.len(),
        index.entries.len() - learned,
        args.out
            .join(wrenchpilot_sitl::library::LIBRARY_FILE)
            .display()
    );
    Ok(())
}
