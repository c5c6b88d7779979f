//! A whole controller training run, as `wrenchpilot-sitl train` does it:
//! set up the environment with the airframe's frozen allocation net, train
//! until a step budget or a target, and write the checkpoint, the
//! controller, the learning curve and a model bundle.

use std::path::{Path, PathBuf};
use std::time::Instant;

use wrenchpilot::Airframe;
use wrenchpilot::daemon::IntegralAction;
use wrenchpilot::policy::{AllocationKind, LibrarySelection, NetAllocator, ObservationFrame};

use super::checkpoint::{self, CheckpointError};
use super::deterministic::{DETERMINISTIC_EVERY, PolicyEvaluator};
use super::trainer::{CurvePoint, Learner, Ppo, PpoConfig};
use crate::env::{
    DomainRandomization, EnvConfig, EnvError, FrozenAllocation, RewardKind, RewardTable,
    RewardWeights, VecEnv,
};
use crate::plant::Fidelity;

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Airframe file.
    pub airframe: PathBuf,
    /// Directory of the allocation nets (default: [`default_models_dir`]).
    pub alloc_dir: Option<PathBuf>,
    /// Use the constrained allocation net.
    pub constrained: bool,
    /// Plant fidelity.
    pub fidelity: Fidelity,
    /// Frame of the controller's observation (default `heading`).
    pub observation: ObservationFrame,
    /// Reward setting.
    pub reward: RewardKind,
    /// Reward weights file (default `params/reward.toml`).
    pub reward_file: Option<PathBuf>,
    /// Domain randomization (default: on in high fidelity).
    pub randomization: Option<DomainRandomization>,
    /// Initialize actor, critic, Adam states and statistics from this
    /// checkpoint directory (Algorithm 1); counters and curve start fresh.
    pub init_from: Option<PathBuf>,
    /// Resume this checkpoint directory exactly (counters, curve, envs).
    pub resume: Option<PathBuf>,
    /// Jump-start from this policy library (Algorithm 1): the entry whose
    /// policy earns the highest return on this airframe (`m_r`) is the
    /// `init_from`; the interactions spent scoring count as the run's
    /// first (its curve starts there, `max_steps` includes them).
    pub library: Option<PathBuf>,
    /// Score only the library's entries of the airframe's own rotor count
    /// (the paper keeps one library per rotor count). By default every
    /// entry is scored: on six held-out airframes (`results/library/held_out`,
    /// 2026-12-24) m_r over the whole library chose the same entry as over
    /// the airframe's own rotor count for every quad and saved a median 76 %
    /// of the hexes' interactions against 41 % (hex_random: m_r ranks
    /// `quad_s1_000` first, 0.32–0.49 M to the goal against 0.47–3.74 M
    /// from the best hex).
    pub library_same_rotor_count: bool,
    /// Seed.
    pub seed: u64,
    /// Stop after this many environment interactions.
    pub max_steps: u64,
    /// Stop once an iteration's mean episode return reaches this.
    pub target_reward: Option<f64>,
    /// Stop once the deterministic success measure (the mean action on
    /// fixed episodes over the full yaw circle, `PolicyEvaluator`) reaches
    /// this (0–1).
    pub target_success: Option<f64>,
    /// With `target_success`: interactions trained on after the target is
    /// first met (0: stop there). The run then keeps, of the iterates whose
    /// deterministic measure was flown from the goal on, the one with the
    /// highest success and then the lowest final error, and ends with its
    /// weights, optimizer state and statistics (the run's counters and
    /// curve kept): a policy library entry that stops the first time it
    /// meets the goal sits at its edge, and jump-starts from it spend most
    /// of their fine-tuning finishing that entry's own convergence.
    pub past_goal_steps: u64,
    /// Lower the learning rate's cap linearly from `lr_max` to 10 % of it
    /// over `max_steps` (default off: measured on hex_x in high fidelity it
    /// ended at 15 cm offset against 2.5 cm without).
    pub anneal: bool,
    /// Environments.
    pub n_envs: usize,
    /// Largest initial roll and pitch of the training's episodes, rad
    /// (`None`: the training distribution's 60°; `eval` keeps 60°).
    pub init_tilt: Option<f64>,
    /// PPO hyper-parameters.
    pub ppo: PpoConfig,
    /// Which iterate the bundle's controller is.
    pub export: ExportIterate,
    /// Output directory.
    pub out: PathBuf,
}

/// Which iterate of a run the bundle's controller (and `best_checkpoint/`)
/// is. PPO's last iterate is not its best: a quad_x run in high fidelity
/// reached 100 % success at 13 M interactions and was down to 1 % at 16 M.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportIterate {
    /// The validated best: the run keeps the learner after each new best
    /// window of [`BEST_WINDOW`] iterations by mean return (the last
    /// [`CANDIDATES`] of them) and after each new best deterministic
    /// success (the last [`DET_CANDIDATES`]); at the end each candidate and the last
    /// iterate fly [`VALIDATION_EPISODES`] episodes in the training's
    /// fidelity (seeds unlike `eval`'s) with the daemon's default integral
    /// action ([`VALIDATION_INTEGRAL`]: as it will fly), and the one with
    /// the highest success rate, then the lowest mean final error, is
    /// exported.
    Best,
    /// The learner at the end of the run.
    Last,
}

