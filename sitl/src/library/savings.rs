//! The paper's Fig. 7 experiment: how many environment interactions a
//! jump-start saves against training from scratch. Every held-out airframe
//! is trained from scratch and from a library entry chosen four ways, once
//! per seed, each run to the same goal (deterministic success):
//!
//! - `full`: the best entry by `m_r` over the whole library;
//! - `sparse`: the best by `m_r` over the base airframes only (no close
//!   neighbours);
//! - `cross`: the best by `m_r` over the entries of another rotor count;
//! - `random`: a learned entry drawn at random (seeded), no scoring.
//!
//! The interactions spent scoring count against the savings (they are the
//! run's first). Saved = 1 − interactions to the goal / scratch's, per
//! airframe and seed; a run that does not reach the goal saves
//! 1 − budget / scratch's (at most; it is counted, not dropped).

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::policy::LibrarySelection;

use super::build::{IndexRow, LIBRARY_FILE, LibraryIndex};
use super::entry::{EntrySettings, det_success_curve, fit_allocation, run_options};
use super::select::{Measure, RankingSettings, SelectError, select_among};
use crate::train::ppo::{setup, train};

/// A way of picking the initial entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The best entry by `m_r` over the library of the airframe's rotor
    /// count (the paper's libraries are one per rotor count).
    Full,
    /// The best by `m_r` over that library's base airframes only.
    Sparse,
    /// The best by `m_r` over the other rotor count.
    Cross,
    /// The best by `m_r` over every entry, any rotor count (what `train
    /// --library` does by default): not one of the paper's
    /// variants; the box axes are the body wrench axes on every airframe,
    /// so a policy's commands mean the same whatever its rotor count.
    All,
    /// A learned entry of the airframe's rotor count at random.
    Random,
}

impl Variant {
    /// Its name in the CSVs.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::Sparse => "sparse",
            Variant::Cross => "cross",
            Variant::All => "all",
            Variant::Random => "random",
        }
    }
}

/// How the experiment is run.
#[derive(Clone, Debug)]
pub struct SavingsSettings {
    /// Held-out airframe files.
    pub airframes: Vec<PathBuf>,
    /// Variants besides scratch.
    pub variants: Vec<Variant>,
    /// Seeds, budget, goal, environments and allocation samples: as a
    /// library entry is trained.
    pub training: EntrySettings,
}

/// One training run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SavingsRun {
    /// Airframe name.
    pub airframe: String,
    /// Its rotor count.
    pub rotors: usize,
    /// `scratch` or a variant's name.
    pub variant: &'static str,
    /// Seed.
    pub seed: u64,
    /// The entry it started from (empty for scratch).
    pub entry: String,
    /// Interactions spent choosing it.
    pub scoring_interactions: u64,
    /// Interactions to the goal, scoring included (`None`: not reached).
    pub interactions_to_goal: Option<u64>,
    /// Interactions used in all.
    pub interactions: u64,
    /// Wall time of the training, s.
    pub wall_s: f64,
    /// The deterministic success (0–1) at each evaluation, against
    /// interactions (scoring included).
    #[serde(skip)]
    pub curve: Vec<(f64, f64)>,
}

/// Savings of one variant for one rotor count, over airframes and seeds.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SavingsRow {
    /// Rotor count.
    pub rotors: usize,
    /// The variant.
    pub variant: &'static str,
    /// Median saved fraction.
    pub savings_median: f64,
    /// Its 25th percentile.
    pub savings_p25: f64,
    /// Its 75th percentile.
    pub savings_p75: f64,
    /// Runs it is over.
    pub runs: usize,
}