impl ExportIterate {
    /// `best` or `last`.
    pub fn name(self) -> &'static str {
        match self {
            ExportIterate::Best => "best",
            ExportIterate::Last => "last",
        }
    }
}

impl std::str::FromStr for ExportIterate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "best" => Ok(ExportIterate::Best),
            "last" => Ok(ExportIterate::Last),
            other => Err(format!("unknown iterate `{other}` (expected best or last)")),
        }
    }
}

/// Consecutive iterations whose mean return ranks an iterate (one
/// iteration's return is a mean over about a hundred episodes, noisy).
pub const BEST_WINDOW: usize = 5;

/// Most parallel environments a run may ask for.
pub const MAX_ENVS: usize = 1 << 16;

/// Candidate iterates kept for validation by window return.
pub const CANDIDATES: usize = 4;

/// Candidate iterates kept for validation by deterministic success (each
/// new best, or equal best with a lower mean final error, of the measure
/// flown every [`DETERMINISTIC_EVERY`] iterations): late PPO iterates can
/// lose the deterministic success while the return stays flat, so the
/// return alone would not keep them.
pub const DET_CANDIDATES: usize = 3;

/// Episodes each candidate flies in validation (8 s each).
pub const VALIDATION_EPISODES: usize = 1000;

/// The integral action the candidates are validated with (through the
/// daemon's guard and its failsafe rule, so that an iterate whose wrenches
/// the guard keeps replacing does not win): the daemon's
/// default. A net's own steady offset can sit at the 0.1 m success radius
/// (hex_random's is about 9 cm), which the net alone would count as
/// failure although the daemon flies it to the set-point; the training's
/// deterministic measure stays the net alone.
pub const VALIDATION_INTEGRAL: IntegralAction = wrenchpilot::daemon::DEFAULT_INTEGRAL;

/// Added to the run's seed for the validation episodes, so that they are
/// not `eval`'s (which starts at seed 0).
const VALIDATION_SEED: u64 = 0x7A11_DA7E;

/// An iterate kept for validation.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// The last point of its window.
    pub point: CurvePoint,
    /// Mean return over the window.
    pub window_return: f64,
    /// Mean success rate over the window.
    pub window_success: f64,
    /// Why it was kept: `return` (a new best window return) or
    /// `deterministic` (a new best deterministic success).
    pub kept_for: &'static str,
    /// The learner after the window.
    pub learner: Learner,
}

/// One row of `validation.csv`.
#[derive(Clone, Debug)]
pub struct Validation {
    /// Iteration of the learner.
    pub iteration: u64,
    /// Window mean return (NaN for the last iterate if it is no candidate).
    pub window_return: f64,
    /// Success rate in validation.
    pub success_rate: f64,
    /// Mean final error of the episodes that did not crash, m.
    pub final_error_mean: f64,
    /// Crashed episodes.
    pub crashes: usize,
    /// Episodes the daemon's guard failsafe would have ended.
    pub failsafes: usize,
    /// Why the learner was flown: `return`, `deterministic` or `last`.
    pub kept_for: &'static str,
}

/// Mean return and success rate over the last [`BEST_WINDOW`] points of
/// `curve`, if there are that many and all are finite.
fn window_means(curve: &[CurvePoint]) -> Option<(f64, f64)> {
    let w = curve.get(curve.len().checked_sub(BEST_WINDOW)?..)?;
    let ret = w.iter().map(|p| p.mean_return).sum::<f64>() / BEST_WINDOW as f64;
    let succ = w.iter().map(|p| p.success_rate).sum::<f64>() / BEST_WINDOW as f64;
    (ret.is_finite() && succ.is_finite()).then_some((ret, succ))
}

impl TrainOptions {
    /// Defaults for `airframe`, written to `out`.
    pub fn new(airframe: PathBuf, out: PathBuf) -> Self {
        TrainOptions {
            airframe,
            alloc_dir: None,
            constrained: false,
            fidelity: Fidelity::Low,
            observation: ObservationFrame::default(),
            reward: RewardKind::Paper,
            reward_file: None,
            randomization: None,
            init_from: None,
            library: None,
            library_same_rotor_count: false,
            resume: None,
            seed: 0,
            max_steps: 20_000_000,
            target_reward: None,
            target_success: None,
            past_goal_steps: 0,
            anneal: false,
            n_envs: 4096,
            init_tilt: None,
            ppo: PpoConfig::default(),
            export: ExportIterate::Best,
            out,
        }
    }
}

/// Why a training run failed, naming the step.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A step failed.
    #[error("{step}: {message}")]
    Step {
        /// `airframe`, `allocation net`, `reward`, …
        step: &'static str,
        /// The cause.
        message: String,
    },
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

fn step<T, E: std::fmt::Display>(step: &'static str, r: Result<T, E>) -> Result<T, TrainError> {
    r.map_err(|e| TrainError::Step {
        step,
        message: e.to_string(),
    })
}

/// The environment and learner a run starts from.
pub struct Setup {
    /// The airframe.
    pub airframe: Airframe,
    /// The allocation net's directory and kind.
    pub alloc_dir: PathBuf,
    /// Its kind.
    pub alloc_kind: AllocationKind,
    /// The trainer.
    pub ppo: Ppo,
    /// Flies the learner's mean action (deterministic measure, validation).
    pub evaluator: PolicyEvaluator,
    /// The checkpoint the learner was initialized from (`--init-from`, or
    /// the library's choice).
    pub init_from: Option<PathBuf>,
    /// The library's choice, with what it cost.
    pub selection: Option<LibrarySelection>,
    /// The reward weights the run trains on (recorded in `bundle.toml`).
    pub reward: RewardWeights,
}

/// Where an airframe's allocation nets are when none are named: for an
/// airframe in a checkout's `params/airframes/`, that checkout's
/// `models/<name>`; for any other, `models/<name>` below the working
/// directory.
pub fn default_models_dir(airframe_file: &Path, name: &str) -> PathBuf {
    let dir = airframe_file.parent().unwrap_or(Path::new(""));
    let in_checkout = dir.ends_with("params/airframes");
    match dir.parent().and_then(Path::parent) {
        Some(root) if in_checkout => root.join("models").join(name),
        _ => Path::new("models").join(name),
    }
}

/// Loads everything `opts` names and builds the trainer.
pub fn setup(opts: &TrainOptions) -> Result<Setup, TrainError> {
    step("PPO settings", opts.ppo.validate())?;
    if !(1..=MAX_ENVS).contains(&opts.n_envs) {
        return Err(TrainError::Step {
            step: "settings",
            message: format!("n_envs = {} is outside 1..={MAX_ENVS}", opts.n_envs),
        });
    }
    let airframe = step("airframe", Airframe::load(&opts.airframe))?;
    let alloc_dir = opts
        .alloc_dir
        .clone()
        .unwrap_or_else(|| default_models_dir(&opts.airframe, &airframe.name));
    let alloc_kind = if opts.constrained {
        AllocationKind::Constrained
    } else {
        AllocationKind::Unconstrained
    };
    let net = step(
        "allocation net",
        NetAllocator::load(&alloc_dir, alloc_kind, &airframe),
    )?;
    let frozen = FrozenAllocation::from_onnx(net.net())?;
    let evaluator = PolicyEvaluator::new(airframe.clone(), net, opts.observation, opts.fidelity);
    let table = match &opts.reward_file {
        Some(p) => step("reward", RewardTable::load(p))?,
        None => step("reward", RewardTable::shipped())?,
    };
    let reward = table.get(opts.reward).clone();
    let mut env_cfg = EnvConfig::new(opts.n_envs, opts.fidelity, reward.clone(), opts.seed);
    env_cfg.randomization = opts.randomization;
    env_cfg.observation = opts.observation;
    env_cfg.init = crate::env::InitDistribution::for_frame(opts.observation);
    if let Some(tilt) = opts.init_tilt {
        env_cfg.init.attitude = tilt;
    }
    let mut env = VecEnv::new(&airframe, frozen, env_cfg)?;
    let mut init_from = opts.init_from.clone();
    let selection = match &opts.library {
        None => None,
        Some(_) if opts.init_from.is_some() || opts.resume.is_some() => {
            return Err(TrainError::Step {
                step: "settings",
                message: "--library picks the checkpoint itself: not with --init-from or --resume"
                    .into(),
            });
        }
        Some(library) => {
            let rotors = airframe.rotor_count();
            let any = !opts.library_same_rotor_count;
            let sel = crate::library::select_among(
                library,
                &airframe,
                &alloc_dir,
                crate::library::Measure::R,
                &crate::library::RankingSettings::default(),
                &|row| any || row.rotors == rotors,
            )
            .map_err(|e| TrainError::Step {
                step: "library selection",
                message: match e {
                    crate::library::SelectError::Empty(..) if !any => format!(
                        "{e}; only the entries with {rotors} rotors were considered \
                         (without --library-same-rotor-count every rotor count is scored)"
                    ),
                    e => e.to_string(),
                },
            })?;
            let top = &sel.ranking[0];
            tracing::info!(
                entry = %top.entry, score = top.score, interactions = sel.interactions,
                wall_s = sel.wall_s, "jump-start: the library entry with the highest m_r"
            );
            init_from = Some(top.checkpoint.clone());
            Some(LibrarySelection {
                library: library.display().to_string(),
                measure: sel.measure.into(),
                entry: top.entry.clone(),
                score: top.score,
                interactions: sel.interactions,
                wall_s: sel.wall_s,
                rotors: (!any).then_some(rotors),
                m_r_envs: sel.m_r_envs,
                screen_envs: sel.screen_envs,
            })
        }
    };
    for dir in [&opts.resume, &init_from].into_iter().flatten() {
        check_observation(dir, opts.observation)?;
    }
    let learner = if let Some(dir) = &opts.resume {
        let (learner, snapshot) = checkpoint::load(dir, &opts.ppo)?;
        let snap = snapshot.ok_or_else(|| TrainError::Step {
            step: "resume",
            message: format!(
                "{}: the checkpoint has no environment state (env.safetensors); use --init-from",
                dir.display()
            ),
        })?;
        env.restore(&snap)?;
        learner
    } else if let Some(dir) = &init_from {
        let (mut learner, _) = checkpoint::load(dir, &opts.ppo)?;
        // Algorithm 1: weights, optimizer moments and statistics carry
        // over; the run's own counters, curve and seed start fresh.
        learner.config = opts.ppo.clone();
        learner.seed = opts.seed;
        learner.iteration = 0;
        learner.env_steps = selection.as_ref().map_or(0, |s| s.interactions);
        learner.curve.clear();
        learner.disc_return = vec![0.0; opts.n_envs];
        learner
    } else {
        Learner::new(opts.ppo.clone(), opts.seed, opts.n_envs)
    };
    let ppo = Ppo::new(learner, env)?;
    Ok(Setup {
        airframe,
        alloc_dir,
        alloc_kind,
        ppo,
        evaluator,
        init_from,
        selection,
        reward,
    })
}