/// Why the experiment stopped.
#[derive(Debug, thiserror::Error)]
pub enum SavingsError {
    /// A file.
    #[error("{path}: {message}")]
    File {
        /// Which.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A training run.
    #[error("{airframe} {variant} seed {seed}: {message}")]
    Run {
        /// Airframe.
        airframe: String,
        /// Variant.
        variant: &'static str,
        /// Seed.
        seed: u64,
        /// What went wrong.
        message: String,
    },
}

/// The `q`-quantile (0–1) of `v` by linear interpolation (`v` sorted).
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let x = q * (v.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < v.len() {
        v[i] * (1.0 - f) + v[i + 1] * f
    } else {
        v[i]
    }
}

/// The rows of `savings.csv` from the runs.
pub fn summarize(runs: &[SavingsRun], budget: u64) -> Vec<SavingsRow> {
    let mut rows = Vec::new();
    let mut rotor_counts: Vec<usize> = runs.iter().map(|r| r.rotors).collect();
    rotor_counts.sort_unstable();
    rotor_counts.dedup();
    let mut variants: Vec<&'static str> = runs
        .iter()
        .map(|r| r.variant)
        .filter(|v| *v != "scratch")
        .collect();
    variants.dedup();
    variants.sort_unstable();
    variants.dedup();
    for &rotors in &rotor_counts {
        for &variant in &variants {
            let mut saved: Vec<f64> = runs
                .iter()
                .filter(|r| r.rotors == rotors && r.variant == variant)
                .filter_map(|r| {
                    let scratch = runs.iter().find(|s| {
                        s.variant == "scratch" && s.airframe == r.airframe && s.seed == r.seed
                    })?;
                    let base = scratch.interactions_to_goal.unwrap_or(budget) as f64;
                    let used = r.interactions_to_goal.unwrap_or(budget) as f64;
                    Some(1.0 - used / base)
                })
                .collect();
            if saved.is_empty() {
                continue;
            }
            saved.sort_by(f64::total_cmp);
            rows.push(SavingsRow {
                rotors,
                variant,
                savings_median: quantile(&saved, 0.5),
                savings_p25: quantile(&saved, 0.25),
                savings_p75: quantile(&saved, 0.75),
                runs: saved.len(),
            });
        }
    }
    rows
}

/// What the experiment reports as it goes.
pub enum SavingsProgress<'a> {
    /// A run is about to start (`k` of `total`).
    Run(usize, usize, &'a str, &'static str, u64),
    /// A run finished.
    Done(&'a SavingsRun),
    /// A variant had no entry to start from (airframe, variant, seed, why:
    /// e.g. a sparse library whose base airframes were all discarded); the
    /// experiment goes on without that run.
    Skipped(&'a str, &'static str, u64, String),
}

/// Runs the experiment with the library in `library`, writing each
/// airframe's allocation net and every run under `out`.
pub fn savings(
    library: &Path,
    settings: &SavingsSettings,
    out: &Path,
    mut progress: impl FnMut(SavingsProgress),
) -> Result<Vec<SavingsRun>, SavingsError> {
    let file = |path: &Path, e: &dyn std::fmt::Display| SavingsError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let index_path = library.join(LIBRARY_FILE);
    let text =
        wrenchpilot::files::read_bounded_string(&index_path, wrenchpilot::files::TEXT_FILE_LIMIT)
            .map_err(|e| file(&index_path, &e))?;
    let index: LibraryIndex = toml::from_str(&text).map_err(|e| file(&index_path, &e))?;
    let learned: Vec<&IndexRow> = index
        .entries
        .iter()
        .filter(|r| r.status == "learned")
        .collect();
    let total =
        settings.airframes.len() * settings.training.seeds.len() * (1 + settings.variants.len());
    let mut runs = Vec::new();
    for af_path in &settings.airframes {
        let airframe = wrenchpilot::Airframe::load(af_path).map_err(|e| file(af_path, &e))?;
        let name = airframe.name.clone();
        let rotors = airframe.rotor_count();
        let dir = out.join(&name);
        // Its own allocation net, fitted exactly as the entries' are.
        let alloc_dir = dir.join("alloc");
        fit_allocation(af_path, &alloc_dir, settings.training.alloc_samples)
            .map_err(|e| file(&alloc_dir, &e))?;
        for &seed in &settings.training.seeds {
            for variant in std::iter::once(None).chain(settings.variants.iter().copied().map(Some))
            {
                let vname = variant.map_or("scratch", Variant::name);
                progress(SavingsProgress::Run(runs.len(), total, &name, vname, seed));
                let run_err = |message: String| SavingsError::Run {
                    airframe: name.clone(),
                    variant: vname,
                    seed,
                    message,
                };
                // The entry, and what choosing it cost.
                // What each run starts from, as `train --library` records it.
                let chosen = |entry: &str, measure: &str, score, interactions| LibrarySelection {
                    library: library.display().to_string(),
                    measure: measure.into(),
                    entry: entry.into(),
                    score,
                    interactions,
                    wall_s: 0.0,
                    rotors: matches!(variant, Some(Variant::Full | Variant::Sparse))
                        .then_some(rotors),
                    m_r_envs: None,
                    screen_envs: None,
                };
                let selection = match variant {
                    None => None,
                    Some(Variant::Random) => {
                        let mut rng = StdRng::seed_from_u64(seed ^ 0x5A5A_0F0F);
                        let same: Vec<&&IndexRow> =
                            learned.iter().filter(|r| r.rotors == rotors).collect();
                        let Some(row) = same.get(rng.random_range(0..same.len().max(1))) else {
                            progress(SavingsProgress::Skipped(
                                &name,
                                vname,
                                seed,
                                format!("the library has no learned {rotors}-rotor entry"),
                            ));
                            continue;
                        };
                        Some(chosen(&row.name, "random", f64::NAN, 0))
                    }
                    Some(v) => {
                        let keep = |r: &IndexRow| match v {
                            Variant::Full => r.rotors == rotors,
                            Variant::Sparse => r.rotors == rotors && r.neighbour.is_none(),
                            Variant::Cross => r.rotors != rotors,
                            Variant::All => true,
                            Variant::Random => unreachable!(),
                        };
                        let sel = match select_among(
                            library,
                            &airframe,
                            &alloc_dir,
                            Measure::R,
                            &RankingSettings::default(),
                            &keep,
                        ) {
                            Ok(sel) => sel,
                            Err(e @ SelectError::Empty(..)) => {
                                progress(SavingsProgress::Skipped(
                                    &name,
                                    vname,
                                    seed,
                                    e.to_string(),
                                ));
                                continue;
                            }
                            Err(e) => return Err(run_err(e.to_string())),
                        };
                        let top = &sel.ranking[0];
                        Some(LibrarySelection {
                            m_r_envs: sel.m_r_envs,
                            screen_envs: sel.screen_envs,
                            ..chosen(&top.entry, "r", top.score, sel.interactions)
                        })
                    }
                };
                let run_dir = dir.join(format!("{vname}-seed-{seed}"));
                let mut opts = run_options(af_path, run_dir, &alloc_dir, seed, &settings.training);
                // A measuring run stops at its goal: what comes after it
                // measures nothing here.
                opts.past_goal_steps = 0;
                if let Some(sel) = &selection {
                    opts.init_from = Some(
                        super::select::entry_checkpoint(library, &sel.entry)
                            .map_err(|e| run_err(e.to_string()))?,
                    );
                }
                let mut s = setup(&opts).map_err(|e| run_err(e.to_string()))?;
                if let Some(sel) = &selection {
                    s.ppo.learner.env_steps = sel.interactions;
                    s.selection = Some(sel.clone());
                }
                let outcome = train(&mut s, &opts, |_| {}).map_err(|e| run_err(e.to_string()))?;
                let run = SavingsRun {
                    airframe: name.clone(),
                    rotors,
                    variant: vname,
                    seed,
                    entry: selection
                        .as_ref()
                        .map_or(String::new(), |s| s.entry.clone()),
                    scoring_interactions: selection.as_ref().map_or(0, |s| s.interactions),
                    interactions_to_goal: outcome.reached.as_ref().map(|p| p.env_steps),
                    interactions: outcome.env_steps,
                    wall_s: outcome.wall_s,
                    curve: det_success_curve(&s.ppo.learner.curve),
                };
                progress(SavingsProgress::Done(&run));
                runs.push(run);
            }
        }
    }
    Ok(runs)
}

/// Writes `runs.csv` and `savings.csv` to `out`.
pub fn write_savings(
    out: &Path,
    runs: &[SavingsRun],
    rows: &[SavingsRow],
) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out)?;
    let mut text = String::from(
        "airframe,rotors,variant,seed,entry,scoring_interactions,interactions_to_goal,interactions,wall_s\n",
    );
    for r in runs {
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{},{:.2}\n",
            r.airframe,
            r.rotors,
            r.variant,
            r.seed,
            r.entry,
            r.scoring_interactions,
            r.interactions_to_goal
                .map_or(String::new(), |n| n.to_string()),
            r.interactions,
            r.wall_s
        ));
    }
    let runs_path = out.join("runs.csv");
    std::fs::write(&runs_path, text)?;
    let mut text = String::from("rotors,variant,savings_median,savings_p25,savings_p75\n");
    for r in rows {
        text.push_str(&format!(
            "{},{},{:.4},{:.4},{:.4}\n",
            r.rotors, r.variant, r.savings_median, r.savings_p25, r.savings_p75
        ));
    }
    let savings_path = out.join("savings.csv");
    std::fs::write(&savings_path, text)?;
    Ok(vec![runs_path, savings_path])
}