/// Refuses a checkpoint whose controller observes in another frame than
/// the run (its weights would read the inputs as other quantities). A
/// checkpoint that does not record its frame (written before it was
/// recorded, or by hand) is accepted with a warning.
fn check_observation(dir: &Path, frame: ObservationFrame) -> Result<(), TrainError> {
    let prov = checkpoint::provenance(dir)?;
    let Some(theirs) = prov.get("observation").and_then(|v| v.as_str()) else {
        tracing::warn!(
            checkpoint = %dir.display(),
            "the checkpoint does not record its observation frame; assuming `{}`",
            frame.name()
        );
        return Ok(());
    };
    if theirs != frame.name() {
        return Err(TrainError::Step {
            step: "checkpoint",
            message: format!(
                "{}: its controller observes in the `{theirs}` frame, this run in `{}` \
                 (--observation)",
                dir.display(),
                frame.name()
            ),
        });
    }
    Ok(())
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// Why it stopped: `target reward`, `target success` or `max steps`.
    pub stopped: &'static str,
    /// Environment interactions used.
    pub env_steps: u64,
    /// Wall time of the iterations, s.
    pub wall_s: f64,
    /// The last curve point.
    pub last: Option<CurvePoint>,
    /// First point at which the success target was met, if one was given
    /// and met.
    pub reached: Option<CurvePoint>,
    /// The candidate iterates (see [`ExportIterate::Best`]), oldest first.
    pub candidates: Vec<Candidate>,
    /// With [`TrainOptions::past_goal_steps`]: the point of the iterate the
    /// run ended with (from the goal on, the best by the deterministic
    /// measure).
    pub settled: Option<CurvePoint>,
}

/// Whether a deterministic result `(success, final error)` ranks above
/// another: the higher success, then the lower final error.
fn beats(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 > b.0 || (a.0 == b.0 && a.1 < b.1)
}

/// Fraction of the success target the iteration's stochastic success must
/// reach before the deterministic measure is flown (with a target, in a run
/// from scratch).
pub const DETERMINISTIC_GATE: f64 = 0.5;

/// Trains until a stop condition; `on_iteration` sees every curve point.
/// Every [`DETERMINISTIC_EVERY`] iterations the deterministic success
/// measure is flown and recorded in the curve point (`det_success`); the
/// success target is judged on it. With a target, a run from scratch flies
/// the measure only once the stochastic success reaches
/// [`DETERMINISTIC_GATE`] of it; a run initialized from a checkpoint
/// (`--init-from`, a library's choice) flies it from the first check, as
/// its mean action may meet the target while exploration noise keeps the
/// stochastic success low.
pub fn train(
    setup: &mut Setup,
    opts: &TrainOptions,
    mut on_iteration: impl FnMut(&CurvePoint),
) -> Result<TrainOutcome, TrainError> {
    let Setup {
        ppo,
        evaluator,
        init_from,
        ..
    } = setup;
    let gated = init_from.is_none();
    let start = Instant::now();
    let mut reached = None;
    let mut candidates: Vec<Candidate> = Vec::new();
    let mut det_candidates: Vec<Candidate> = Vec::new();
    let mut best_det: Option<(f64, f64)> = None;
    // From the goal on (`past_goal_steps`): until when, and the best
    // iterate flown so far with its (success, final error) and point.
    let mut settling: Option<(u64, (f64, f64), Learner, CurvePoint)> = None;
    let stopped = loop {
        if ppo.learner.env_steps >= opts.max_steps {
            break if reached.is_some() {
                "target success"
            } else {
                "max steps"
            };
        }
        if opts.anneal {
            let progress = ppo.learner.env_steps as f64 / opts.max_steps.max(1) as f64;
            ppo.set_lr_cap_scale(1.0 - 0.9 * progress.min(1.0));
        }
        let stats = ppo.iterate()?;
        let mut p = stats.point.expect("an iteration records a point");
        let mut det_score = None;
        // With a success target, a run from scratch flies the measure only
        // once the iteration's own (stochastic) success has reached half of
        // it: far from the target it cannot stop the run, and each
        // evaluation is 80 k single-vehicle steps.
        let worth_it = !gated
            || opts
                .target_success
                .is_none_or(|t| p.success_rate >= DETERMINISTIC_GATE * t);
        if p.iteration % DETERMINISTIC_EVERY == 0 && worth_it {
            let report =
                evaluator
                    .deterministic(&ppo.learner)
                    .map_err(|message| TrainError::Step {
                        step: "deterministic success",
                        message,
                    })?;
            p.det_success = report.success_rate;
            if let Some(last) = ppo.learner.curve.last_mut() {
                last.det_success = p.det_success;
            }
            let err = if report.final_error_mean.is_finite() {
                report.final_error_mean
            } else {
                f64::INFINITY
            };
            if let Some((_, best, learner, point)) = &mut settling
                && beats((report.success_rate, err), *best)
            {
                *best = (report.success_rate, err);
                *learner = ppo.learner.clone();
                *point = p;
            }
            det_score = Some((report.success_rate, err));
            if opts.export == ExportIterate::Best
                && best_det.is_none_or(|b| beats((report.success_rate, err), b))
            {
                best_det = Some((report.success_rate, err));
                if det_candidates.len() == DET_CANDIDATES {
                    det_candidates.remove(0);
                }
                let (ret, succ) = window_means(&ppo.learner.curve).unwrap_or((f64::NAN, f64::NAN));
                det_candidates.push(Candidate {
                    point: p,
                    window_return: ret,
                    window_success: succ,
                    kept_for: "deterministic",
                    learner: ppo.learner.clone(),
                });
            }
        }
        // A line every 10 iterations for headless runs (the progress bar
        // hides itself when stderr is not a terminal); RUST_LOG=info shows it.
        if p.iteration % 10 == 0 {
            tracing::info!(
                iteration = p.iteration,
                env_steps = p.env_steps,
                mean_return = p.mean_return,
                success_rate = p.success_rate,
                det_success = p.det_success,
                lr = p.lr_actor,
                kl = p.kl,
                "ppo"
            );
        }
        on_iteration(&p);
        if opts.export == ExportIterate::Best
            && let Some((ret, succ)) = window_means(&ppo.learner.curve)
            && candidates.last().is_none_or(|b| ret > b.window_return)
        {
            if candidates.len() == CANDIDATES {
                candidates.remove(0);
            }
            candidates.push(Candidate {
                point: p,
                window_return: ret,
                window_success: succ,
                kept_for: "return",
                learner: ppo.learner.clone(),
            });
        }
        if let Some(t) = opts.target_success
            && reached.is_none()
            && p.det_success >= t
        {
            reached = Some(p);
            if opts.past_goal_steps == 0 {
                break "target success";
            }
            let score = det_score.unwrap_or((p.det_success, f64::INFINITY));
            settling = Some((
                ppo.learner.env_steps + opts.past_goal_steps,
                score,
                ppo.learner.clone(),
                p,
            ));
        }
        if settling
            .as_ref()
            .is_some_and(|(until, ..)| ppo.learner.env_steps >= *until)
        {
            break "target success";
        }
        if let Some(t) = opts.target_reward
            && p.mean_return >= t
        {
            reached = Some(p);
            break "target reward";
        }
    };
    for c in det_candidates {
        if !candidates
            .iter()
            .any(|k| k.learner.iteration == c.learner.iteration)
        {
            candidates.push(c);
        }
    }
    candidates.sort_by_key(|c| c.learner.iteration);
    // Past the goal, the run ends with the best iterate's weights, moments
    // and statistics, under the run's own counters and curve.
    let settled = settling.map(|(_, _, mut best, point)| {
        if best.iteration != ppo.learner.iteration {
            best.curve = std::mem::take(&mut ppo.learner.curve);
            best.env_steps = ppo.learner.env_steps;
            best.iteration = ppo.learner.iteration;
            best.disc_return = std::mem::take(&mut ppo.learner.disc_return);
            ppo.learner = best;
        }
        point
    });
    Ok(TrainOutcome {
        stopped,
        env_steps: ppo.learner.env_steps,
        wall_s: start.elapsed().as_secs_f64(),
        last: ppo.learner.curve.last().copied(),
        reached,
        candidates,
        settled,
    })
}

/// Directory of the PPO checkpoint inside a bundle written by `train` (the
/// allocation training's own checkpoints live in `checkpoints/`): the last
/// iterate, with the environments, for `--resume`.
pub const CONTROLLER_CHECKPOINT: &str = "controller_checkpoint";

/// Directory of the exported iterate's checkpoint when it is not the last
/// (no environments: for `--init-from`).
pub const BEST_CHECKPOINT: &str = "best_checkpoint";