/// The median over runs of the deterministic success, each run's curve
/// held from one evaluation to the next (0 before its first), on `points`
/// interactions from 0 to `x_max`.
fn median_curve(curves: &[&[(f64, f64)]], x_max: f64, points: usize) -> Vec<(f64, f64)> {
    (0..=points)
        .map(|k| {
            let x = x_max * k as f64 / points as f64;
            let mut ys: Vec<f64> = curves
                .iter()
                .map(|c| {
                    c.iter()
                        .take_while(|p| p.0 <= x)
                        .last()
                        .map_or(0.0, |p| p.1)
                })
                .collect();
            ys.sort_by(f64::total_cmp);
            (x / 1e6, 100.0 * quantile(&ys, 0.5))
        })
        .collect()
}

/// A variant's name and its median curve (M interactions, %).
type VariantCurve = (&'static str, Vec<(f64, f64)>);

/// `savings.png`: per rotor count, the median deterministic success
/// against millions of interactions (scoring included) of scratch and each
/// variant, over airframes and seeds (the paper's Fig. 7).
pub fn plot_savings(path: &Path, runs: &[SavingsRun]) -> Result<(), crate::report::PlotError> {
    use crate::report::{PlotSpec, Series, panel_plot};
    let mut rotor_counts: Vec<usize> = runs.iter().map(|r| r.rotors).collect();
    rotor_counts.sort_unstable();
    rotor_counts.dedup();
    let x_max = runs
        .iter()
        .map(|r| r.interactions as f64)
        .fold(0.0, f64::max);
    let mut names: Vec<&'static str> = runs.iter().map(|r| r.variant).collect();
    names.sort_unstable();
    names.dedup();
    let mut data: Vec<(usize, Vec<VariantCurve>)> = Vec::new();
    for &rotors in &rotor_counts {
        let mut per = Vec::new();
        for &v in &names {
            let curves: Vec<&[(f64, f64)]> = runs
                .iter()
                .filter(|r| r.rotors == rotors && r.variant == v)
                .map(|r| r.curve.as_slice())
                .collect();
            if !curves.is_empty() {
                per.push((v, median_curve(&curves, x_max, 200)));
            }
        }
        data.push((rotors, per));
    }
    let titles: Vec<String> = data
        .iter()
        .map(|(r, _)| format!("{r} rotors: median deterministic success"))
        .collect();
    let panels: Vec<(PlotSpec<'_>, Vec<Series<'_>>)> = data
        .iter()
        .zip(&titles)
        .map(|((_, per), title)| {
            (
                PlotSpec {
                    title,
                    x_label: "environment interactions, millions (scoring included)",
                    y_label: "deterministic success, %",
                    log_y: false,
                },
                per.iter()
                    .map(|(v, pts)| Series {
                        label: v,
                        points: pts,
                    })
                    .collect(),
            )
        })
        .collect();
    panel_plot(path, (900 * panels.len().max(1) as u32, 540), &panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(airframe: &str, variant: &'static str, seed: u64, to_goal: Option<u64>) -> SavingsRun {
        SavingsRun {
            airframe: airframe.into(),
            rotors: 4,
            variant,
            seed,
            entry: String::new(),
            scoring_interactions: 0,
            interactions_to_goal: to_goal,
            interactions: to_goal.unwrap_or(100),
            wall_s: 0.0,
            curve: Vec::new(),
        }
    }

    #[test]
    fn savings_are_per_seed_against_its_own_scratch_run() {
        let runs = vec![
            run("a", "scratch", 0, Some(100)),
            run("a", "full", 0, Some(25)),
            run("a", "scratch", 1, Some(50)),
            run("a", "full", 1, Some(25)),
            run("b", "scratch", 0, Some(80)),
            run("b", "full", 0, None), // budget 100: saves 1 − 100/80
        ];
        let rows = summarize(&runs, 100);
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.rotors, r.variant, r.runs), (4, "full", 3));
        // Saved: 0.75, 0.5, −0.25 → median 0.5, quartiles 0.125 and 0.625.
        assert!((r.savings_median - 0.5).abs() < 1e-12);
        assert!((r.savings_p25 - 0.125).abs() < 1e-12);
        assert!((r.savings_p75 - 0.625).abs() < 1e-12);
    }
}