/// Flies each candidate and the last iterate ([`ExportIterate::Best`]);
/// returns the chosen candidate (`None`: the last iterate won, or there
/// were no candidates) and one row per learner flown.
/// They fly as the daemon flies the bundle: through its guard with the
/// residual `bound` the bundle records, and its failsafe rule.
fn validate_candidates<'o>(
    setup: &mut Setup,
    opts: &TrainOptions,
    outcome: &'o TrainOutcome,
    bound: f64,
) -> Result<(Option<&'o Candidate>, Vec<Validation>), TrainError> {
    let Setup { ppo, evaluator, .. } = setup;
    let last = &ppo.learner;
    let mut learners: Vec<(Option<&Candidate>, &Learner, f64)> = outcome
        .candidates
        .iter()
        .map(|c| (Some(c), &c.learner, c.window_return))
        .collect();
    // The last iterate is flown too unless it is a candidate already.
    if outcome
        .candidates
        .last()
        .is_none_or(|c| c.learner.iteration != last.iteration)
    {
        learners.push((None, last, f64::NAN));
    }
    let mut rows = Vec::new();
    let mut best: Option<(usize, f64, f64)> = None;
    for (k, (candidate, learner, window_return)) in learners.iter().enumerate() {
        let report = evaluator
            .evaluate(
                learner,
                VALIDATION_INTEGRAL,
                Some(bound),
                VALIDATION_EPISODES,
                8.0,
                opts.seed.wrapping_add(VALIDATION_SEED),
            )
            .map_err(|message| TrainError::Step {
                step: "validation",
                message,
            })?;
        tracing::info!(
            iteration = learner.iteration,
            success_rate = report.success_rate,
            final_error_mean = report.final_error_mean,
            "validated"
        );
        let err = if report.final_error_mean.is_finite() {
            report.final_error_mean
        } else {
            f64::INFINITY
        };
        if best.is_none_or(|(_, s, e)| beats((report.success_rate, err), (s, e))) {
            best = Some((k, report.success_rate, err));
        }
        rows.push(Validation {
            iteration: learner.iteration,
            window_return: *window_return,
            success_rate: report.success_rate,
            final_error_mean: report.final_error_mean,
            crashes: report.crashes,
            failsafes: report.failsafes,
            kept_for: candidate.map_or("last", |c| c.kept_for),
        });
    }
    let choice = best.and_then(|(k, _, _)| learners[k].0);
    Ok((choice, rows))
}

fn write_validation(path: &std::path::Path, rows: &[Validation]) -> std::io::Result<()> {
    let mut text = String::from(
        "iteration,window_return,success_rate,final_error_mean,crashes,kept_for,failsafes\n",
    );
    for r in rows {
        text.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            r.iteration,
            r.window_return,
            r.success_rate,
            r.final_error_mean,
            r.crashes,
            r.kept_for,
            r.failsafes
        ));
    }
    std::fs::write(path, text)
}

/// A `best_checkpoint/` left by an earlier run into the same directory
/// would not belong to this bundle's controller.
fn remove_stale_best(out: &std::path::Path) -> std::io::Result<()> {
    match std::fs::remove_dir_all(out.join(BEST_CHECKPOINT)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// Probe wrenches for the guard's residual bound.
const GUARD_PROBES: usize = 2000;

/// The guard's residual bound for this allocation net: twice the largest
/// `‖F u_net − w‖₂` over admissible probe wrenches (box samples the bounded
/// QP meets exactly), floored at 1e-3.
pub fn guard_residual_bound(
    airframe: &Airframe,
    net: &mut NetAllocator,
    seed: u64,
) -> Result<f64, TrainError> {
    use rand::{Rng, SeedableRng};
    use wrenchpilot::allocation::{ActiveSetExpert, AllocationProblem, Allocator};
    let problem = AllocationProblem::from_airframe(airframe);
    let mut expert = step("guard bound", ActiveSetExpert::new(problem.clone()))?;
    let b = net.meta().wrench_box.clone();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let n = problem.rotor_count();
    let (mut u, mut uq) = (vec![0.0; n], vec![0.0; n]);
    let mut worst = 0.0f64;
    let mut used = 0;
    while used < GUARD_PROBES {
        let c: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        let w = b.to_wrench(&c);
        step("guard bound", expert.allocate_into(&w, &mut uq))?;
        if !problem.meets(&uq, &w) {
            continue; // not admissible
        }
        used += 1;
        step("guard bound", net.allocate_into(&w, &mut u))?;
        worst = worst.max(problem.residual(&u, &w));
    }
    Ok((2.0 * worst).max(1e-3))
}

/// Writes the run's outputs into `opts.out` (the bundle directory) and
/// returns the files written: `controller_checkpoint/`, `controller.onnx`, the
/// allocation net and its metadata (copied), `bundle.toml`,
/// `learning_curve.csv` and `learning_curve.png`.
pub fn write_outputs(
    setup: &mut Setup,
    opts: &TrainOptions,
    outcome: &TrainOutcome,
) -> Result<Vec<PathBuf>, TrainError> {
    use wrenchpilot::policy::{
        AllocationMeta, BUNDLE_FILE, BUNDLE_FORMAT_VERSION, BundleMeta, CONTROLLER_FILE,
        CONTROLLER_INPUT, CONTROLLER_OUTPUT, ControllerTraining, sha256_file,
    };
    let out = &opts.out;
    let io = |what: &'static str| {
        move |e: std::io::Error| TrainError::Step {
            step: what,
            message: e.to_string(),
        }
    };
    std::fs::create_dir_all(out).map_err(io("output directory"))?;
    let mut written = Vec::new();
    // The guard's residual bound for the run's allocation net (the one the
    // bundle gets a copy of): validation flies the guard with it.
    let bound = guard_residual_bound(&setup.airframe, setup.evaluator.allocation_mut(), opts.seed)?;
    // Validation of the candidate iterates (before anything borrows the
    // learner: the evaluator flies them).
    let validated = if opts.export == ExportIterate::Best {
        Some(validate_candidates(setup, opts, outcome, bound)?)
    } else {
        None
    };
    let learner = &setup.ppo.learner;
    // Checkpoint.
    let mut prov = toml::Table::new();
    prov.insert("airframe".into(), setup.airframe.name.clone().into());
    prov.insert("fidelity".into(), opts.fidelity.name().into());
    prov.insert("reward".into(), opts.reward.name().into());
    prov.insert("allocation".into(), setup.alloc_kind.name().into());
    prov.insert("observation".into(), opts.observation.name().into());
    let ck = out.join(CONTROLLER_CHECKPOINT);
    let snap = setup.ppo.env().snapshot()?;
    checkpoint::save(&ck, learner, Some(&snap), &prov)?;
    written.push(ck);
    // Allocation net, copied next to the controller unless it is already there.
    let meta_src = AllocationMeta::path(&setup.alloc_dir, setup.alloc_kind);
    let meta = step("allocation net", AllocationMeta::load(&meta_src))?;
    let meta_dst = AllocationMeta::path(out, setup.alloc_kind);
    let same_dir = std::fs::canonicalize(&setup.alloc_dir).ok() == std::fs::canonicalize(out).ok();
    if !same_dir {
        std::fs::copy(&meta_src, &meta_dst).map_err(io("copy allocation metadata"))?;
        std::fs::copy(setup.alloc_dir.join(&meta.onnx), out.join(&meta.onnx))
            .map_err(io("copy allocation net"))?;
        written.push(meta_dst.clone());
        written.push(out.join(&meta.onnx));
    }
    // The copy loads for the airframe (names, checksums, shapes).
    step(
        "allocation net",
        NetAllocator::load(out, setup.alloc_kind, &setup.airframe),
    )?;
    // The exported iterate, with its own checkpoint when it is not the last.
    remove_stale_best(out).map_err(io("remove stale best checkpoint"))?;
    let mut validation_success = None;
    let (exported, exported_point) = if let Some((choice, rows)) = validated {
        let csv = out.join("validation.csv");
        write_validation(&csv, &rows).map_err(io("validation.csv"))?;
        written.push(csv);
        // The exported learner's row: the chosen candidate's, or the last's.
        let iteration = choice.map_or(learner.iteration, |c| c.learner.iteration);
        validation_success = rows
            .iter()
            .find(|r| r.iteration == iteration)
            .map(|r| r.success_rate);
        match choice {
            Some(c) => {
                let dir = out.join(BEST_CHECKPOINT);
                let mut prov = prov.clone();
                prov.insert("iteration".into(), (c.point.iteration as i64).into());
                checkpoint::save(&dir, &c.learner, None, &prov)?;
                written.push(dir);
                (&c.learner, Some(c.point))
            }
            None => (learner, outcome.last),
        }
    } else {
        (learner, outcome.settled.or(outcome.last))
    };
    // Controller.
    let spec = crate::onnx::ExportSpec::new(
        CONTROLLER_INPUT,
        CONTROLLER_OUTPUT,
        exported.controller_layers(),
    )
    .with_doc(format!(
        "wrenchpilot position controller for {}: observation [{}] -> box command in [-1, 1]^6",
        setup.airframe.name,
        opts.observation.layout().join(", ")
    ))
    .with_metadata("observation", opts.observation.layout().join(","))
    .with_metadata("airframe", setup.airframe.name.clone());
    let controller = out.join(CONTROLLER_FILE);
    step("controller export", crate::onnx::write(&spec, &controller))?;
    written.push(controller.clone());
    let airframe_sha = match &setup.airframe.source {
        Some(p) => step("airframe", sha256_file(p))?,
        None => String::new(),
    };
    let bundle = BundleMeta {
        format_version: BUNDLE_FORMAT_VERSION,
        airframe: setup.airframe.name.clone(),
        airframe_sha256: airframe_sha,
        observation: opts
            .observation
            .layout()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        controller_onnx: CONTROLLER_FILE.into(),
        controller_sha256: step("controller", sha256_file(&controller))?,
        allocation_kind: setup.alloc_kind,
        allocation_meta: meta_dst
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        allocation_sha256: meta.onnx_sha256.clone(),
        wrench_box: meta.wrench_box.clone(),
        guard_residual_bound: bound,
        training: ControllerTraining {
            method: "ppo".into(),
            fidelity: opts.fidelity.name().into(),
            reward: opts.reward.name().into(),
            reward_weights: toml::Table::try_from(&setup.reward).ok(),
            env_steps: outcome.env_steps,
            seed: opts.seed,
            wall_s: outcome.wall_s,
            success_rate: exported_point.map_or(f64::NAN, |p| p.success_rate),
            validation_success_rate: validation_success,
            exported_iteration: exported_point.map(|p| p.iteration),
            init_from: setup.init_from.as_ref().map(|p| p.display().to_string()),
            selection: setup.selection.clone(),
            created_by: concat!("wrenchpilot-sitl ", env!("CARGO_PKG_VERSION")).into(),
        },
    };
    let bundle_path = out.join(BUNDLE_FILE);
    step("bundle", bundle.save(&bundle_path))?;
    written.push(bundle_path);
    // Learning curve.
    let csv = out.join("learning_curve.csv");
    let mut text = String::from(
        "iteration,env_steps,mean_return,success_rate,det_success,episodes,mean_reward,lr_actor,kl,wall_s\n",
    );
    for p in &learner.curve {
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            p.iteration,
            p.env_steps,
            p.mean_return,
            p.success_rate,
            p.det_success,
            p.episodes,
            p.mean_reward,
            p.lr_actor,
            p.kl,
            p.wall_s
        ));
    }
    std::fs::write(&csv, text).map_err(io("learning curve"))?;
    written.push(csv);
    let png = out.join("learning_curve.png");
    step(
        "learning curve plot",
        plot_curve(&png, &learner.curve, &setup.airframe.name, opts),
    )?;
    written.push(png);
    Ok(written)
}

/// `learning_curve.png`: one panel per quantity against millions of
/// interactions (mean return, the iterations' stochastic success, the
/// deterministic success measure, the mean reward per step); a panel with
/// nothing to draw (no deterministic evaluation yet) is left out.
fn plot_curve(
    png: &Path,
    curve: &[CurvePoint],
    airframe: &str,
    opts: &TrainOptions,
) -> Result<(), crate::report::PlotError> {
    use crate::report::{PlotSpec, Series, grid_plot};
    let series = |f: &dyn Fn(&CurvePoint) -> f64| -> Vec<(f64, f64)> {
        curve
            .iter()
            .map(|p| (p.env_steps as f64 / 1e6, f(p)))
            .filter(|(_, y)| y.is_finite())
            .collect()
    };
    let ret = series(&|p| p.mean_return);
    let succ = series(&|p| 100.0 * p.success_rate);
    let det = series(&|p| 100.0 * p.det_success);
    let per_step = series(&|p| p.mean_reward);
    let x = "environment interactions, millions";
    let what = format!(
        "{airframe} ({}, {} reward, {} observation)",
        opts.fidelity.name(),
        opts.reward.name(),
        opts.observation.name()
    );
    let title_return = format!("mean episode return: {what}");
    let panels: Vec<(PlotSpec<'_>, Vec<Series<'_>>)> = [
        (
            title_return.as_str(),
            "return (sum of rewards)",
            "mean return",
            &ret,
        ),
        (
            "success of the iteration's stochastic episodes",
            "success, %",
            "within 0.1 m at timeout",
            &succ,
        ),
        (
            "deterministic success (mean action, 100 fixed episodes)",
            "success, %",
            "within 0.1 m from 5 s to 8 s",
            &det,
        ),
        ("mean reward per step", "reward", "per step", &per_step),
    ]
    .into_iter()
    .filter(|(_, _, _, pts)| !pts.is_empty())
    .map(|(title, y_label, label, pts)| {
        (
            PlotSpec {
                title,
                x_label: x,
                y_label,
                log_y: false,
            },
            vec![Series { label, points: pts }],
        )
    })
    .collect();
    grid_plot(png, (1400, 900), 2, &panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(iteration: u64, mean_return: f64, success_rate: f64) -> CurvePoint {
        CurvePoint {
            iteration,
            env_steps: iteration * 100,
            mean_return,
            success_rate,
            det_success: f64::NAN,
            episodes: 10,
            mean_reward: 0.0,
            lr_actor: 1e-3,
            kl: 0.0,
            wall_s: 0.0,
        }
    }

    #[test]
    fn window_means_need_a_full_finite_window() {
        let mut curve: Vec<CurvePoint> = (1..BEST_WINDOW as u64)
            .map(|i| point(i, i as f64, 0.5))
            .collect();
        assert_eq!(window_means(&curve), None, "one point short");
        curve.push(point(BEST_WINDOW as u64, f64::NAN, 0.5));
        assert_eq!(
            window_means(&curve),
            None,
            "a NaN return (no episode ended)"
        );
        curve.push(point(6, 10.0, 1.0));
        curve[BEST_WINDOW - 1].mean_return = 5.0;
        // Window: iterations 2–6, returns 2, 3, 4, 5, 10; success 0.5 ×4, 1.
        let (ret, succ) = window_means(&curve).unwrap();
        assert!((ret - 24.0 / 5.0).abs() < 1e-12, "{ret}");
        assert!((succ - 3.0 / 5.0).abs() < 1e-12, "{succ}");
    }
}
